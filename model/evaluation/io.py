"""Reading ground-truth / prediction files (JSON or gzipped JSON) and writing results.

Every problem is an :class:`EvalInputError` whose message names the file, the sample token and the field.
"""

from __future__ import annotations

import gzip
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from model.conventions import HD_CLASSES
from model.evaluation.samples import Checked, EvalInputError, Sample, check_sample, where

GZIP_MAGIC = b"\x1f\x8b"


def read_json(path: Path | str) -> Any:
    """Parse ``path``; gzip is recognised by its magic bytes, whatever the suffix."""
    path = Path(path)
    try:
        data = path.read_bytes()
        if data[:2] == GZIP_MAGIC:
            data = gzip.decompress(data)
    except FileNotFoundError:
        raise EvalInputError(f"{path}: no such file") from None
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise EvalInputError(f"{path}: unreadable file ({exc})") from None
    try:
        return orjson.loads(data)  # twice as fast as json on float-heavy files
    except orjson.JSONDecodeError:
        pass
    # orjson refuses NaN / Infinity; the standard parser reads them (so that the validator can name the
    # non-finite coordinate) and gives the position of real syntax errors.
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise EvalInputError(f"{path}: malformed file: not UTF-8 ({exc})") from None
    except json.JSONDecodeError as exc:
        raise EvalInputError(f"{path}: malformed file: invalid JSON at line {exc.lineno} column {exc.colno}") from None


def write_json(path: Path | str, doc: Any) -> None:
    """Write ``doc`` as indented JSON (gzipped when the name ends in ``.gz``)."""
    path = Path(path)
    text = json.dumps(doc, indent=2) + "\n"
    if path.suffix == ".gz":
        with gzip.open(path, "wt", encoding="utf-8") as fh:
            fh.write(text)
    else:
        path.write_text(text, encoding="utf-8")


def evaluator_pred_document(samples: Sequence[Sample]) -> dict[str, Any]:
    """Samples (a mapper's answers) as the evaluator's PRED document (docs/evaluation.md; ``load_samples`` reads
    it back), points rounded to millimetres."""
    docs = []
    for s in samples:
        labels = np.asarray(s.labels, dtype=np.int64)
        scores = np.asarray(s.scores, dtype=np.float64)
        preds = [
            {"label": HD_CLASSES[int(lab)], "points": np.round(np.asarray(pts, dtype=np.float64), 3).tolist(),
             "score": round(float(sc), 5)}
            for lab, pts, sc in zip(labels, s.points, scores, strict=True)
        ]  # fmt: skip
        docs.append({"token": s.token, "predictions": preds})
    return {"samples": docs}


def _item(item: Any, loc: str, fields: tuple[str, ...]) -> list[Any]:
    if not isinstance(item, dict):
        raise EvalInputError(f"{loc}: must be an object with {', '.join(fields)}")
    values = []
    for name in fields:
        if name not in item or item[name] is None:
            what = "missing score" if name == "score" else "missing field"
            raise EvalInputError(f"{loc}.{name}: {what}")
        values.append(item[name])
    return values


def parse_samples(doc: Any, is_pred: bool, source: str = "") -> list[Checked]:
    """Validated samples of a GT (``elements``) or prediction (``predictions``) document."""
    kind = "predictions" if is_pred else "elements"
    fields = ("label", "points", "score") if is_pred else ("label", "points")
    if not isinstance(doc, dict) or not isinstance(doc.get("samples"), list):
        raise EvalInputError(f'{source}: malformed file: expected an object with a "samples" list')
    out: list[Checked] = []
    for i, raw in enumerate(doc["samples"]):
        if not isinstance(raw, dict):
            raise EvalInputError(f"{source}: samples[{i}]: malformed sample: must be an object")
        token = raw.get("token")
        if not isinstance(token, str) or not token:
            raise EvalInputError(f"{source}: samples[{i}].token: missing or not a non-empty string")
        loc = where(token, i, source)
        items = raw.get(kind)
        if not isinstance(items, list):
            raise EvalInputError(f"{loc}: {kind}: missing field or not a list")
        rows = [_item(item, f"{loc}: {kind}[{j}]", fields) for j, item in enumerate(items)]
        labels = [r[0] for r in rows]
        points = [r[1] for r in rows]
        scores = [r[2] for r in rows] if is_pred else None
        out.append(check_sample(Sample(token, labels, points, scores), is_pred, i, source))
    return out


def load_samples(path: Path | str, is_pred: bool) -> list[Checked]:
    """Validated samples of a GT or prediction file (``.json`` or ``.json.gz``)."""
    return parse_samples(read_json(path), is_pred, str(path))
