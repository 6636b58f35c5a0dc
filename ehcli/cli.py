"""The ``ehcli`` command line.

Exit status: 0 when every case ran, 1 when a case failed, 2 on bad input
(one line on stderr, no traceback, nothing written).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import click

from . import __version__
from .errors import UserError

__all__ = ["main"]


class _Group(click.Group):
    """Turns a UserError anywhere below into one line on stderr and exit 2."""

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UserError as exc:
            click.echo(f"error: {exc}", err=True)
            ctx.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: nothing of this run was stored; earlier results are "
                       "untouched", err=True)
            ctx.exit(130)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="ehcli")
def main():
    """Force-control experiments on a simulated electro-hydraulic actuator.

    Reproduces Alleyne & Liu (2000). Start with `ehcli run experiments/paper/fig14-c2.toml`.
    """


def _fmt(value: float, unit: str, digits: int = 4) -> str:
    return "nan" if value is None or not math.isfinite(value) else f"{value:.{digits}g} {unit}"


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
              help="Run folder (default: results/<experiment name>).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a key, e.g. --set plant.c_neg=6e9 (repeatable; TOML value, "
                   "else string).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="At most this many cases per batch (default: as many as share plugins).")
@click.option("--plot", "with_plot", is_flag=True,
              help="Also write the default figure as plot.png beside the results.")
def run(file, out, overrides, batch_size, with_plot):
    """Run the experiment FILE and store its results."""
    from .config import load_experiment
    from .runner import run_experiment

    experiment = load_experiment(file, list(overrides))
    run_dir = out or Path("results") / experiment.config.experiment.name
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir}: exists and is not a folder")
    total = len(experiment.cases)
    click.echo(f"{experiment.config.experiment.name}: {total} case(s)")

    def report(row):
        varied = " ".join(f"{key}={row[key]}" for key in experiment.varied_keys)
        line = (f"case {row['case']:>4} {row['status']:<8} rms_error={_fmt(row['rms_error'], 'N')}"
                f"  phase_lag={_fmt(row['phase_lag_deg'], 'deg', 3)}")
        if varied:
            line += f"  {varied}"
        if row["error"]:
            line += f"  ({row['error']})"
        click.echo(line)

    from .runner import analysis_notes

    for note in analysis_notes(experiment):
        click.echo(f"note: {note}")
    summary = run_experiment(experiment, run_dir, report, batch_size)
    click.echo(f"results: {summary.run_dir}/  (cases.parquet, timeseries/, experiment.toml, "
               "run.json)")
    if with_plot:
        if experiment.config.output.timeseries == "none":
            click.echo("plot: skipped, the run stored no time series", err=True)
        else:
            from .plot import make_figure, save_figure

            path = save_figure(make_figure([summary.run_dir]), summary.run_dir / "plot.png")
            click.echo(f"plot: {path}")
    sys.exit(1 if summary.failed else 0)


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a key before validating.")
def validate(file, overrides):
    """Check the experiment FILE without running it."""
    from .config import load_experiment

    experiment = load_experiment(file, list(overrides))
    click.echo(f"{file}: valid, {len(experiment.cases)} case(s)")


@main.command()
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def plugins(as_json):
    """List installed controllers and friction models, and broken plugins."""
    from .plugins import discover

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


@main.command()
@click.argument("runs", nargs=-1, required=True,
                type=click.Path(path_type=Path))
@click.option("--baseline", type=click.Path(path_type=Path),
              help="Run to compare against: ratio and difference of each metric.")
@click.option("--metrics", help="Comma-separated metrics to show (default: all).")
@click.option("--format", "fmt", type=click.Choice(["table", "markdown", "csv", "json"]),
              default="table", show_default=True)
@click.option("--sort", help="Sort rows by this metric, ascending.")
def compare(runs, baseline, metrics, fmt, sort):
    """Compare stored RUNS case by case (reads the store only).

    One row per (run, case): the parameters that differ between rows and the
    metrics, units in the headers. With --baseline, each row is matched to
    the baseline case that agrees on every parameter the two runs share;
    where none does, its ratio and difference are NaN and a warning says so.
    """
    from .compare import compare as build
    from .compare import format_rows

    chosen = [m.strip() for m in metrics.split(",") if m.strip()] if metrics else None
    frame, warnings = build(list(runs), baseline, chosen, sort)
    for warning in warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(format_rows(frame, fmt), nl=False)


@main.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--case", "cases", type=int, multiple=True,
              help="Case to draw (repeatable; default: every stored case, at most 8).")
@click.option("--signals", help="Comma-separated columns, one panel each "
                                "(default: the paper's layout).")
@click.option("--window", help="Time window T0:T1 in seconds.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              help="Figure file, .png, .svg or .pdf (default: <first run>/plot.png).")
def plot(runs, cases, signals, window, output):
    """Plot stored RUNS: desired and actual force, error, command, adapted parameters."""
    from .plot import make_figure, parse_window, save_figure

    chosen = [s.strip() for s in signals.split(",") if s.strip()] if signals else None
    figure = make_figure(list(runs), list(cases) or None, chosen, parse_window(window))
    path = save_figure(figure, output or Path(runs[0]) / "plot.png")
    click.echo(f"plot: {path}")
