"""The web map viewer at /viewer: static files shipped in this package (Leaflet vendored under static/vendor).

The page talks only to this service's API with the caller's key; nothing is fetched from elsewhere (no tiles,
no CDN): the SD roads are the base map. ``/viewer/style.json`` hands the page the BEV plots' colours
(model.evaluation.plot), so the two never drift apart.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Response
from fastapi.staticfiles import StaticFiles

from model.conventions import HD_CLASSES, LAYERS, SD_CLASSES
from service.problems import FastJSON

STATIC = Path(__file__).resolve().parent / "static"


@lru_cache(maxsize=1)
def style() -> dict[str, Any]:
    from matplotlib.colors import to_hex

    from model.evaluation.plot import CLASS_COLOURS, LAYER_COLOURS, LAYER_STYLES

    classes = {c: to_hex(CLASS_COLOURS[c]) for c in HD_CLASSES}
    # SD centerlines have no class colour in the plots: they are drawn in the sd layer's colour.
    classes |= {c: to_hex(LAYER_COLOURS["sd"]) for c in SD_CLASSES}
    return {
        "classes": classes,
        "layers": {name: to_hex(c) for name, c in LAYER_COLOURS.items()},
        "dashed": {name: LAYER_STYLES.get(name, "-") != "-" for name in LAYERS},
    }


def install(app: FastAPI) -> None:
    @app.get("/viewer/style.json", include_in_schema=False)
    def viewer_style() -> Response:
        return FastJSON(style())

    app.mount("/viewer", StaticFiles(directory=STATIC, html=True), name="viewer")
