"""The web map viewer in a real browser: Debian's Chromium driven by Playwright for Python (never a downloaded
browser), against the live server over real imported maps (the Liechtenstein OSM extract: sd; the Karlsruhe
Lanelet2 map: hd) and vehicle uploads (local), one of them with a cloud-optimized map (drawn instead of its raw
map, as GET /v1/priors serves it).

Screenshots go to $PRIORDRIVE_SCREENSHOT_DIR (default: the test's tmp folder).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from model.conventions import SERVED_LAYERS
from service.auth.keys import Role
from service.store.geometry import encode_multiline
from tests.conftest import DATA_DIR, Live
from tests.data_required import require_data
from tests.geodesy import lonlat_line, lonlat_to_ego
from tests.helpers import upload_body

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]  # fmt: skip
LIECHTENSTEIN = DATA_DIR / "osm" / "liechtenstein.osm.pbf"
LANELET2 = DATA_DIR / "lanelet2" / "mapping_example.osm"
VADUZ_BBOX = (9.505, 47.125, 9.545, 47.155)
TIMEOUT_MS = 120_000

pytestmark = pytest.mark.slow


def _browser_or_skip() -> Any:
    if not CHROMIUM.exists():
        pytest.skip(f"no Chromium at {CHROMIUM} (apt-get install chromium; scripts/test.sh does)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright (pip) is not installed")
    return sync_playwright


@pytest.fixture
def page(tmp_path: Path) -> Iterator[Any]:
    sync_playwright = _browser_or_skip()
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path / "chromium-profile"), executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 1400, "height": 900},
        )  # fmt: skip
        try:
            pg = ctx.new_page()
            pg.set_default_timeout(TIMEOUT_MS)
            yield pg
        finally:
            ctx.close()


def _shot(page: Any, tmp_path: Path, name: str) -> Path:
    out = Path(os.environ.get("PRIORDRIVE_SCREENSHOT_DIR", tmp_path))
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    page.screenshot(path=str(path))
    assert path.stat().st_size > 10_000  # a real rendering, not a blank page
    return path


def _import_maps(live: Live) -> tuple[float, float, float, float]:
    """Real map files into the live store; returns the Lanelet2 map's bbox."""
    from model.worlds import load_world
    from service.maps.importers import run_world_import, world_imports

    require_data("osm/liechtenstein.osm.pbf")
    require_data("lanelet2/mapping_example.osm")
    be = live.backend
    hd = world_imports(load_world(LANELET2))
    with live.tx() as c:  # the requests' own unit of work: a savepoint of the test's transaction in ``live``
        run_world_import(c, be.store, world_imports(load_world(LIECHTENSTEIN)))
        run_world_import(c, be.store, hd)
    pts = np.concatenate([r.lonlat for imp in hd for r in imp.records])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


def _api_features(live: Live, bbox: str, layer: str) -> list[dict[str, Any]]:
    """What the page should draw: every feature of the layer, uploads' newest maps (what GET /v1/priors serves)."""
    out: list[dict[str, Any]] = []
    cursor = None
    with live.client("researcher") as c:
        while True:
            params: dict[str, str | int] = {"bbox": bbox, "layer": layer, "map": "newest", "limit": 10000}
            if cursor:
                params["cursor"] = cursor
            doc = c.get("/v1/elements", params=params).raise_for_status().json()
            out += doc["features"]
            cursor = doc.get("next")
            if not cursor:
                return out


def _open_bbox(page: Any, live: Live, key: str, bbox: tuple[float, ...] | None = None) -> None:
    page.goto(f"{live.base_url}/viewer/")
    page.wait_for_function("window.priordriveViewer && window.priordriveViewer.ready === true")
    page.fill("#key", key)
    page.click("#save-key")
    if bbox is not None:
        page.fill("#bbox", ",".join(str(v) for v in bbox))
        page.click("#go")
    page.wait_for_function("window.priordriveViewer.loadedBbox !== null && !window.priordriveViewer.loading")


def _check_counts(page: Any, live: Live) -> dict[str, int]:
    st = page.evaluate("window.priordriveViewer")
    assert not st["errors"], st["errors"]
    bbox = page.evaluate("window.priordriveViewer.loadedBbox.join(',')")
    assert set(st["layers"]) == set(SERVED_LAYERS)  # from GET /v1/capabilities: crowd too
    for layer in st["layers"]:
        n = len(_api_features(live, bbox, layer))
        assert st["counts"][layer] == n, layer
        assert st["drawn"][layer] == n, layer  # every received feature is a drawn map layer
        assert not st["truncated"][layer]
    return dict(st["counts"])


def _drawn_local(page: Any) -> dict[str, dict[str, Any]]:
    """Every local feature the page drew on the map (Leaflet's own layers): id -> properties + coordinates."""
    return dict(page.evaluate(
        "(() => { const out = {}; window.priordriveMap.eachLayer((l) => { const f = l.feature; "
        "if (f && f.properties.layer === 'local') out[f.id] = {props: f.properties, coords: f.geometry.coordinates}; "
        "}); return out; })()"
    ))  # fmt: skip


def _px(page: Any, lon: float, lat: float) -> tuple[float, float]:
    """A WGS84 point's page pixel (the map's container point plus the container's offset)."""
    box = page.locator("#map").bounding_box()
    p = page.evaluate(f"(() => {{ const p = window.priordriveMap.latLngToContainerPoint([{lat}, {lon}]); "
                      "return [p.x, p.y]; })()")  # fmt: skip
    return box["x"] + p[0], box["y"] + p[1]


def test_viewer_draws_layers_shows_properties_and_the_pose_tool(live: Live, page: Any, tmp_path: Path) -> None:
    hd_bbox = _import_maps(live)
    # A road of the SD layer near Vaduz; vehicles upload local maps on it.
    roads = _api_features(live, ",".join(map(str, VADUZ_BBOX)), "sd")
    assert roads, "the Liechtenstein extract has roads in the Vaduz box"
    road = max(roads, key=lambda f: len(f["geometry"]["coordinates"]))
    coords = road["geometry"]["coordinates"]
    lon, lat = coords[len(coords) // 2]
    (lon1, lat1) = coords[len(coords) // 2 + 1]
    yaw = float(np.arctan2((lat1 - lat) * 111_320.0, (lon1 - lon) * 111_320.0 * np.cos(np.radians(lat))))
    # Three vehicles: an answer holds at most limits.max_local_per_vehicle (1) map of each.
    for i, vid in enumerate(("veh42", "veh42-b", "veh42-c")):
        key = live.keys["vehicle"] if vid == "veh42" else live.new_key(Role.VEHICLE, vid)
        els = [{"class": "divider", "points": [[-20.0, 0.0], [20.0, 0.2 * i]], "score": 0.8},
               {"class": "boundary", "points": [[-25.0, 6.0], [25.0, 6.0]], "score": 0.7}]  # fmt: skip
        body = upload_body(upload_id=f"veh42-viewer-{i}", vehicle_id=vid, trip_id=f"t{i}", lat=lat, lon=lon, yaw=yaw,
                           elements=els)  # fmt: skip
        r = httpx.post(live.base_url + "/v1/uploads", json=body, headers={"Authorization": f"Bearer {key}"})
        assert r.status_code == 201, r.text
    # A reencode job's optimized map (version 1) for the first upload: its divider moved 3 m right, one element.
    with live.client("ops") as ops:
        pad = 0.002
        job = ops.post("/v1/jobs", json={"kind": "reencode", "bbox": [lon - pad, lat - pad, lon + pad, lat + pad],
                                         "key": "viewer-run"}).raise_for_status().json()["id"]  # fmt: skip
    wkb, _ = encode_multiline([lonlat_line(lat, lon, yaw, [[-20.0, -3.0], [20.0, -3.0]])])
    with live.tx() as c:
        up = live.backend.store.uploads.get_upload(c, "veh42", "veh42-viewer-0")
        assert up is not None
        assert live.backend.store.jobs.put_upload_map(c, up.pk, "priordrive@viewer", job, wkb, ["divider"], [0.9]) == 1

    key = live.keys["researcher"]
    _open_bbox(page, live, key, VADUZ_BBOX)
    counts = _check_counts(page, live)
    assert counts["sd"] > 100 and counts["local"] == 5 and counts["hd"] == 0  # 1 optimized + 2 x 2 raw
    assert page.evaluate("sessionStorage.getItem('priordrive.key')") == key
    # The page drew the optimized map of veh42-viewer-0 (not its raw one) and the other two uploads' raw maps,
    # and says which is which.
    drawn = _drawn_local(page)
    assert sorted(drawn) == ["veh42-viewer-0@1/0", "veh42-viewer-1/0", "veh42-viewer-1/1", "veh42-viewer-2/0",
                             "veh42-viewer-2/1"]  # fmt: skip
    opt = drawn["veh42-viewer-0@1/0"]
    assert (opt["props"]["version"], opt["props"]["producer"], opt["props"]["job_id"]) == (1, "priordrive@viewer", job)
    ego_y = lonlat_to_ego(lat, lon, yaw, *np.array(opt["coords"]).T)[1]
    assert np.allclose(ego_y, -3.0, atol=1e-3)  # the optimized geometry
    assert all(d["props"]["version"] == 0 for i, d in drawn.items() if i != "veh42-viewer-0@1/0")
    assert page.evaluate("window.priordriveViewer.localMaps") == {"raw": 4, "optimized": 1}
    assert "1 from optimized maps, 4 raw" in page.inner_text("#status")

    # Click a local element (drawn on top): its properties, provenance included, show in the side panel.
    page.mouse.click(*_px(page, lon, lat))
    page.wait_for_function("window.priordriveViewer.selected !== null")
    sel = page.evaluate("window.priordriveViewer.selected")
    assert (
        sel["layer"] == "local"
        and sel["vehicle_id"].startswith("veh42")
        and sel["upload_id"].startswith("veh42-viewer")
    )
    assert sel["score"] in (0.8, 0.7, 0.9) and isinstance(sel["age_s"], float) and "timestamp" in sel
    props = page.inner_text("#props")
    assert "veh42" in props
    assert ("optimized v1 by priordrive@viewer" if sel["version"] else "raw, as uploaded") in props

    # The pose tool: press on the road, drag along it; the page shows exactly what GET /v1/priors returns.
    # Zoomed in like a user would (~0.3 m a pixel), so the press lands within the 5 m search radius.
    page.evaluate(f"void window.priordriveMap.setView([{lat}, {lon}], 18, {{animate: false}})")
    page.click("#pose-tool")
    x0, y0 = _px(page, lon, lat)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x0 + 40 * np.cos(yaw), y0 - 40 * np.sin(yaw), steps=5)
    page.mouse.up()
    page.wait_for_function("window.priordriveViewer.priors !== null")
    st = page.evaluate("window.priordriveViewer")
    with live.client("researcher") as c:
        expected = c.get(f"/v1/priors?{st['priorsQuery']}").raise_for_status().json()
    # Identical but for the local maps' age, which grows between the page's request and this one.
    page_ages = [m.pop("age_s") for m in st["priors"]["layers"]["local"]]
    our_ages = [m.pop("age_s") for m in expected["layers"]["local"]]
    assert st["priors"] == expected
    assert all(0 <= b - a < 60 for a, b in zip(page_ages, our_ages, strict=True))
    assert abs(st["pose"]["lat"] - lat) < 1e-4 and abs(st["pose"]["lon"] - lon) < 1e-4
    assert abs((st["pose"]["yaw"] - yaw + np.pi) % (2 * np.pi) - np.pi) < 0.1  # the drag's heading
    layers = expected["layers"]
    n_ego = len(layers["sd"]) + len(layers["hd"]) + sum(len(m["elements"]) for m in layers["local"])
    assert len(layers["sd"]) >= 1 and len(layers["local"]) == 3
    assert sorted((m["version"], m["producer"]) for m in layers["local"]) == [
        (0, "priordrive-lidar-v1"), (0, "priordrive-lidar-v1"), (1, "priordrive@viewer")]  # fmt: skip
    assert st["egoDrawn"] == n_ego == page.locator("#ego [data-layer]").count()
    shot1 = _shot(page, tmp_path, f"viewer-vaduz-{live.backend.name}.png")

    # The HD map (Karlsruhe): another bbox through the page's own bbox field.
    page.click("#pose-tool")
    page.fill("#bbox", ",".join(str(v) for v in hd_bbox))
    page.click("#go")
    page.wait_for_function(
        f"window.priordriveViewer.loadedBbox && window.priordriveViewer.loadedBbox[0] === {hd_bbox[0]} "
        "&& !window.priordriveViewer.loading"
    )
    counts = _check_counts(page, live)
    assert counts["hd"] > 1000 and counts["local"] == 0
    shot2 = _shot(page, tmp_path, f"viewer-karlsruhe-{live.backend.name}.png")
    assert shot1.exists() and shot2.exists()


def test_viewer_without_a_valid_key_says_so(live: Live, page: Any) -> None:
    page.goto(f"{live.base_url}/viewer/?bbox={','.join(map(str, VADUZ_BBOX))}")
    page.wait_for_function("window.priordriveViewer && window.priordriveViewer.ready === true")
    assert "key" in page.inner_text("#status")
    page.fill("#key", "pd_not_a_key")
    page.click("#save-key")
    page.fill("#bbox", ",".join(map(str, VADUZ_BBOX)))
    page.click("#go")
    page.wait_for_function("window.priordriveViewer.errors.some((e) => e.includes('401'))")
    assert "401" in page.inner_text("#status") and page.evaluate("window.priordriveViewer.loadedBbox") is None


def test_viewer_is_shipped_in_the_package() -> None:
    from service.viewer import STATIC

    for rel in ("index.html", "viewer.js", "viewer.css", "vendor/leaflet/leaflet.js", "vendor/leaflet/LICENSE"):
        assert (STATIC / rel).is_file(), rel
    html = (STATIC / "index.html").read_text()
    assert "http://" not in html and "https://" not in html  # nothing from outside
    assert shutil.which("chromium") or not CHROMIUM.exists()


def test_viewer_static_files_served(live: Live) -> None:
    with httpx.Client(base_url=live.base_url) as c:
        assert c.get("/viewer", follow_redirects=False).status_code in (307, 308)
        assert c.get("/viewer/").headers["content-type"].startswith("text/html")
        assert "Leaflet 1.9.4" in c.get("/viewer/vendor/leaflet/leaflet.js").text
        style = c.get("/viewer/style.json").json()
    from model.evaluation.plot import CLASS_COLOURS

    assert style["classes"]["divider"] == "#ff7f0e" and set(CLASS_COLOURS) <= set(style["classes"])
