"""What a CLI failure must look like (docs/conventions.md, bad input): exit status 2, an ``error:`` line or a
usage message, no traceback; for an in-process CliRunner run also no exception escaping the command."""

from __future__ import annotations

import subprocess

from typer.testing import Result


def assert_clear_error(r: Result | subprocess.CompletedProcess[str], needle: str = "") -> None:
    if isinstance(r, subprocess.CompletedProcess):
        code, text = r.returncode, r.stderr + r.stdout
    else:
        code, text = r.exit_code, r.output
        assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert code == 2, (code, text)
    assert "Traceback" not in text, text
    assert needle in text, (needle, text)
