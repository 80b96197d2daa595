"""The ``priordrive`` command line (typer + rich). Sub-commands of each domain are registered here."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="priordrive",
    help="PriorDrive: map-prior service, store, imports, evaluation and model tools.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _register() -> None:
    """Attach every domain's commands (kept in their own modules, imported lazily where heavy)."""
    from model.worlds.cli import app as world_app

    app.add_typer(world_app, name="world")


_register()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
