"""``python -m ehcli``: the same as the ``ehcli`` command."""

from ehcli.cli import main

main()
