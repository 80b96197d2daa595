"""``priordrive jobs run | list | show``: run pending jobs to completion here, or look at them."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from service.cli_service import DbOpt, _db, _open, fail

app = typer.Typer(help="Batch jobs (POST /v1/jobs): run the pending ones, list, show.", no_args_is_help=True)
out = Console(soft_wrap=True)


@app.command("run")
def jobs_run(
    db: str | None = DbOpt,
    job: int | None = typer.Option(None, "--job", min=1, help="only this job"),
    ray: bool = typer.Option(True, "--ray/--no-ray", help="run the items on Ray (else in this process)"),
    workers: int | None = typer.Option(None, min=1, help="Ray actors (default: $PRIORDRIVE_RAY_WORKERS or 1)"),
    stale_s: float | None = typer.Option(
        None, "--stale-s", min=0, help="take over running jobs without a heartbeat this long (default: jobs_stale_s)"
    ),
) -> None:
    """Run every pending (or orphaned) job to its end; one JSON line per job run."""
    from service.jobs.runner import Runner
    from service.jobs.service import describe
    from service.settings import Settings

    store, engine = _open(db)
    settings = Settings(db=_db(db))
    runner = Runner(engine, settings, use_ray=ray, workers=workers)
    try:
        ran = runner.run_pending(stale_s, only=job)
    finally:
        runner.close()
    with engine.connect() as conn:
        for job_id in ran:
            j = store.jobs.get(conn, job_id)
            assert j is not None
            d = describe(conn, store.jobs, j)
            out.print(json.dumps({k: d[k] for k in ("id", "kind", "state", "items_total", "items_done",
                                                    "items_failed")}))  # fmt: skip
    if not ran:
        Console(stderr=True).print("no runnable job")


@app.command("list")
def jobs_list(db: str | None = DbOpt, state: str | None = typer.Option(None, help="only jobs in this state"),
              limit: int = typer.Option(20, min=1)) -> None:  # fmt: skip
    """Jobs, newest first."""
    from service.jobs.service import describe

    store, engine = _open(db)
    t = Table("id", "kind", "state", "done / total", "failed", "run s", "spec")
    with engine.connect() as conn:
        for j in store.jobs.listed(conn, state, limit):
            d = describe(conn, store.jobs, j)
            t.add_row(str(j.id), j.kind, j.state, f"{d['items_done']} / {d['items_total']}", str(d["items_failed"]),
                      str(d["timings"]["run_s"]), json.dumps(j.spec))  # fmt: skip
    out.print(t)


@app.command("show")
def jobs_show(job_id: int = typer.Argument(..., min=1), db: str | None = DbOpt) -> None:
    """One job as GET /v1/jobs/{id} answers it (JSON)."""
    from service.jobs.service import describe

    store, engine = _open(db)
    with engine.connect() as conn:
        j = store.jobs.get(conn, job_id)
        if j is None:
            fail(f"no job {job_id}")
        out.print(json.dumps(describe(conn, store.jobs, j), indent=2))
