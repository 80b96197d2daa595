"""``priordrive predict``: the mapper over a PriorBench split, in process (``model/mapper/cli.py``) or, with
``--server URL --key KEY``, through a running server's POST /v1/predict (``clients/bench.py``).

Both write the same prediction file (``model.mapper.cli.write_predictions``). Through a server, the priors are
the server's own (its store's SD, HD and local layers at each frame's pose, trip and time), so the in-process
options that choose priors from the build (``--hd-mode``, ``--local-priors``, ``--standin-local``,
``--other-trips-only``) do not apply there.
"""

from __future__ import annotations

import inspect
import typing
from pathlib import Path
from typing import Any

import typer

from model.cli_common import fail
from model.cli_common import stderr as _stderr
from model.mapper.cli import predict_command as inprocess_predict

_SERVER = inspect.Parameter(
    "server", inspect.Parameter.KEYWORD_ONLY, annotation=str | None,
    default=typer.Option(None, "--server", help="a running server's URL: predict through its POST /v1/predict"),
)  # fmt: skip
_KEY = inspect.Parameter(
    "key", inspect.Parameter.KEYWORD_ONLY, annotation=str | None,
    default=typer.Option(None, "--key", envvar="PRIORDRIVE_KEY", help="with --server: an API key (researcher or vehicle)"),
)  # fmt: skip
# Options that pick priors from the build; through a server the store picks them.
_INPROCESS_ONLY = {"hd_mode": "--hd-mode", "local_priors": "--local-priors", "standin_local": "--standin-local",
                   "other_trips_only": "--other-trips-only"}  # fmt: skip


def predict(**kw: Any) -> None:
    server, key = kw.pop("server"), kw.pop("key")
    if server is None:
        if key is not None:
            fail("--key: only with --server")
        inprocess_predict(**kw)
        return
    _remote(server, key, **kw)


# The command's options are the in-process command's (written once, there) plus --server / --key: typer reads
# the signature, so the merged one is what it parses (annotations resolved: the model module defers them).
_hints = typing.get_type_hints(inprocess_predict)
predict.__signature__ = inspect.Signature(  # type: ignore[attr-defined]
    [p.replace(kind=inspect.Parameter.KEYWORD_ONLY, annotation=_hints[p.name])
     for p in inspect.signature(inprocess_predict).parameters.values()] + [_SERVER, _KEY]
)  # fmt: skip
predict.__doc__ = (inprocess_predict.__doc__ or "") + (
    "\n\n    With ``--server URL --key KEY`` each frame goes through the server's POST /v1/predict (its store's "
    "priors) and the same prediction file is written."
)


def _remote(server: str, key: str | None, **kw: Any) -> None:
    import httpx
    from rich.progress import TextColumn

    from clients.bench import RemoteOptions, predict_split
    from clients.prior_client import PriorClient, PriorServiceError
    from model.cli_common import progress_bar
    from model.mapper.cli import write_predictions
    from model.priorbench.loader import BenchDataError, BenchReader

    if key is None:
        fail("--key: give an API key with --server (or set PRIORDRIVE_KEY)")
    for name, flag in _INPROCESS_ONLY.items():
        if kw[name] not in (None, False, []):
            fail(f"{flag}: not with --server (the server's store gives the priors)")
    out: Path | None
    out, npz, split = kw["out"], kw["npz"], kw["split"]
    if out is None and npz is None:
        fail("give --out and/or --npz")
    if kw["priors"] is not None and kw["no_priors"]:
        fail("--priors and --no-priors exclude each other")
    try:
        reader = BenchReader(kw["data"])
        splits = reader.splits if split == "all" else [split]
        ids = [int(i) for s in splits for i in reader.frame_ids(s)]
    except BenchDataError as e:
        fail(f"--data: {e}")
    name = kw["weights"]
    try:
        with PriorClient(server, key, timeout=120) as client:
            served = {m["name"]: m for m in client.models()}
            if name not in served:
                fail(f"--weights: {name!r} is not served by {server} (served: {', '.join(served) or 'none'})")
            layers: list[str] | None = None
            if kw["no_priors"]:
                layers = []
            elif kw["priors"] is not None:
                layers = [p.strip() for p in kw["priors"].split(",") if p.strip()]
                bad = [p for p in layers if p not in served[name]["prior_layers"]]
                if bad:
                    fail(f"--priors: {', '.join(bad)} not among this model's prior layers "
                         f"({', '.join(served[name]['prior_layers']) or 'none'})")  # fmt: skip
            with progress_bar(TextColumn("[bold]predict via server"), console=_stderr) as bar:
                task = bar.add_task("frames", total=len(ids))
                samples = predict_split(client, reader, ids, RemoteOptions(name, layers),
                                        on_frame=lambda: bar.advance(task))  # fmt: skip
    except PriorServiceError as e:
        fail(f"--server: {server} answered {e}")
    except httpx.HTTPError as e:
        fail(f"--server: cannot reach {server} ({e.__class__.__name__}: {e})")
    try:
        write_predictions(samples, reader, out, npz, producer=f"{server} {served[name]['model_id']}")
    except OSError as e:
        fail(f"--out / --npz: cannot write ({e})")
    _stderr.print(f"{len(samples)} frames of {', '.join(splits)} via {server} -> "
                  f"{', '.join(str(p) for p in (out, npz) if p)}", soft_wrap=True)  # fmt: skip
