"""What every ``priordrive`` command shares (the model wing's, the service's and the clients' alike): the exit code
of bad input, the one ``error: ...`` line, the progress bar.

It lives in the model wing because the model's commands use it and the model imports neither ``cli/`` nor
``service/``; the service and ``cli/`` import it from here.
"""

from __future__ import annotations

from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    ProgressColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

EXIT_BAD_INPUT = 2  # bad input of any kind: one error line, no traceback (click's usage errors exit 2 too)

stderr = Console(stderr=True)


def fail(message: str) -> NoReturn:
    """Print ``error: message`` on stderr and exit with :data:`EXIT_BAD_INPUT` (no traceback)."""
    # escape(): messages quote user data (paths, tokens, labels) that must not be read as rich markup.
    stderr.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(EXIT_BAD_INPUT) from None


def progress_bar(
    *columns: str | ProgressColumn, console: Console | None = None, enabled: bool = True, transient: bool = False
) -> Progress:
    """A rich bar: the given leading columns, then bar, done / total, elapsed and remaining time."""
    return Progress(*columns, BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn(),
                    console=console, disable=not enabled, transient=transient)  # fmt: skip
