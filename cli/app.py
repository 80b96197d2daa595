"""The root ``priordrive`` app (typer + rich): every wing's commands registered in one place."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="priordrive",
    help="PriorDrive: map-prior service, store, imports, evaluation, model tools and HTTP clients.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _register() -> None:
    """Attach every wing's commands (kept in their own modules)."""
    from cli.fleet import fleet_app
    from cli.predict import predict
    from model.evaluation.cli import eval_command, plot_command
    from model.mapper.cli import train_command
    from model.priorbench.cli import app as bench_app
    from model.uve.cli import pretrain
    from model.worlds.cli import app as world_app
    from service.cli_service import db_app, import_app, keys_app, serve
    from service.jobs.cli import app as jobs_app

    app.command("serve")(serve)
    app.add_typer(db_app, name="db")
    app.add_typer(keys_app, name="keys")
    app.add_typer(import_app, name="import")
    app.add_typer(jobs_app, name="jobs")
    app.add_typer(world_app, name="world")
    app.command("eval")(eval_command)
    app.command("plot")(plot_command)
    app.command("pretrain")(pretrain)
    app.command("train")(train_command)
    app.command("predict")(predict)
    app.add_typer(bench_app, name="bench")
    app.add_typer(fleet_app, name="fleet")


_register()


def main() -> None:
    app()
