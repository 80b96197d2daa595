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
    from model.evaluation.cli import eval_command, plot_command

    app.command("eval")(eval_command)
    app.command("plot")(plot_command)


_register()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
