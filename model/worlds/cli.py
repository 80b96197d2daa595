"""``priordrive world ...``: map-world tools (registered by cli/app.py)."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from model.cli_common import fail
from model.worlds.errors import WorldSourceError

app = typer.Typer(help="Map worlds from real HD and SD maps.", no_args_is_help=True)


@app.command()
def stats(
    source: Path = typer.Argument(
        ..., help="An AV2 log or forecasting scenario folder, a Lanelet2 .osm, an OpenDRIVE .xodr, or an OSM .osm.pbf"
    ),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
    synthesize_hd: bool = typer.Option(False, "--synthesize-hd", help="OSM only: add the synthesized HD layer."),
) -> None:
    """Counts per class, total lengths and the bounding box (metres and degrees) of a map source."""
    from model.worlds.loader import load_world
    from model.worlds.stats import world_stats

    try:
        world = load_world(source, synthesize_hd=synthesize_hd)
    except (WorldSourceError, OSError, RuntimeError) as exc:  # malformed input, not a bug of ours
        fail(str(exc))
    s = world_stats(world)
    if as_json:
        typer.echo(json.dumps(s))
        return
    m = world.meta
    out = Console()
    out.print(f"[bold]{m.name}[/bold]  source={m.source}  HD={m.hd_provenance}  version={m.version}")
    out.print(f"licence: {m.licence}", highlight=False)
    table = Table("class", "count", "length (km)")
    for k, n in s["counts"].items():
        table.add_row(k, str(n), f"{s['length_m'][k] / 1000:.2f}")
    out.print(table)
    bm, bd = s["bbox_m"], s["bbox_deg"]
    out.print(f"bbox (m, ENU at origin): {bm}  size {bm[2] - bm[0]:.0f} x {bm[3] - bm[1]:.0f} m")
    out.print(f"bbox (deg, lon/lat): {bd}")
    if world.trajectory is not None:
        out.print(f"ego poses: {len(world.trajectory)}")
    if "agents" in s:
        out.print(f"agent tracks: {s['agents']}", highlight=False)
    for note in s["notes"]:
        out.print(f"note: {note}", highlight=False)
    if s.get("skipped"):
        out.print("not turned into elements (count: reason):", highlight=False)
        for why, n in s["skipped"].items():
            out.print(f"  {n}: {why}", highlight=False)
