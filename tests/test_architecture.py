"""Import rules of the three wings (docs/architecture.md), checked on the source."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _imports(folder: str) -> list[tuple[Path, str]]:
    found = []
    for path in (REPO / folder).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                found += [(path, a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.append((path, node.module))
    return found


@pytest.mark.parametrize("forbidden", ["service", "clients"])
def test_model_never_imports_service_or_clients(forbidden: str) -> None:
    bad = [(p, m) for p, m in _imports("model") if m == forbidden or m.startswith(forbidden + ".")]
    assert not bad, bad


def test_service_never_imports_clients() -> None:
    bad = [(p, m) for p, m in _imports("service") if m == "clients" or m.startswith("clients.")]
    assert not bad, bad


def test_clients_share_only_wire_schemas() -> None:
    allowed = ("service.wire",)
    bad = [
        (p, m) for p, m in _imports("clients")
        if m.startswith("service") and not (m in allowed or m.endswith(".schemas"))
    ]  # fmt: skip
    assert not bad, bad


# What the clients read of the model wing: the dataset a simulated vehicle drives (PriorBench's reader), the class
# names and the evaluator that scores what came back; never the mapper, the UVE or the priors' algorithms.
CLIENT_MODEL_IMPORTS = ("model.conventions", "model.priorbench.loader", "model.evaluation")


def test_clients_read_only_the_dataset_and_the_evaluator_of_the_model() -> None:
    bad = [
        (p, m) for p, m in _imports("clients")
        if m.startswith("model") and not any(m == a or m.startswith(a + ".") for a in CLIENT_MODEL_IMPORTS)
    ]  # fmt: skip
    assert not bad, bad


def _domain_modules() -> list[Path]:
    service = REPO / "service"
    return sorted(
        [*service.glob("*/service.py"), *service.glob("*/repository.py"), *(service / "store").glob("*.py"),
         service / "repositories.py", service / "errors.py"]
    )  # fmt: skip


@pytest.mark.parametrize("web", ["fastapi", "starlette", "typer"])
def test_domain_modules_speak_neither_http_nor_cli(web: str) -> None:
    """Services, repositories and the store raise domain errors; only endpoints and the CLI know HTTP / flags."""
    domain = set(_domain_modules())
    assert len(domain) >= 8, domain
    bad = [(p, m) for p, m in _imports("service") if p in domain and (m == web or m.startswith(web + "."))]
    assert not bad, bad


def test_service_never_imports_priorbench() -> None:
    """Shared prior algorithms live in ``model/priors/``; the service takes nothing from the benchmark package
    (only the root CLI, ``cli/app.py``, registers the ``priordrive bench`` commands)."""
    bad = [(p, m) for p, m in _imports("service") if m.startswith("model.priorbench")]
    assert not bad, bad


@pytest.mark.parametrize("wing", ["model", "service", "clients"])
def test_no_wing_imports_the_cli(wing: str) -> None:
    """``cli/`` is the neutral home that registers every wing's commands; none of them imports it back (their
    shared CLI helpers are ``model/cli_common.py``)."""
    bad = [(p, m) for p, m in _imports(wing) if m == "cli" or m.startswith("cli.")]
    assert not bad, bad


def test_cli_helpers_written_once() -> None:
    """One ``fail``, one exit code for bad input, one progress-bar builder (``model/cli_common.py``)."""
    defs = []
    for folder in ("model", "service", "clients", "cli"):
        for path in (REPO / folder).rglob("*.py"):
            tree = ast.parse(path.read_text(), str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.FunctionDef) and node.name.lstrip("_") in ("fail", "progress_bar"):
                    defs.append((path.relative_to(REPO).as_posix(), node.name))
                if (
                    isinstance(node, ast.Call)
                    and getattr(node.func, "id", getattr(node.func, "attr", "")) == "Progress"
                ):
                    defs.append((path.relative_to(REPO).as_posix(), "Progress("))
                if isinstance(node, ast.Assign) and any(
                    isinstance(t, ast.Name) and t.id.startswith("EXIT_") for t in node.targets
                ):
                    defs.append((path.relative_to(REPO).as_posix(), "EXIT_"))
    assert sorted(defs) == [("model/cli_common.py", "EXIT_"), ("model/cli_common.py", "Progress("),
                            ("model/cli_common.py", "fail"), ("model/cli_common.py", "progress_bar")], defs  # fmt: skip
