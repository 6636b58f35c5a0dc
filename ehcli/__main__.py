"""``python -m ehcli``: the same as the ``ehcli`` command."""

from .cli import main

main()
