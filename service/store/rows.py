"""Store rows <-> records: bind parameters of element rows, upload rows split into elements, content hashes."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from typing import Any

import numpy as np
import orjson
from numpy.typing import NDArray

from model.conventions import LAYER_LOCAL
from service.store.geometry import encode_multiline, split_multiline
from service.store.records import ElementRow, NewElement


def upload_row_elements(r: Any) -> tuple[list[ElementRow], NDArray[np.float64]]:
    """The elements of one upload row (``id, upload_id, wkb, classes, scores``) and their bounding boxes."""
    if r.wkb is None:
        return [], np.zeros((0, 4))
    wkbs, bounds = split_multiline(bytes(r.wkb))
    pk = int(r.id)
    rows = [
        ElementRow(pk, LAYER_LOCAL, cls, w, score, None, pk, upload_id=r.upload_id, index=i)
        for i, (cls, w, score) in enumerate(zip(orjson.loads(r.classes), wkbs, orjson.loads(r.scores), strict=True))
    ]
    return rows, bounds


def _attrs_json(record: NewElement) -> str | None:
    return None if record.attributes is None else orjson.dumps(record.attributes).decode()


def pg_element_params(records: Sequence[NewElement]) -> dict[str, Any]:
    els = [{"cls": r.cls, "score": r.score, "attributes": r.attributes} for r in records]
    return {"els": orjson.dumps(els).decode(), "multi": encode_multiline([r.lonlat for r in records])[0]}


def sqlite_element_rows(
    records: Sequence[NewElement], idx: Any, wkbs: Sequence[bytes], bounds: Any, layer: str, version_id: int
) -> list[dict[str, Any]]:
    return [
        {
            "layer": layer,
            "cls": records[i].cls,
            "wkb": wkbs[i],
            "minx": float(bounds[i, 0]),
            "miny": float(bounds[i, 1]),
            "maxx": float(bounds[i, 2]),
            "maxy": float(bounds[i, 3]),
            "score": records[i].score,
            "attributes": _attrs_json(records[i]),
            "version_id": version_id,
        }  # fmt: skip
        for i in idx
    ]


def content_hash(records: Sequence[NewElement]) -> str:
    h = hashlib.sha256()
    for r in records:
        h.update(r.cls.encode())
        h.update(r.lonlat.astype("<f8").tobytes())
        h.update(orjson.dumps(r.attributes, option=orjson.OPT_SORT_KEYS))
        h.update(b"" if r.score is None else repr(float(r.score)).encode())
    return h.hexdigest()
