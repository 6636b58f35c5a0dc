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

from ehcli import __version__
from ehcli.errors import UserError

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
            click.echo("interrupted; earlier results are untouched", err=True)
            ctx.exit(130)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="ehcli")
def main():
    """Force-control experiments on a simulated electro-hydraulic actuator.

    Reproduces Alleyne & Liu (2000). Start with `ehcli run experiments/paper/fig14-c2.toml`.
    """


def _refuse_broken_plugins() -> None:
    from ehcli.plugin.registry import discover

    broken = [i for i in discover() if i.error is not None]
    if broken:
        listed = "; ".join(f"{i.kind} {i.name!r} ({i.distribution}): {i.error}" for i in broken)
        raise UserError(f"--strict: broken plugin(s): {listed}; fix or uninstall them, or run "
                        "without --strict")


def _fmt(value: float, unit: str, digits: int = 4) -> str:
    return "nan" if value is None or not math.isfinite(value) else f"{value:.{digits}g} {unit}"


#: Up to this many cases, ``ehcli run`` prints a line per case; beyond, a progress bar.
CASE_LINES = 20


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
              help="Run folder (default: results/<experiment name>).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a key, e.g. --set plant.c_neg=6e9 (repeatable; TOML value, "
                   "else string).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="At most this many cases per batch (default: [sweep] batch_size, 512).")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Run batches on this many local processes (or Dask workers).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local",
              show_default=True, help="dask: run batches on a Dask cluster (pip install "
                                      "'ehcli[dask]').")
@click.option("--scheduler", metavar="ADDR",
              help="Dask scheduler address, e.g. tcp://host:8786 (default: a local cluster).")
@click.option("--resume", is_flag=True,
              help="Finish an interrupted run: run only the cases not yet stored.")
@click.option("--plot", "with_plot", is_flag=True,
              help="Also write the default figure as plot.png beside the results.")
@click.option("--strict", is_flag=True, help="Refuse to run while any installed plugin is "
                                             "broken (exit 2).")
def run(file, out, overrides, batch_size, jobs, executor, scheduler, resume, with_plot, strict):
    """Run the experiment FILE and store its results."""
    import os

    if strict:
        _refuse_broken_plugins()
    from ehcli.config import load_experiment
    from ehcli.run.progress import Progress
    from ehcli.run.runner import Interrupted, analysis_notes, run_experiment

    if scheduler and executor != "dask":
        raise UserError("--scheduler goes with --executor dask")
    experiment = load_experiment(file, list(overrides))
    run_dir = out or Path("results") / experiment.config.experiment.name
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir}: exists and is not a folder")
    total = len(experiment.cases)
    click.echo(f"{experiment.config.experiment.name}: {total} case(s)")
    if experiment.recording is not None:
        rec = experiment.recording
        missing = ", ".join(f"{k} {v}" for k, v in rec.missing.items() if v) or "none"
        click.echo(f"replay: {os.path.relpath(rec.path)} ({rec.t.size} samples at "
                   f"{experiment.config.experiment.sample_rate:g} Hz; missing: {missing})")
    for note in analysis_notes(experiment):
        click.echo(f"note: {note}")

    def report(row):
        if total > CASE_LINES:
            return
        varied = " ".join(f"{key}={row[key]}" for key in experiment.varied_keys)
        line = (f"case {row['case']:>4} {row['status']:<8} rms_error={_fmt(row['rms_error'], 'N')}"
                f"  phase_lag={_fmt(row['phase_lag_deg'], 'deg', 3)}")
        if varied:
            line += f"  {varied}"
        if row["error"]:
            line += f"  ({row['error']})"
        click.echo(line)

    progress = Progress(total) if total > CASE_LINES else None
    try:
        summary = run_experiment(experiment, run_dir, report, batch_size, jobs, executor,
                                 scheduler, resume, progress)
    except Interrupted as exc:
        if progress is not None:
            progress.close()
        again = " ".join(["ehcli run", str(file), *(f"--set {o}" for o in overrides)])
        click.echo(f"{exc}; the finished batches are kept. Resume with: {again} --resume",
                   err=True)
        sys.exit(130)
    if progress is not None:
        progress.close()
    if summary.resumed_cases:
        click.echo(f"resumed: {summary.resumed_cases} case(s) were already stored")
    if total > CASE_LINES:
        counts = summary.cases["status"].value_counts().to_dict()
        click.echo("status: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    click.echo(f"results: {summary.run_dir}/  (cases.parquet, timeseries/, experiment.toml, "
               "run.json)")
    if with_plot:
        stored = list((summary.run_dir / "timeseries").glob("case-*.parquet"))
        if not stored:
            click.echo("plot: skipped, the run stored no time series", err=True)
        else:
            from ehcli.analysis.plot import make_figure, save_figure

            path = save_figure(make_figure([summary.run_dir]), summary.run_dir / "plot.png")
            click.echo(f"plot: {path}")
    sys.exit(1 if summary.failed else 0)


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
              help="Tuning folder (default: results/<[tune] name>, else <experiment>-tune).")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a key of the experiment or of [tune] (e.g. --set tune.budget=60).")
@click.option("--jobs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Split each generation over this many local processes (or Dask workers).")
@click.option("--executor", type=click.Choice(["local", "dask"]), default="local",
              show_default=True, help="dask: run the generations' batches on a Dask cluster.")
@click.option("--scheduler", metavar="ADDR", help="Dask scheduler address (default: local).")
@click.option("--resume", is_flag=True,
              help="Continue an interrupted tuning from its last finished generation.")
@click.option("--apply", "apply_best", is_flag=True,
              help="Also write the best values into the experiment file (comments kept).")
def tune(file, out, overrides, jobs, executor, scheduler, resume, apply_best):
    """Tune the keys of FILE's [tune] table by CMA-ES.

    Each generation's candidates run as one set of batches (every scenario,
    every noise replicate); diverged or failed candidates are penalized.
    Writes trials.parquet, best.toml (runnable as is), convergence.png and
    tune.json, and prints a line per generation.
    """
    from ehcli.tune.cli import run_tuning

    if scheduler and executor != "dask":
        raise UserError("--scheduler goes with --executor dask")
    run_tuning(file, out, list(overrides), jobs, executor, scheduler, resume, apply_best)


@main.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Override a key before validating.")
@click.option("--strict", is_flag=True, help="Also fail when any installed plugin is broken.")
def validate(file, overrides, strict):
    """Check the experiment FILE without running it."""
    from ehcli.config import load_experiment

    if strict:
        _refuse_broken_plugins()
    experiment = load_experiment(file, list(overrides))
    click.echo(f"{file}: valid, {len(experiment.cases)} case(s)")


@main.command()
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
    from ehcli.analysis.compare import compare as build
    from ehcli.analysis.compare import format_rows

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
    from ehcli.analysis.plot import make_figure, parse_window, save_figure

    chosen = [s.strip() for s in signals.split(",") if s.strip()] if signals else None
    figure = make_figure(list(runs), list(cases) or None, chosen, parse_window(window))
    path = save_figure(figure, output or Path(runs[0]) / "plot.png")
    click.echo(f"plot: {path}")


@main.command()
@click.argument("run_dir", metavar="RUN", type=click.Path(path_type=Path))
@click.option("--case", type=int, default=0, show_default=True, help="Case to export.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Parquet file to write.")
def export(run_dir, case, output):
    """Write a simulated case's sensor signals (with their noise) in the replay format.

    Prints a [replay] table that replays the file.
    """
    from ehcli.engine.replay import export_case

    table = export_case(run_dir, case, output)
    click.echo(f"wrote {output}; replay it with [experiment] source = \"replay\" and:\n{table}",
               nl=False)


@main.group()
def identify():
    """Identify model parameters from a run or an experiment."""


@identify.command("friction")
@click.argument("target", metavar="RUN_OR_EXPERIMENT", type=click.Path(path_type=Path))
@click.option("--case", type=int, default=0, show_default=True)
@click.option("--min-speed", type=float, default=2e-3, show_default=True,
              help="Fit only samples sliding faster than this [m/s].")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path),
              help="Scatter plot (default: friction-identification.png in the run's folder, "
                   "results/<name> for an experiment file).")
@click.option("--write-toml", is_flag=True, help="Also print a [friction] table.")
def identify_friction(target, case, min_speed, output, write_toml):
    """Fit Karnopp-Stribeck friction by eq. 4 to a stored run or an experiment file.

    F_f = A p_load - m x'' - k x - b x', the derivatives RTS-smoothed from the
    measured position; prints the fit with 95% confidence intervals.
    """
    from ehcli.analysis.identify import eq4_friction, fit_karnopp_stribeck, scatter_figure

    t, x, p, plant, sigma, folder = _measurements(target, case)
    velocity, friction = eq4_friction(t, x, p, plant, sigma)
    fit = fit_karnopp_stribeck(velocity, friction, min_speed)
    click.echo(fit.table())
    path = scatter_figure(velocity, friction, fit,
                          output or folder / "friction-identification.png", min_speed)
    click.echo(f"plot: {path}")
    if write_toml:
        click.echo(fit.toml(), nl=False)


def _measurements(target: Path, case: int):
    """t, measured position and pressure, plant parameters and position noise of a case."""
    import pandas as pd

    from ehcli.config import ExperimentFile, load_experiment, read_toml, resolved_plant
    from ehcli.engine.loop import simulate_batch

    if target.is_dir():
        part = target / "timeseries" / f"case-{case:06d}.parquet"
        if not part.is_file():
            raise UserError(f"{target}: no time series stored for case {case} (is it a run?)")
        frame = pd.read_parquet(part)
        config = ExperimentFile.model_validate(read_toml(target / "experiment.toml"))
        return (frame["t"].to_numpy(), frame["meas.x"].to_numpy(),
                frame["meas.p_load"].to_numpy(), resolved_plant(config.plant),
                config.sensors.position_noise or 1e-9, target)
    experiment = load_experiment(target)
    chosen = [c for c in experiment.cases if c.index == case]
    if not chosen:
        raise UserError(f"{target}: no case {case} (it has {len(experiment.cases)})")
    result = simulate_batch(chosen, experiment.recording)
    config = chosen[0].config
    return (result.t, result.columns["meas.x"][:, 0], result.columns["meas.p_load"][:, 0],
            resolved_plant(config.plant), config.sensors.position_noise or 1e-9,
            Path("results") / config.experiment.name)


@main.command()
def schema():
    """Print the experiment file's JSON Schema (for editors: see docs/plugins.md)."""
    from ehcli.config.json_schema import experiment_schema

    click.echo(json.dumps(experiment_schema(), indent=2))
