"""The duplicate-key check of JSON bodies: the counting fast path never accepts what the scanner refuses."""

from __future__ import annotations

import re

import orjson
import pytest
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel

from service.maps.schemas import MapImportIn
from service.routing import _no_duplicates_fast, _validate, duplicate_key
from service.uploads.schemas import UploadIn
from tests.helpers import upload_body

_UPLOAD = orjson.dumps(upload_body(elements=[
    {"class": "divider", "points": [[5.0, -2.0], [25.0, -2.1]], "score": 0.91},
    {"class": "ped_crossing", "points": [[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 1.0]]},
]))  # fmt: skip
_IMPORT = orjson.dumps({"source": "s", "layer": "hd", "version": "v1", "data": {"type": "FeatureCollection",
    "features": [{"type": "Feature", "properties": {"class": "divider", "lanes": {"n": 2}},
                  "geometry": {"type": "LineString", "coordinates": [[9.52, 47.14], [9.521, 47.14]]}}]}})  # fmt: skip


def _with_duplicate_after(raw: bytes, brace: int) -> bytes:
    """``raw`` with the first key of the object opened at byte ``brace`` written twice, first with 0 (a parser
    keeps the last value, so the body still fits its schema)."""
    m = re.compile(rb'"[^"]*":').match(raw, brace + 1)
    assert m is not None
    return raw[: brace + 1] + m.group() + b"0," + raw[brace + 1 :]


@pytest.mark.parametrize(("model", "raw"), [(UploadIn, _UPLOAD), (MapImportIn, _IMPORT)], ids=["upload", "import"])
def test_a_duplicate_in_any_object_is_refused_and_a_clean_body_passes_fast(model: type[BaseModel], raw: bytes) -> None:
    assert _no_duplicates_fast(raw, _validate(model, raw))
    braces = [i for i, b in enumerate(raw) if b == ord("{")]
    assert len(braces) >= 3
    for brace in braces:
        dup = _with_duplicate_after(raw, brace)
        assert duplicate_key(dup) is not None
        assert not _no_duplicates_fast(dup, model.model_validate_json(dup))
        with pytest.raises(RequestValidationError, match="duplicate object key"):
            _validate(model, dup)


def test_spaced_and_escaped_bodies_fall_back_to_the_scanner() -> None:
    spaced = _UPLOAD.replace(b'"score":', b'"score" :', 1)
    assert not _no_duplicates_fast(spaced, _validate(UploadIn, spaced))
    escaped = _UPLOAD.replace(b'"trip7"', b'"trip\\u0037"', 1)
    assert not _no_duplicates_fast(escaped, _validate(UploadIn, escaped))
