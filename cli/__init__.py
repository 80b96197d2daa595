"""The ``priordrive`` command line: one root app registering the model's, the service's and the clients' commands.

The neutral home of the CLI: it may import every wing, and no wing imports it (tests/test_architecture.py).
Each wing keeps its commands beside its code (``model/*/cli.py``, ``service/cli_service.py``, ``cli/*.py`` for the
commands that talk HTTP through ``clients/``); their shared helpers are in ``model/cli_common.py``.
"""
