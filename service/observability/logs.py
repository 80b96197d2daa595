"""Request logs through the standard logging module: one line per request on the ``priordrive.access`` logger.

``priordrive serve --log-format json|text`` (``PRIORDRIVE_LOG_FORMAT``) picks the formatter; every uvicorn
worker configures logging from the same ``log_config`` dict. The line carries the fields of
``ACCESS_FIELDS`` only: no header (so never the API key nor Authorization), no query string, no body.
"""

from __future__ import annotations

import logging
from datetime import UTC, datetime
from typing import Any, Final

import orjson

ACCESS_LOGGER: Final = "priordrive.access"
LOG_FORMATS: Final = ("json", "text")
# The request log's fields, in this order (principal_id / role are null for anonymous requests).
ACCESS_FIELDS: Final = ("request_id", "method", "route", "path", "status", "duration_ms", "request_bytes",
                        "response_bytes", "principal_id", "role", "client")  # fmt: skip
_STD = frozenset(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message", "asctime"}


class JsonFormatter(logging.Formatter):
    """One JSON object per record: time, level, logger, message and the record's extra fields."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict[str, Any] = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
            "pid": record.process,  # which uvicorn worker
        }
        out.update({k: v for k, v in record.__dict__.items() if k not in _STD and not k.startswith("_")})
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return orjson.dumps(out, default=str).decode()


class TextFormatter(logging.Formatter):
    """Human-readable: the message followed by the extra fields as key=value."""

    def format(self, record: logging.LogRecord) -> str:
        extra = " ".join(f"{k}={v}" for k, v in record.__dict__.items() if k not in _STD and not k.startswith("_"))
        ts = datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds")
        line = f"{ts} {record.levelname} {record.name}: {record.getMessage()}"
        return f"{line} {extra}" if extra else line


def log_config(fmt: str, level: str = "INFO") -> dict[str, Any]:
    """A ``logging.config.dictConfig`` dict (uvicorn's ``log_config``): our loggers and uvicorn's on stderr."""
    if fmt not in LOG_FORMATS:
        raise ValueError(f"log format must be one of {', '.join(LOG_FORMATS)}")
    cls = JsonFormatter if fmt == "json" else TextFormatter
    handler = {"class": "logging.StreamHandler", "formatter": "main", "stream": "ext://sys.stderr"}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"main": {"()": f"{cls.__module__}.{cls.__qualname__}"}},
        "handlers": {"main": handler},
        "loggers": {
            "priordrive": {"handlers": ["main"], "level": level, "propagate": False},
            "uvicorn": {"handlers": ["main"], "level": "WARNING", "propagate": False},
            "uvicorn.error": {"level": "WARNING"},
            "uvicorn.access": {"handlers": [], "level": "WARNING", "propagate": False},
        },
    }


def access_logger() -> logging.Logger:
    return logging.getLogger(ACCESS_LOGGER)
