"""``ehcli compare``, ``plot`` and ``export``: read stored runs."""

from __future__ import annotations

from pathlib import Path

import click

from ehcli.errors import UserError

__all__ = ["compare", "export", "plot", "runs"]


@click.command()
@click.argument("runs", nargs=-1, type=click.Path(path_type=Path))  # none: said below
@click.option(
    "--baseline",
    type=click.Path(path_type=Path),
    help="Run to compare against: ratio and difference of each metric.",
)
@click.option("--metrics", help="Comma-separated metrics to show (default: all).")
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["table", "markdown", "csv", "json"]),
    default="table",
    show_default=True,
    help="table/markdown: units in the headers; csv/json: cases.parquet's names, units apart.",
)
@click.option(
    "--sort", metavar="[-]METRIC", help="Sort rows by this metric, ascending; -METRIC descending."
)
@click.option("--limit", type=click.IntRange(min=1), help="Show at most this many rows.")
@click.option(
    "--only-changed", is_flag=True, help="Leave out the metrics that are equal in every row."
)
@click.option(
    "--params",
    help="Comma-separated parameters to show, of those that differ (default: all of them).",
)
@click.option(
    "--group-by",
    "group_by",
    metavar="[KEYS]",
    is_flag=False,
    flag_value="",
    default=None,
    help="One row per group: mean, sd and n of each metric. Alone: the replicates of "
    "each parameter set; KEYS: comma-separated parameters (or run) to group by.",
)
def compare(runs, baseline, metrics, fmt, sort, limit, only_changed, params, group_by):
    """Compare stored RUNS case by case (reads the store only).

    One row per (run, case): every parameter that differs between rows (from
    each run's experiment as run, defaults filled in, and its swept values)
    and the metrics. Table and markdown carry the units in the headers; csv
    and json use cases.parquet's column names with the units apart (json: a
    "units" object; csv: a first "# units:" comment line). With --baseline,
    each row is matched to the baseline case that agrees on every swept key
    the two runs share; where none does, its ratio and difference are NaN
    and a warning says so, as it does for a baseline of another controller
    or friction model.

    With --group-by, the rows of one group become one: its number of cases
    and each metric's mean, sample sd and count (csv/json: <metric>_mean,
    _sd, _n; table/markdown: "mean ± sd"). Alone it groups the replicates of
    each parameter set (the run and every parameter but sweep.replicate);
    put it after the runs, or write --group-by=KEYS.

    \b
    Examples:
      ehcli compare results/fig14-c2 results/fig15-c2-step
      ehcli compare results/compare-models --sort -rms_error --limit 3
      ehcli compare results/compare-models --baseline results/fig14-c2 --format json
      ehcli compare results/fig14-c2 --group-by --format markdown
    """
    from ehcli.analysis.compare import compare as build
    from ehcli.analysis.compare import format_rows

    if not runs:
        if group_by and Path(group_by).is_dir():
            raise UserError(
                f"--group-by {group_by}: took the run for its keys; put --group-by after "
                f"the runs (ehcli compare {group_by} --group-by) or write --group-by=KEYS"
            )
        raise UserError(
            "compare: give at least one run folder, e.g. ehcli compare results/fig14-c2"
        )
    chosen = _listed(metrics)
    shown = _listed(params)
    grouped = None if group_by is None else (_listed(group_by) or [])
    comparison = build(list(runs), baseline, chosen, sort, limit, only_changed, shown, grouped)
    for warning in comparison.warnings:
        click.echo(f"warning: {warning}", err=True)
    click.echo(format_rows(comparison, fmt), nl=False)


def _listed(text: str | None) -> list[str] | None:
    """A comma-separated option's items (None when not given or empty)."""
    items = [item.strip() for item in (text or "").split(",") if item.strip()]
    return items or None


@click.command()
@click.argument("runs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--kind",
    type=click.Choice(["auto", "timeseries", "sweep"]),
    default="auto",
    show_default=True,
    help="Which figure. timeseries: signals against time; sweep: a metric against the swept "
    "keys (a Monte Carlo: its histogram and scatter), from cases.parquet alone; auto: sweep "
    "when a run's cases differ in a parameter, else timeseries (an option of one kind "
    "chooses it).",
)
@click.option(
    "--case",
    "cases",
    type=int,
    multiple=True,
    help="Time series: case to draw (repeatable; default: every stored case, at most 20, "
    "else an even selection the figure says).",
)
@click.option(
    "--signals",
    help="Time series: comma-separated columns, one panel each (default: the paper's layout).",
)
@click.option("--window", help="Time series: time window T0:T1 in seconds.")
@click.option(
    "--metric",
    "metrics",
    help="Sweep: comma-separated metrics of cases.parquet, a row of panels each "
    "(default: rms_error).",
)
@click.option(
    "--x",
    "x_key",
    metavar="KEY",
    help="Sweep: the key on the x axis (default: the numeric swept key with the most "
    "values); a Monte Carlo's drawn key: the scatter against it alone.",
)
@click.option(
    "--by",
    "by_key",
    metavar="KEY",
    help="Sweep: a line per value of this key, or the heat map's y axis (default: the other "
    "swept key).",
)
@click.option(
    "--heatmap/--lines",
    "heatmap",
    default=None,
    help="Sweep: a heat map of --x against --by, or a line per --by value (default: a heat "
    "map when --by has more than 6 values).",
)
@click.option(
    "--ecdf", is_flag=True, default=None, help="Monte Carlo: an ECDF instead of a histogram."
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Figure file, .png, .svg or .pdf (default: <first run>/plot.png, or sweep.png for "
    "a sweep figure).",
)
def plot(runs, kind, cases, signals, window, metrics, x_key, by_key, heatmap, ecdf, output):
    """Plot stored RUNS: their signals against time, or a sweep's metrics against its keys.

    Time series: desired and actual force, error, command, adapted parameters,
    one panel per signal group, symbols and units on each axis (pressure in
    MPa); one colour per case in every panel, named in the figure's legend
    by the values that tell the cases apart (a colour bar for many values
    of one key); the metrics window shaded.

    Sweep (grid, zip): a metric against a swept key, mean ± sd over the
    replicates of each point (a band), a line per value of a second key or a
    heat map of two. Monte Carlo: the metric's histogram and its scatter
    against each drawn key. Cases not ok are red crosses, in no statistic.
    Reads the store only.

    \b
    Examples:
      ehcli plot results/fig14-c2
      ehcli plot results/fig14-c2 results/fig12-c1 --window 4:7 -o overlay.svg
      ehcli plot results/compare-models --case 0 --case 3 --signals force,ctrl.Ka_pos
      ehcli plot results/k3-friction                      # rms_error against K3
      ehcli plot results/k3-friction --metric rms_error,u_rms --heatmap
      ehcli plot results/plant-monte-carlo --x plant.a --ecdf
    """
    from ehcli.analysis.plot import parse_window, save_figure, timeseries_figure
    from ehcli.analysis.sweep_plot import sweep_figure
    from ehcli.analysis.sweep_table import default_kind
    from ehcli.errors import UserError

    series_options = [
        n for n, v in (("--case", cases), ("--signals", signals), ("--window", window)) if v
    ]
    sweep_options = [
        n
        for n, v in (
            ("--metric", metrics),
            ("--x", x_key),
            ("--by", by_key),
            ("--heatmap/--lines", heatmap is not None),
            ("--ecdf", ecdf),
        )
        if v
    ]
    if series_options and sweep_options:
        raise UserError(
            f"{series_options[0]} draws time series and {sweep_options[0]} a sweep figure: "
            "give the options of one kind"
        )
    if kind == "auto":
        kind = "timeseries" if series_options else "sweep" if sweep_options else default_kind(runs)
    wrong = sweep_options if kind == "timeseries" else series_options
    if wrong:
        raise UserError(f"{wrong[0]}: not an option of --kind {kind}")
    if kind == "timeseries":
        chosen = [s.strip() for s in signals.split(",") if s.strip()] if signals else None
        drawn = timeseries_figure(list(runs), list(cases) or None, chosen, parse_window(window))
        figure, notes, default = drawn.figure, drawn.notes, "plot.png"
    else:
        names = [m.strip() for m in metrics.split(",") if m.strip()] if metrics else None
        style = "auto" if heatmap is None else "heatmap" if heatmap else "lines"
        swept = sweep_figure(list(runs), names, x_key, by_key, style, bool(ecdf))
        figure, notes, default = swept.figure, swept.notes, "sweep.png"
    for note in notes:
        click.echo(f"note: {note}", err=True)
    path = save_figure(figure, output or Path(runs[0]) / default)
    click.echo(f"plot: {path}")


@click.command()
@click.argument("run_dir", metavar="RUN", type=click.Path(path_type=Path))
@click.option(
    "--case", type=int, default=0, show_default=True, help="Case to export (its number in the run)."
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="Parquet file to write.",
)
def export(run_dir, case, output):
    """Write a simulated case's sensor signals (with their noise) in the replay format.

    Prints a [replay] table that replays the file: the round trip a replay
    is checked by (the controller cannot tell the two apart).

    \b
    Examples:
      ehcli export results/fig14-c2 -o fig14-case0.parquet
      ehcli export results/compare-models --case 3 -o case3.parquet
    """
    from ehcli.analysis.export import export_case

    table = export_case(run_dir, case, output)
    click.echo(
        f'wrote {output}; replay it with [experiment] source = "replay" and:\n{table}', nl=False
    )


@click.command()
@click.argument("root", default="results", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "fmt",
    type=click.Choice(["table", "json"]),
    default="table",
    show_default=True,
    help="A readable list, or JSON records.",
)
def runs(root, fmt):
    """List the stored runs and tunings under ROOT (default results/), newest first.

    ROOT may be one run's folder: that run and the earlier ones its reruns
    kept in <name>.history/. Each with its kind (run or tuning), its start, whether it is the newest
    of its name (a rerun keeps the one it replaces in <name>.history/<started>/),
    its cases (a tuning's evaluations), how many failed, diverged or ran
    away (unstable), the mean rms error of a run's ok cases or a tuning's
    best objective, and the command that made it. A damaged folder (a torn
    cases.parquet, a run.json that is no object) is listed as such, its file
    named in an error line; the exit status is then 2.

    \b
    Examples:
      ehcli runs
      ehcli runs results/fig14-c2
      ehcli runs results --format json
    """
    import json

    import pandas as pd

    from ehcli.analysis.runs import list_runs

    frame = list_runs(root)
    broken = frame["damaged"].notna()
    if fmt == "json":
        records = [
            {
                k: (None if not isinstance(v, list | dict) and pd.isna(v) else v)
                for k, v in r.items()
            }
            for r in frame.to_dict("records")
        ]
        click.echo(json.dumps(records, indent=2, default=str))
    elif frame.empty:
        click.echo(f"no runs or tunings under {root}")
    for row in [] if fmt == "json" else frame.itertuples(index=False):
        if isinstance(row.damaged, str):
            click.echo(f"{'?':24}  {row.run}  (damaged: not read, see below)")
            continue
        mark = "" if row.latest else "  (kept)"
        counts = f"{row.failed} failed, {row.diverged} diverged, {row.unstable} unstable"
        if row.kind == "tuning":
            best = "none yet" if row.best != row.best else f"{row.best:.4g}"
            what = f"tuning: {row.cases} evaluation(s), {counts}, best objective {best}"
        else:
            rms = (
                "none (no ok case)"
                if row.rms_error_mean != row.rms_error_mean
                else f"{row.rms_error_mean:.4g} N"
            )
            what = f"{row.cases} case(s), {counts}, mean rms_error {rms}"
        click.echo(f"{row.started_at}  {row.run}{mark}\n    {what}\n    {row.command}")
    # the healthy runs are listed above; each damaged one named in a line, and exit 2
    for message in frame.loc[broken, "damaged"]:
        click.echo(f"error: {' '.join(message.split())}", err=True)
    if broken.any():
        click.get_current_context().exit(2)
