"""``ehcli report``: stored runs as one self-contained HTML file."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["report"]


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    help="HTML file to write (default: <first run>/report.html).",
)
@click.option("--title", help="The report's title (default: the runs' names).")
def report(runs, output, title):
    """Write RUNS as one HTML file to share: figures, tables, experiment, provenance.

    One self-contained file (figures embedded as PNG, no script, no link
    outside it) that opens offline in a browser. For each run: its cases
    by status, the sweep or Monte Carlo figure and the time series, the
    metrics' statistics (per point of a sweep: mean ± sd), every case not
    ok with its error, every case's row, experiment.toml as run and run.json.
    Several runs get an overview first. Reads the store only.

    \b
    Examples:
      ehcli report results/k3-friction -o k3-friction.html
      ehcli report results/fig14-c2 results/fig12-c1 results/fig10-full -o paper.html
    """
    from ehcli.analysis.report import write_report

    path = output or Path(runs[0]) / "report.html"
    written = write_report(list(runs), path, title)
    click.echo(
        f"report: {path}  ({len(written.figures)} figure(s), {len(written.tables)} table(s))"
    )
