"""CLI commands of the service wing: serve, db upgrade, keys, map imports."""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import TextColumn

from model.cli_common import fail, progress_bar
from service.settings import DEFAULT_DB_URL

err = Console(stderr=True, soft_wrap=True)
DbOpt = typer.Option(None, "--db", help=f"SQLAlchemy URL (default: $PRIORDRIVE_DB or {DEFAULT_DB_URL})")


def _db(url: str | None) -> str:
    return url or os.environ.get("PRIORDRIVE_DB") or DEFAULT_DB_URL


def _runner_lock() -> str:
    """A lock file of this server's own (removed at exit): its workers' runner threads take turns on it."""
    import atexit
    import tempfile

    fd, path = tempfile.mkstemp(prefix="priordrive-jobs-", suffix=".lock")
    os.close(fd)
    atexit.register(Path(path).unlink, missing_ok=True)
    return path


def serve(
    db: str | None = DbOpt,
    host: str | None = typer.Option(None, help="bind address (default: $PRIORDRIVE_HOST or 127.0.0.1)"),
    port: int | None = typer.Option(None, help="port (default: $PRIORDRIVE_PORT or 8000)"),
    workers: int | None = typer.Option(
        None, min=1, help="uvicorn worker processes (default: $PRIORDRIVE_WORKERS or 1)"
    ),
    log_format: str | None = typer.Option(None, "--log-format", help="request log: json | text (default json)"),
    metrics_dir: str | None = typer.Option(None, "--metrics-dir", help="prometheus multiprocess folder (emptied)"),
    metrics_port: int | None = typer.Option(None, "--metrics-port", help="serve /metrics here, without a key"),
    model: list[str] = typer.Option(
        [],
        "--model",
        help="a shipped model name or a checkpoint folder to serve; repeatable; the first is the "
        "default (default: $PRIORDRIVE_MODELS or priordrive)",
    ),
    jobs_runner: bool = typer.Option(
        True,
        "--jobs-runner/--no-jobs-runner",
        help="run submitted jobs (POST /v1/jobs) in a thread of one worker at a time",
    ),
) -> None:
    """Run the HTTP API (uvicorn); one log line per request on stderr; Prometheus metrics (docs/api.md)."""
    import uvicorn

    from model.mapper.predictor import WeightsError
    from service.inference.registry import ModelRegistry
    from service.observability.logs import log_config
    from service.observability.serving import prepare
    from service.settings import Settings
    from service.store.engine import is_sqlite, upgrade_schema

    settings = Settings()
    host = settings.host if host is None else host
    port = settings.port if port is None else port
    workers = settings.workers if workers is None else workers
    url = _db(db)
    os.environ["PRIORDRIVE_DB"] = url
    try:
        fmt = prepare(host, log_format, metrics_dir, metrics_port)
    except ValueError as exc:
        fail(str(exc))
    if settings.db_read and is_sqlite(url):
        fail("PRIORDRIVE_DB_READ (hot standbys) needs a PostgreSQL --db / PRIORDRIVE_DB")
    os.environ["PRIORDRIVE_JOBS_RUNNER"] = "true" if jobs_runner else "false"
    if jobs_runner and not settings.jobs_runner_lock:  # one runner (and at most one local Ray) for all workers
        os.environ["PRIORDRIVE_JOBS_RUNNER_LOCK"] = _runner_lock()
    if model:
        settings = settings.model_copy(update={"models": list(model)})
        os.environ["PRIORDRIVE_MODELS"] = json.dumps(list(model))
    try:  # refuse to start on missing or corrupt weights, before any worker does
        ModelRegistry.load(settings.models)
    except WeightsError as exc:
        fail(f"--model: {exc}")
    if is_sqlite(url):
        upgrade_schema(url)  # once here, so that workers do not race on it
    uvicorn.run("service.app:app_from_env", factory=True, host=host, port=port, workers=workers,
                log_config=log_config(fmt), log_level="warning", access_log=False)  # fmt: skip


db_app = typer.Typer(help="Database schema.", no_args_is_help=True)


@db_app.command("upgrade")
def db_upgrade(db: str | None = DbOpt, revision: str = typer.Option("head")) -> None:
    """Create or upgrade the schema (Alembic)."""
    from sqlalchemy.exc import SQLAlchemyError

    from service.store import upgrade_schema

    try:
        upgrade_schema(_db(db), revision)
    except SQLAlchemyError as exc:
        fail(f"cannot upgrade {_db(db)}: {exc.__class__.__name__}: {str(exc).splitlines()[0]}")
    err.print(f"schema at {revision} on {_db(db).split('@')[-1]}")


keys_app = typer.Typer(help="API keys.", no_args_is_help=True)


@keys_app.command("create")
def keys_create(
    role: str = typer.Option(..., help="vehicle | researcher | ops"),
    vehicle_id: str | None = typer.Option(None, "--vehicle-id", help="the vehicle a vehicle key uploads as"),
    db: str | None = DbOpt,
) -> None:
    """Create a key; the key is printed as the last line (it is stored only hashed)."""
    from service.auth.keys import Role, create_key

    try:
        role_v = Role(role)
    except ValueError:
        fail(f"--role must be one of {', '.join(r.value for r in Role)}")
    store, engine = _open(db)
    from sqlalchemy.exc import SQLAlchemyError

    from service.store import unit_of_work

    try:
        with unit_of_work(engine, write=True) as conn:
            key, key_id = create_key(store, conn, role_v, vehicle_id)
    except ValueError as exc:
        fail(str(exc))
    except SQLAlchemyError as exc:
        fail(f"cannot create a key on {_db(db).split('@')[-1]}: {str(exc).splitlines()[0]}")
    err.print(f"created {role_v.value} key #{key_id}" + (f" for vehicle {vehicle_id}" if vehicle_id else ""))
    print(key)


@keys_app.command("revoke")
def keys_revoke(
    prefix: str = typer.Argument(..., help="the key's first 11 characters"), db: str | None = DbOpt
) -> None:
    """Revoke keys by prefix."""
    from sqlalchemy.exc import SQLAlchemyError

    from service.store import unit_of_work

    store, engine = _open(db)
    try:
        with unit_of_work(engine, write=True) as conn:
            n = store.keys.revoke_key(conn, prefix)
    except SQLAlchemyError as exc:
        fail(f"cannot revoke on {_db(db).split('@')[-1]}: {str(exc).splitlines()[0]}")
    if not n:
        fail(f"no key with prefix {prefix!r}")
    err.print(f"revoked {n} key(s)")


def _open(db: str | None):  # type: ignore[no-untyped-def]
    from sqlalchemy.exc import SQLAlchemyError

    from service.repositories import Store
    from service.store import make_engine, upgrade_schema
    from service.store.engine import is_sqlite

    url = _db(db)
    try:
        if is_sqlite(url):
            upgrade_schema(url)
        engine = make_engine(url)
        return Store(engine.dialect.name), engine
    except (SQLAlchemyError, ValueError) as exc:
        fail(f"cannot open database {url.split('@')[-1]}: {str(exc).splitlines()[0]}")


import_app = typer.Typer(help="Import maps into the store (idempotent per source + version).", no_args_is_help=True)


def _import(
    db: str | None, source: str, layer: str, version: str, load: Callable[[], list], licence: str | None
) -> None:  # type: ignore[type-arg]
    from sqlalchemy.exc import SQLAlchemyError

    from service.maps.importers import MapImportError, run_import
    from service.store import StoreConflict, unit_of_work

    store, engine = _open(db)
    t0 = time.perf_counter()
    try:
        records = load()
        with progress_bar(
            TextColumn("[bold]{task.description}"), console=err, transient=not sys.stderr.isatty()
        ) as bar:
            task = bar.add_task(f"importing {source}@{version}", total=len(records))
            with unit_of_work(engine, write=True) as conn:
                result = run_import(conn, store, source, layer, version, records, licence,
                                    progress=lambda n: bar.advance(task, n))  # fmt: skip
    except (MapImportError, StoreConflict, OSError) as exc:
        fail(str(exc))
    except SQLAlchemyError as exc:
        fail(f"database error: {str(exc).splitlines()[0]}")
    dt = time.perf_counter() - t0
    err.print(f"{result.status}: {result.elements} {layer} elements of {source}@{version} in {dt:.2f} s")


def _existing(path: Path) -> Path:
    if not path.is_file():
        fail(f"no such file: {path}")
    return path


def _import_world(path: Path, db: str | None, source: str | None, synthesize_hd: bool = False) -> None:
    from sqlalchemy.exc import SQLAlchemyError

    from model.worlds import load_world
    from model.worlds.errors import WorldSourceError
    from service.maps.importers import MapImportError, run_world_import, world_imports
    from service.store import StoreConflict, unit_of_work

    store, engine = _open(db)
    t0 = time.perf_counter()
    try:
        imports = world_imports(load_world(path, synthesize_hd=synthesize_hd), source)
        total = sum(len(i.records) for i in imports)
        with progress_bar(
            TextColumn("[bold]{task.description}"), console=err, transient=not sys.stderr.isatty()
        ) as bar:
            task = bar.add_task(f"importing {path.name}", total=total)
            with unit_of_work(engine, write=True) as conn:
                results = run_world_import(conn, store, imports, progress=lambda n: bar.advance(task, n))
    except (WorldSourceError, MapImportError, StoreConflict, OSError) as exc:
        fail(str(exc))
    except SQLAlchemyError as exc:
        fail(f"database error: {str(exc).splitlines()[0]}")
    dt = time.perf_counter() - t0
    for r in results:
        err.print(f"{r.status}: {r.elements} {r.layer} elements of {r.source}@{r.version}")
    err.print(f"done in {dt:.2f} s")


SourceOpt = typer.Option(None, help="source name prefix (default <format>-<name>); layers get -sd / -hd")


@import_app.command("osm")
def import_osm(
    file: Path = typer.Argument(..., help="OpenStreetMap .osm.pbf / .osm file"),
    synthesize_hd: bool = typer.Option(False, "--synthesize-hd", help="also build synthesized HD lanes"),
    source: str | None = SourceOpt,
    db: str | None = DbOpt,
) -> None:
    """SD road centerlines of drivable highway classes with their tags (optionally synthesized HD)."""
    _import_world(file, db, source, synthesize_hd)


@import_app.command("av2")
def import_av2(directory: Path = typer.Argument(..., help="an Argoverse 2 log folder"),
               source: str | None = SourceOpt, db: str | None = DbOpt) -> None:  # fmt: skip
    """Argoverse 2 HD map crop (dividers, boundaries, crossings, lane centerlines)."""
    _import_world(directory, db, source)


@import_app.command("lanelet2")
def import_lanelet2(file: Path = typer.Argument(..., help="a Lanelet2 .osm map"),
                    source: str | None = SourceOpt, db: str | None = DbOpt) -> None:  # fmt: skip
    """Lanelet2 HD map (line_thin/thick dividers, road borders and curbs, crosswalks, lanelet centerlines)."""
    _import_world(file, db, source)


@import_app.command("opendrive")
def import_opendrive(file: Path = typer.Argument(..., help="an ASAM OpenDRIVE .xodr road network"),
                     source: str | None = SourceOpt, db: str | None = DbOpt) -> None:  # fmt: skip
    """OpenDRIVE HD layer (road marks as dividers, carriageway contours, crosswalk objects, lane centerlines)."""
    _import_world(file, db, source)


@import_app.command("geojson")
def import_geojson(
    file: Path = typer.Argument(..., help="GeoJSON FeatureCollection (WGS84), optionally .gz"),
    layer: str = typer.Option(..., help="sd | hd"),
    source: str = typer.Option(..., help="source name"),
    version: str | None = typer.Option(None, help="version (default: the file's SHA-256 prefix)"),
    licence: str | None = typer.Option(None, help="licence text stored with the version"),
    db: str | None = DbOpt,
) -> None:
    """Features with a `class` property; LineString, MultiLineString and Polygon (ring) geometries."""
    from service.maps.importers import MAP_LAYERS, file_digest, geojson_records, read_geojson

    if layer not in MAP_LAYERS:
        fail(f"--layer must be one of {', '.join(MAP_LAYERS)}")
    path = _existing(file)
    _import(db, source, layer, version or file_digest(path), lambda: geojson_records(read_geojson(path), layer),
            licence)  # fmt: skip
