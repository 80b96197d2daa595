"""``priordrive fleet run``: the fleet simulator (``clients/fleet.py``) against a server, or against one it starts.

Without ``--server`` it makes a throwaway embedded (SQLite) store, imports the split's realistic priors into it --
the build's SD prior and its HD-EX ``outdated`` map of every world the split drives (rebuilt from the manifest:
``model.priorbench.prior_worlds.rebuild_prior_worlds``; as prior layers, ``hdex.prior_map``: the three HD classes with
overlapping crossings merged, what PriorBench's frames are cut from) -- makes
one vehicle key per vehicle and an ops key, and runs ``priordrive serve`` on a free loopback port as a subprocess.
The local layer starts empty. Never the stand-in maps, never ground truth.

Report: a table on stderr, ``fleet.json``, ``fleet.png`` (mAP per lap; prior vectors per frame per layer) and
each lap's uploaded maps as a prediction file (``lapN.pred.json``) in ``--out``, and as the last stdout line one JSON object ``{"laps": [{"lap": 1, "mAP": ...}, ...]}``.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from clients.local_server import ServerStartError, start_serve
from model.cli_common import fail
from model.cli_common import stderr as _stderr

if TYPE_CHECKING:
    from sqlalchemy import Connection

    from clients.fleet import LapResult
    from model.priorbench.loader import BenchReader
    from model.priorbench.prior_worlds import PriorWorlds
    from service.repositories import Store

fleet_app = typer.Typer(help="The fleet simulator: vehicles drive PriorBench trips through a server, lap by lap.",
                        no_args_is_help=True)  # fmt: skip

_REPO = Path(__file__).resolve().parent.parent  # `python -m cli` of this very checkout
_TABLE_WIDTH = 150
_SERVER_ENV = {"PRIORDRIVE_LOG_FORMAT": "text", "PRIORDRIVE_TIMEOUT_REQUEST_S": "120"}


def _source_name(world: str) -> str:
    safe = "".join(c if c.isalnum() or c in "._-" else "-" for c in world)
    return f"pb-{safe}"[:48]  # + "-sd" / "-hd": the store's 64-character source names


def import_priors(db_url: str, reader: BenchReader, split: str) -> list[str]:
    """The split's SD and HD-EX outdated maps into the store at ``db_url``; a line per imported layer."""
    from model.priorbench.config import HDEX_OUTDATED
    from model.priorbench.prior_worlds import rebuild_prior_worlds
    from service.repositories import Store
    from service.store import make_engine, unit_of_work, upgrade_schema

    upgrade_schema(db_url)
    engine = make_engine(db_url)
    try:
        with unit_of_work(engine, write=True) as conn:
            worlds = rebuild_prior_worlds(reader.manifest, split, HDEX_OUTDATED)
            return import_prior_worlds(conn, Store(engine.dialect.name), worlds)
    finally:
        engine.dispose()


def import_prior_worlds(conn: Connection, store: Store, worlds: list[PriorWorlds]) -> list[str]:
    """Rebuilt prior worlds' SD and HD layers in the caller's transaction; a line per imported layer."""
    from model.priorbench.hdex import prior_map
    from service.maps.importers import run_world_import, world_imports

    lines = []
    for pw in worlds:
        hd = prior_map(pw.hd)  # what PriorBench's frames are cut from (``model.priorbench.prior_worlds.prior_layer``)
        imports = [*world_imports(pw.sd, _source_name(pw.name)), *world_imports(hd, _source_name(pw.name))]
        for r in run_world_import(conn, store, imports):
            lines.append(f"{r.status}: {r.elements} {r.layer} elements of {r.source}@{r.version}")
    return lines


def make_keys(db_url: str, vehicles: int) -> tuple[list[str], str]:
    """One vehicle key per simulated vehicle (vehicle ids fleet-veh0, ...) and an ops key."""
    from service.auth.keys import Role, create_key
    from service.repositories import Store
    from service.store import make_engine, unit_of_work

    engine = make_engine(db_url)
    try:
        with unit_of_work(engine, write=True) as conn:
            store = Store(engine.dialect.name)
            keys = [create_key(store, conn, Role.VEHICLE, f"fleet-veh{v}")[0] for v in range(vehicles)]
            return keys, create_key(store, conn, Role.OPS, None)[0]
    finally:
        engine.dispose()


@contextmanager
def local_server(
    reader: BenchReader, split: str, vehicles: int, model: str | None
) -> Iterator[tuple[str, list[str], str]]:
    """A ``priordrive serve`` on a throwaway SQLite store holding the split's SD and HD-EX outdated maps:
    (base URL, vehicle keys, ops key); stopped and deleted afterwards."""
    with tempfile.TemporaryDirectory(prefix="priordrive-fleet-") as tmp:
        db = f"sqlite:///{Path(tmp) / 'store.db'}"
        t0 = time.perf_counter()
        for line in import_priors(db, reader, split):
            _stderr.print(line, highlight=False, soft_wrap=True)
        keys, ops = make_keys(db, vehicles)
        _stderr.print(f"store {db} ready in {time.perf_counter() - t0:.1f} s", highlight=False, soft_wrap=True)
        args = ["--db", db, *(["--model", model] if model is not None else [])]
        try:
            server = start_serve(args, env={**os.environ, **_SERVER_ENV}, cwd=_REPO, log=Path(tmp) / "server.log")
        except ServerStartError as e:
            fail(str(e))
        try:
            _stderr.print(f"serving on {server.base} (pid {server.proc.pid})", highlight=False)
            yield server.base, keys, ops
        finally:
            server.stop()


def _table(laps: list[LapResult], title: str) -> Any:
    from rich.table import Table

    from model.conventions import HD_CLASSES, LAYERS

    crowd = any(r.crowd is not None for r in laps)
    short = {"ped_crossing": "ped", "divider": "div", "boundary": "bnd"}
    table = Table("lap", "frames", "err", "mAP", *(short[c] for c in HD_CLASSES), *LAYERS, "maps",
                  *(["crowd"] if crowd else []), "fps", "jobs after", title=title)  # fmt: skip
    for r in laps:
        d = r.to_dict()
        table.add_row(
            str(r.lap), str(r.frames), str(r.errors), f"{d['mAP']:.2f}", *[f"{d['AP'][c]:.1f}" for c in HD_CLASSES],
            *[f"{d['priors_per_frame'][k]:.1f}" for k in LAYERS], f"{d['local_maps_per_frame']:.2f}",
            *([f"{d['crowd_mAP']:.2f}" if r.crowd is not None else "-"] if crowd else []), f"{d['fps'] or 0:.2f}",
            ", ".join(f"{k} {v.split(' (')[0]}" for k, v in r.jobs.items()) or "-",
        )  # fmt: skip
    return table


def plot_laps(laps: list[LapResult], path: Path, title: str) -> None:
    """mAP per lap (and the crowd layer copied as the prediction, when served); prior vectors per frame per layer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from model.conventions import LAYERS, SERVED_LAYERS

    x = [r.lap for r in laps]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    a.plot(x, [100 * r.result.map for r in laps], "o-", label="uploaded maps")
    if any(r.crowd is not None for r in laps):
        a.plot([r.lap for r in laps if r.crowd], [100 * r.crowd.map for r in laps if r.crowd], "s--",
               label="crowd layer (passthrough)")  # fmt: skip
    a.set(xlabel="lap", ylabel="mAP (%)", title="mAP per lap", xticks=x)
    a.legend()
    for k in [k for k in SERVED_LAYERS if k in LAYERS or any(r.priors_per_layer.get(k) for r in laps)]:
        b.plot(x, [r.priors_per_layer.get(k, 0.0) for r in laps], "o-", label=k)
    b.set(xlabel="lap", ylabel="prior vectors per frame", title="priors used per layer", xticks=x)
    b.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


@fleet_app.command("run")
def run_command(
    data: Path = typer.Option(..., "--data", help="a built PriorBench dataset folder"),
    split: str = typer.Option("test", "--split", help="the split whose trips the vehicles drive"),
    laps: int = typer.Option(3, "--laps", min=1, help="how many times every trip is driven"),
    vehicles: int = typer.Option(2, "--vehicles", min=1, help="vehicles (threads), each with its own key"),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="frames per lap (every trip's first)"),
    rate: float = typer.Option(0.0, "--rate", min=0.0, help="frames per second per vehicle; 0 = unpaced"),
    server: str | None = typer.Option(None, "--server", help="a running server (default: start one)"),
    key: list[str] = typer.Option([], "--key", help="with --server: vehicle keys, one per vehicle; repeatable"),
    ops_key: str | None = typer.Option(None, "--ops-key", help="with --server: an ops key for the jobs"),
    model: str | None = typer.Option(None, "--model", help="the model to serve / ask for (default: the server's)"),
    crowd: bool = typer.Option(
        False, "--crowd/--no-crowd", help="also feed the crowd layer to the model as its nearest local map"
    ),
    out: Path = typer.Option(Path("runs/fleet"), "--out", help="folder for fleet.json and fleet.png"),
) -> None:
    """Drive a split's trips through the server lap after lap (POST /v1/predict with store); between laps the
    reencode and consolidate jobs where the server has them; score every lap's uploaded maps against GT."""
    import httpx
    from rich.console import Console
    from rich.progress import TextColumn

    from clients.fleet import Fleet, FleetConfig, FleetError
    from clients.prior_client import PriorServiceError
    from model.cli_common import progress_bar
    from model.evaluation.io import evaluator_pred_document, write_json
    from model.priorbench.config import BenchBuildError
    from model.priorbench.loader import BenchDataError, BenchReader

    if server is None and (key or ops_key):
        fail("--key / --ops-key: only with --server (a started server makes its own keys)")
    if server is not None and not key:
        fail("--key: give the vehicles' keys with --server (one per vehicle; repeatable)")
    if server is not None and len(key) < vehicles:
        _stderr.print(f"note: {len(key)} keys for {vehicles} vehicles: vehicles share keys (one vehicle to the store)")
    try:
        reader = BenchReader(data)
        reader.frame_ids(split)
    except BenchDataError as e:
        fail(f"--data / --split: {e}")
    # Its own server serves --model as its default (a checkpoint folder under the folder's name): ask for that.
    cfg = FleetConfig(split, laps, vehicles, max_frames, rate, model if server is not None else None, crowd=crowd)
    title = f"fleet: {vehicles} vehicles x {laps} laps, {data.name} {split}"

    def drive(base: str, keys: list[str], ops: str | None) -> list[LapResult]:
        fleet = Fleet(base, keys, ops, lambda: BenchReader(data), cfg,
                      log=lambda s: _stderr.print(s, highlight=False, soft_wrap=True))  # fmt: skip
        with progress_bar(TextColumn("[bold]driving"), console=_stderr) as bar:
            task = bar.add_task("frames", total=laps * len(fleet.frame_ids))
            return fleet.run(tick=lambda: bar.advance(task))

    try:
        if server is None:
            with local_server(reader, split, vehicles, model) as (base, keys, ops):
                results = drive(base, keys, ops)
        else:
            results = drive(server, key, ops_key)
    except (FleetError, BenchBuildError) as e:
        fail(str(e))
    except PriorServiceError as e:
        fail(f"--server: answered {e}")
    except httpx.HTTPError as e:
        fail(f"--server: cannot reach {server or 'the started server'} ({e.__class__.__name__}: {e})")
    # The table is wide: off a terminal (a log, a pipe) it gets the room it needs instead of rich's 80 columns.
    Console(stderr=True, width=None if _stderr.is_terminal else _TABLE_WIDTH).print(_table(results, title))
    doc = {"laps": [r.to_dict() for r in results]}
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / "fleet.json").write_text(
            json.dumps({"config": {"data": str(data), **vars(cfg), "model": model}, **doc}, indent=1)
        )
        plot_laps(results, out / "fleet.png", title)
        for r in results:  # each lap's uploaded maps, as the evaluator reads them (priordrive eval --pred)
            write_json(out / f"lap{r.lap}.pred.json", evaluator_pred_document(r.predictions))
    except OSError as e:
        fail(f"--out: cannot write {out} ({e})")
    _stderr.print(f"wrote {out}: fleet.json, fleet.png, lap*.pred.json", highlight=False)
    print(json.dumps(doc))
