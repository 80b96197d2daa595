"""``python -m cli``: the ``priordrive`` command."""

from cli.app import main

main()
