"""A small typed client for the prior service: upload online maps, fetch fused priors, page raw elements, run
the served models (predict, encode, models)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import httpx

from service.inference.schemas import ARROW_STREAM, EncodeIn, PredictOptions, sweep_to_arrow
from service.uploads.schemas import UploadIn


class PriorServiceError(Exception):
    """A problem+json answer: ``status``, ``field`` and the whole ``problem`` document."""

    def __init__(self, status: int, problem: dict[str, Any]) -> None:
        super().__init__(f"{status}: {problem.get('detail', problem)}")
        self.status = status
        self.problem = problem
        self.field = problem.get("field")


class PriorClient:
    def __init__(self, base_url: str, key: str, timeout: float = 10.0, **kw: Any) -> None:
        self._http = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {key}"}, timeout=timeout, **kw)

    def __enter__(self) -> PriorClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _check(self, r: httpx.Response) -> httpx.Response:
        if r.status_code >= 400:
            try:
                problem = r.json()
            except ValueError:
                problem = {"detail": r.text}
            raise PriorServiceError(r.status_code, problem)
        return r

    def upload(self, body: UploadIn | dict[str, Any]) -> dict[str, Any]:
        """POST /v1/uploads; validated locally first. Retries of the same body are safe (idempotent)."""
        # Validated from JSON, as the server does (strict types: a JSON number, never a numeric string).
        model = body if isinstance(body, UploadIn) else UploadIn.model_validate_json(json.dumps(body))
        payload = model.model_dump(mode="json", by_alias=True, exclude_none=True)
        return self._check(self._http.post("/v1/uploads", json=payload)).json()  # type: ignore[no-any-return]

    def priors(self, lat: float, lon: float, yaw: float, **params: Any) -> dict[str, Any]:
        """GET /v1/priors (layers, range_x, range_y, search_radius, max_local, points, max_age_s, trip_id)."""
        q = {"lat": lat, "lon": lon, "yaw": yaw, **{k: v for k, v in params.items() if v is not None}}
        if isinstance(q.get("layers"), list | tuple):
            q["layers"] = ",".join(q["layers"])
        return self._check(self._http.get("/v1/priors", params=q)).json()  # type: ignore[no-any-return]

    def elements(self, bbox: tuple[float, float, float, float], layer: str | None = None,
                 limit: int = 1000) -> Iterator[dict[str, Any]]:  # fmt: skip
        """Every GeoJSON feature in ``bbox``, following ``next`` cursors."""
        params: dict[str, Any] = {"bbox": ",".join(map(str, bbox)), "limit": limit}
        if layer:
            params["layer"] = layer
        while True:
            page = self._check(self._http.get("/v1/elements", params=params)).json()
            yield from page["features"]
            if "next" not in page:
                return
            params["cursor"] = page["next"]

    def capabilities(self) -> dict[str, Any]:
        return self._check(self._http.get("/v1/capabilities")).json()  # type: ignore[no-any-return]

    def models(self) -> list[dict[str, Any]]:
        """GET /v1/models: the served models (name, model id, config hash, prior layers, window, ...)."""
        return self._check(self._http.get("/v1/models")).json()["models"]  # type: ignore[no-any-return]

    def predict(self, pose: dict[str, float], sweep: Any, **options: Any) -> dict[str, Any]:
        """POST /v1/predict with the sweep ((N, 4) or (N, 5) float32 array) as an Arrow IPC stream; options:
        model, layers, hd_mode, trip_id, timestamp, store, upload_id (validated locally first)."""
        import numpy as np

        opts = PredictOptions.model_validate_json(
            json.dumps({"pose": pose, **{k: v for k, v in options.items() if v is not None}})
        )
        body = sweep_to_arrow(np.asarray(sweep, np.float32), opts.model_dump(mode="json", exclude_none=True))
        r = self._http.post("/v1/predict", content=body, headers={"content-type": ARROW_STREAM})
        return self._check(r).json()  # type: ignore[no-any-return]

    def encode(self, vectors: list[dict[str, Any]] | None = None, pose: dict[str, float] | None = None,
               **options: Any) -> dict[str, Any]:  # fmt: skip
        """POST /v1/encode (JSON form): [VEC] embeddings of ego-frame vectors, or of the store's priors at a pose."""
        body = EncodeIn.model_validate_json(json.dumps({"vectors": vectors, "pose": pose, **options}))
        payload = body.model_dump(mode="json", by_alias=True, exclude_none=True)
        return self._check(self._http.post("/v1/encode", json=payload)).json()  # type: ignore[no-any-return]

    def put_sweep(self, upload_id: str, sweep: Any) -> dict[str, Any]:
        """PUT /v1/uploads/{upload_id}/sweep: attach the LiDAR sweep ((N, 4 or 5) float32) to this vehicle's upload."""
        import numpy as np

        body = sweep_to_arrow(np.asarray(sweep, np.float32), {})
        r = self._http.put(f"/v1/uploads/{upload_id}/sweep", content=body, headers={"content-type": ARROW_STREAM})
        return self._check(r).json()  # type: ignore[no-any-return]

    def submit_job(self, body: dict[str, Any]) -> dict[str, Any]:
        """POST /v1/jobs (ops): a batch job (``{"kind": "reencode" | "consolidate", "bbox": [...], ...}``)."""
        return self._check(self._http.post("/v1/jobs", json=body)).json()  # type: ignore[no-any-return]

    def job(self, job_id: str | int) -> dict[str, Any]:
        """GET /v1/jobs/{id} (ops): the job's state and progress."""
        return self._check(self._http.get(f"/v1/jobs/{job_id}")).json()  # type: ignore[no-any-return]
