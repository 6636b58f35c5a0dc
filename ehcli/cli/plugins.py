"""``ehcli plugins``: what is installed, and what is broken."""

from __future__ import annotations

import json

import click

__all__ = ["plugins"]

@click.command()
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def plugins(as_json):
    """List installed controllers and friction models, and broken plugins."""
    from ehcli.plugin.registry import discover

    infos = discover()
    if as_json:
        click.echo(json.dumps([{"name": i.name, "kind": i.kind, "distribution": i.distribution,
                                "version": i.version, "status": i.status, "error": i.error,
                                "entry_point": i.target} for i in infos], indent=2))
        return
    header = ("name", "kind", "distribution", "version", "status")
    rows = [(i.name, i.kind, i.distribution, i.version,
             i.status if i.error is None else f"broken: {i.error}") for i in infos]
    widths = [max(len(str(r[j])) for r in [header, *rows]) for j in range(4)]
    for r in [header, *rows]:
        click.echo("  ".join(str(r[j]).ljust(widths[j]) for j in range(4)) + "  " + r[4])
