"""What `priordrive serve` sets up before uvicorn starts its workers: the metrics folder and port, log format, the
key of the opaque vehicle ids."""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import tempfile
from pathlib import Path

from service.observability.logs import LOG_FORMATS

ENV_METRICS_DIR = "PRIORDRIVE_METRICS_DIR"
ENV_METRICS_PORT = "PRIORDRIVE_METRICS_PORT"
ENV_LOG_FORMAT = "PRIORDRIVE_LOG_FORMAT"
MULTIPROC_ENV = "PROMETHEUS_MULTIPROC_DIR"
ENV_OPAQUE_ID_KEY = "PRIORDRIVE_OPAQUE_ID_KEY"


def prepare_multiprocess_dir(path: str | None) -> Path:
    """Empty (or create) the multiprocess folder and export it; a temporary one when unset.

    Imports nothing of prometheus-client: it must first be imported (in the workers, and in this process when
    uvicorn runs a single worker here) with PROMETHEUS_MULTIPROC_DIR already set."""
    folder = Path(path) if path else Path(tempfile.mkdtemp(prefix="priordrive-metrics-"))
    folder.mkdir(parents=True, exist_ok=True)
    for f in folder.glob("*.db"):  # stale samples of an earlier run would be summed in
        f.unlink()
    os.environ[MULTIPROC_ENV] = str(folder)
    return folder


def prepare(host: str, log_format: str | None, metrics_dir: str | None, metrics_port: int | None) -> str:
    """Exports the choices for the workers (their Settings read them), empties the multiprocess folder and, with a
    metrics port, serves every worker's metrics there from this (the supervising) process. Returns the log format.

    Raises ValueError on a bad choice (the CLI turns it into exit 2)."""
    # One key of the opaque ids vehicles see (service/priors/service.py Viewer) for all workers of this server.
    os.environ.setdefault(ENV_OPAQUE_ID_KEY, secrets.token_hex(16))
    fmt = log_format or os.environ.get(ENV_LOG_FORMAT) or "json"
    if fmt not in LOG_FORMATS:
        raise ValueError(f"--log-format must be one of {', '.join(LOG_FORMATS)}")
    os.environ[ENV_LOG_FORMAT] = fmt
    if metrics_port is None and os.environ.get(ENV_METRICS_PORT):
        metrics_port = int(os.environ[ENV_METRICS_PORT])
    explicit = metrics_dir or os.environ.get(ENV_METRICS_DIR)
    folder = prepare_multiprocess_dir(explicit)
    if not explicit:
        atexit.register(shutil.rmtree, folder, ignore_errors=True)
    if metrics_port is not None:
        # Imported only now: prometheus-client must see PROMETHEUS_MULTIPROC_DIR from its first import on.
        from prometheus_client import start_http_server

        from service.observability.metrics import registry

        os.environ[ENV_METRICS_PORT] = str(metrics_port)
        try:
            start_http_server(metrics_port, addr=host, registry=registry())
        except OSError as exc:
            raise ValueError(f"cannot serve metrics on {host}:{metrics_port}: {exc.strerror or exc}") from exc
    return fmt
