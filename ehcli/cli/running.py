"""``ehcli run``, ``validate``, ``tune`` and ``schema``: experiment files in, runs out."""

from __future__ import annotations

import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from ehcli.errors import UserError

if TYPE_CHECKING:  # the CLI imports the rest of ehcli only when a command runs
    from ehcli.config import Experiment
    from ehcli.run.runner import RunSummary

__all__ = ["executor_options", "run", "schema", "tune", "validate"]


def _refuse_broken_plugins() -> None:
    from ehcli.plugin.registry import discover

    broken = [i for i in discover() if i.error is not None]
    if broken:
        listed = "; ".join(f"{i.kind} {i.name!r} ({i.distribution}): {i.error}" for i in broken)
        raise UserError(
            f"--strict: broken plugin(s): {listed}; fix or uninstall them, or run without --strict"
        )


def _fmt(value: float | None, unit: str, digits: int = 4) -> str:
    return "nan" if value is None or not math.isfinite(value) else f"{value:.{digits}g} {unit}"


#: Up to this many cases, ``ehcli run`` prints a line per case (and the progress), beyond
#: the progress alone.
CASE_LINES = 20


def executor_options(
    jobs_help: str, what: str, scheduler_default: str = ""
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """A decorator adding ``--jobs``, ``--executor`` and ``--scheduler``: where ``what``
    runs (run, tune, identify)."""
    options = (
        click.option(
            "--jobs",
            type=click.IntRange(min=1),
            default=1,
            show_default=True,
            help=jobs_help,
        ),
        click.option(
            "--executor",
            type=click.Choice(["local", "dask"]),
            default="local",
            show_default=True,
            help=f"dask: run {what} on a Dask cluster (pip install 'ehcli[dask]').",
        ),
        click.option(
            "--scheduler",
            metavar="ADDR",
            help=f"Dask scheduler address, e.g. tcp://host:8786{scheduler_default}.",
        ),
    )

    def decorate(command: Callable[..., Any]) -> Callable[..., Any]:
        for option in reversed(options):
            command = option(command)
        return command

    return decorate


def _experiment_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """FILE, ``--out``, ``--set``, ``--jobs``, ``--executor``, ``--scheduler``, ``--resume``.

    What ``run`` and ``tune`` both take.
    """
    options = (
        click.argument("file", type=click.Path(path_type=Path)),  # a folder: read_toml's line
        click.option(
            "--out",
            "out",
            type=click.Path(file_okay=False, path_type=Path),
            help="Folder to write (default: results/<experiment name>; a tuning: "
            "results/<[tune] name>, else <experiment>-tune).",
        ),
        click.option(
            "--set",
            "overrides",
            multiple=True,
            metavar="KEY=VALUE",
            help="Override a key, e.g. --set plant.c_neg=6e9 or --set tune.budget=60 "
            "(repeatable; TOML value, else string).",
        ),
        executor_options(
            "Run batches on this many local processes (or Dask workers); a tuning "
            "splits each generation so.",
            "batches",
            " (default: a local cluster)",
        ),
        click.option(
            "--resume",
            is_flag=True,
            help="Finish an interrupted run or tuning: only what is not yet stored runs.",
        ),
    )
    for option in reversed(options):
        command = option(command)
    return command


@click.command()
@_experiment_options
@click.option(
    "--batch-size",
    type=click.IntRange(min=1),
    default=None,
    help="At most this many cases per batch (default: [sweep] batch_size, 512).",
)
@click.option(
    "--plot",
    "with_plot",
    is_flag=True,
    help="Also write the default figure as plot.png beside the results.",
)
@click.option(
    "--strict", is_flag=True, help="Refuse to run while any installed plugin is broken (exit 2)."
)
@click.option(
    "--case-timeout",
    type=click.FloatRange(min=0, min_open=True),
    metavar="SECONDS",
    help="Fail a case whose simulation runs longer (wall time), its batch-mates rerun "
    "without it: [experiment] case_timeout (local executors).",
)
def run(
    file, out, overrides, batch_size, jobs, executor, scheduler, resume, with_plot, strict,
    case_timeout,
):  # fmt: skip
    """Run the experiment FILE and store its results.

    The store is results/<[experiment] name>/ (or --out): cases.parquet,
    timeseries/, units.parquet, experiment.toml, run.json; a rerun keeps the
    run it replaces in <name>.history/. Exit 0 when every case ran, 1 when a
    case failed (a plugin raised) or the filesystem failed during the run, 2
    on bad input (nothing written), 130 on Ctrl-C and 143 on SIGTERM (resume
    with the printed command).

    \b
    Examples:
      ehcli run experiments/paper/fig14-c2.toml --plot
      ehcli run experiments/friction/compare-models.toml --set sweep.repeat=4 --jobs 2
      ehcli run experiments/paper/fig14-c2.toml --set controller.K3=2e-11 --out results/k3
      ehcli run experiments/friction/compare-models.toml --resume
      ehcli run experiments/friction/compare-models.toml --executor dask --scheduler tcp://host:8786
    """
    if strict:
        _refuse_broken_plugins()
    from ehcli.config import load_experiment
    from ehcli.run.interrupts import terminate_as_interrupt
    from ehcli.run.options import RunOptions
    from ehcli.run.progress import Progress
    from ehcli.run.runner import Interrupted, run_experiment, stale_note
    from ehcli.store import StoreError

    if scheduler and executor != "dask":
        raise UserError("--scheduler goes with --executor dask")
    if case_timeout is not None:  # the key, so run.json, --resume and a rerun all say it
        overrides = (*overrides, f"experiment.case_timeout={case_timeout!r}")
    experiment = load_experiment(file, list(overrides))
    run_dir = out or Path("results") / experiment.config.experiment.name
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir}: exists and is not a folder")
    total = len(experiment.cases)

    # the bar (a terminal) or plain lines every few seconds, on stderr, for every run;
    # the bar steps aside for the per-case lines of a small run
    progress = Progress(total)
    # a large sweep's cases are built as it runs: its notes come at the end, from
    # that pass, rather than from a pass of their own over every case first
    early_notes = getattr(experiment.cases, "kept", True)

    def report(row):
        if total <= CASE_LINES:
            progress.clear()
            click.echo(_case_line(row, experiment.varied_keys))

    def opened(writer):
        # the folder is this run's (locked, checked): only now does the run speak
        _announce(experiment, notes=early_notes)
        line = stale_note(writer)
        if line is not None:
            click.echo(f"note: {line}", err=True)
        if executor == "local":  # a Dask worker compiles, or not, with its own cache
            compiling.append(_compile_note(experiment, batch_size))

    compiling: list[bool] = []  # whether the run said it compiles first (opened() tells)
    # where a run this one replaces goes (<name>.history/<its start>): what is new there after
    kept_before = _kept_runs(run_dir)
    options = RunOptions(
        file, out, overrides, jobs, executor, scheduler, resume, batch_size, with_plot, strict
    )
    again = options.resume_command(out=run_dir)  # every option as given, --out its folder
    try:
        with terminate_as_interrupt():  # SIGTERM as Ctrl-C: the batches kept, the resume line
            summary = run_experiment(
                experiment, run_dir, options, report=report, progress=progress, opened=opened
            )
    except Interrupted as exc:
        progress.close(summary=False)
        click.echo(f"{exc}; the finished batches are kept. Resume with: {again}", err=True)
        sys.exit(143 if exc.terminated else 130)
    except StoreError as exc:  # the filesystem failed during the run: exit 1, no traceback
        progress.close(summary=False)
        click.echo(
            f"error: --out {run_dir}: {exc}; the finished batches are kept. Resume with: {again}",
            err=True,
        )
        sys.exit(1)
    except BaseException:
        progress.close(summary=False)  # the error's line starts a line of its own
        raise
    progress.close()
    if any(compiling) and summary.timings.get("startup_seconds", 0.0) >= 1.0:
        # inline, the compile is the run's start-up (workers compile in their own time)
        seconds = summary.timings["startup_seconds"]
        click.echo(f"note: numba compiled it in {seconds:.0f} s; later runs load it", err=True)
    if not early_notes:
        _notes(summary.notes)
    _summarize(summary, total, with_plot, sorted(_kept_runs(run_dir) - kept_before))
    sys.exit(1 if summary.failed else 0)


def _kept_runs(run_dir: Path) -> set[Path]:
    """The earlier runs of ``run_dir`` kept in its history folder."""
    from ehcli.store import history_folder

    history = history_folder(run_dir)
    return set(history.iterdir()) if history.is_dir() else set()


def _announce(experiment: Experiment, notes: bool = True) -> None:
    """The run's first lines: its cases, the replayed recording, analysis notes
    (unless ``notes`` is False: a large sweep's come at its end)."""
    click.echo(f"{experiment.config.experiment.name}: {len(experiment.cases)} case(s)")
    if experiment.recording is not None:
        rec = experiment.recording
        missing = ", ".join(f"{k} {v}" for k, v in rec.missing.items() if v) or "none"
        click.echo(
            f"replay: {os.path.relpath(rec.path)} ({rec.t.size} samples at "
            f"{experiment.config.experiment.sample_rate:g} Hz; missing: {missing})"
        )
    if notes:
        from ehcli.run.record import analysis_notes

        _notes(analysis_notes(experiment))


def _compile_note(experiment: Experiment, batch_size: int | None) -> bool:
    """A line before a first run's silent half minute: what numba compiles, how long
    (True when it said so)."""
    from ehcli.engine.loop import compile_note

    per_batch = min(len(experiment.cases), batch_size or experiment.config.sweep.batch_size)
    line = compile_note(experiment.cases[0], per_batch, experiment.recording)
    if line is not None:
        click.echo(f"note: {line}", err=True)
    return line is not None


def _notes(notes: Sequence[str]) -> None:
    """The analysis notes as ``note: ...`` lines (run.json keeps them)."""
    for note in notes:
        click.echo(f"note: {note}")


def _case_line(row: dict, varied_keys: list[str]) -> str:
    """One finished case: status, rms error, phase lag, its varied values, its error."""
    line = (
        f"case {row['case']:>4} {row['status']:<8} rms_error={_fmt(row['rms_error'], 'N')}"
        f"  phase_lag={_fmt(row['phase_lag_deg'], 'deg', 3)}"
    )
    varied = " ".join(f"{key}={row[key]}" for key in varied_keys)
    if varied:
        line += f"  {varied}"
    if row["error"]:
        line += f"  ({row['error']})"
    return line


def _summarize(
    summary: RunSummary, total: int, with_plot: bool, kept: list[Path] | None = None
) -> None:
    """The run's last lines: resumed and status counts, where the results (and plot) are,
    and where the run it replaced was kept."""
    if summary.resumed_cases:
        click.echo(f"resumed: {summary.resumed_cases} case(s) were already stored")
    if total > CASE_LINES:
        counts = summary.cases["status"].value_counts().to_dict()
        click.echo("status: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    unstable = int((summary.cases["status"] == "unstable").sum())
    if unstable:
        click.echo(
            f"unstable: {unstable} of {total} case(s) ran away (the valve banging, or the "
            "force error above the rule's limits: README, 'Unstable cases'); their error "
            "column says why"
        )
    for line in _loop_lines(summary.loops):
        click.echo(line)
    click.echo(
        f"results: {summary.run_dir}/  (cases.parquet, timeseries/, experiment.toml, run.json)"
    )
    for folder in kept or []:
        click.echo(f"previous run: kept in {folder}/  (ehcli runs {summary.run_dir} lists them)")
    if with_plot:
        _plot_run(summary.run_dir)


def _loop_lines(loops: list[dict]) -> list[str]:
    """``loop: compiled (3 batches)``, or a line per loop with why it was not the compiled
    one: which loop the run's batches ran on (run.json's ``loops``)."""
    total = sum(item["batches"] for item in loops)
    if not total:
        return []
    if len(loops) == 1 and loops[0]["loop"] == "compiled":
        return [f"loop: compiled ({total} batch{'es' * (total > 1)})"]
    return [
        f"loop: {item['loop']} for {item['batches']} of {total} batch(es)"
        + (f" ({item['reason']})" if item["reason"] else "")
        for item in loops
    ]


def _plot_run(run_dir: Path) -> None:
    """``--plot``: the time series as plot.png, and a sweep's figure as sweep.png."""
    from ehcli.analysis.sweep_table import is_sweep
    from ehcli.store import RunFolder

    sweep = is_sweep([run_dir])
    if RunFolder(run_dir).stored_cases():
        from ehcli.analysis.plot import make_figure, save_figure

        path = save_figure(make_figure([run_dir]), run_dir / "plot.png")
        click.echo(f"plot: {path}")
    elif not sweep:
        click.echo("plot: skipped, the run stored no time series", err=True)
    if sweep:
        from ehcli.analysis.plot import save_figure
        from ehcli.analysis.sweep_plot import sweep_figure

        path = save_figure(sweep_figure([run_dir]).figure, run_dir / "sweep.png")
        click.echo(f"plot: {path}  (the sweep: rms_error against its swept keys)")


@click.command()
@_experiment_options
@click.option(
    "--apply",
    "apply_best",
    is_flag=True,
    help="Also write the best values into the experiment file (comments kept), when they "
    "beat the file's own and are not worse on the validation.",
)
@click.option(
    "--force", is_flag=True, help="With --apply: write the best values even when they do not."
)
def tune(file, out, overrides, jobs, executor, scheduler, resume, apply_best, force):
    """Tune the keys of FILE's [tune] table by CMA-ES.

    The first generation also runs the file's own values, on the same noise:
    the result says how much the best improves on them. Each generation's
    candidates run as one set of batches (every scenario, every noise
    replicate); a candidate that diverged, ran away (unstable) or failed in
    any scenario is penalized. The search stops when it converges or its
    budget is spent; a [tune.validation] set then runs the best and the
    file's values on held-out scenarios, side by side. Writes
    trials.parquet, best.toml (runnable as is), convergence.png,
    validation.parquet and tune.json; a rerun keeps the tuning it replaces in
    <name>.history/. --resume continues an interrupted tuning, or a finished
    one with a larger budget.

    \b
    Examples:
      ehcli tune experiments/paper/tune/fig14-c2.toml --jobs 2
      ehcli tune experiments/paper/tune/fig14-c2.toml --set tune.budget=100 --apply
      ehcli tune experiments/paper/tune/fig14-c2.toml --set tune.budget=600 --resume
    """
    from ehcli.tune.cli import TuneOptions, run_tuning

    if scheduler and executor != "dask":
        raise UserError("--scheduler goes with --executor dask")
    if force and not apply_best:
        raise UserError("--force goes with --apply")
    options = TuneOptions(
        file, out, overrides, jobs, executor, scheduler, resume, apply_best, force
    )
    run_tuning(options)


@click.command()
@click.argument("file", type=click.Path(path_type=Path))  # a folder: read_toml's one line
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a key before validating.",
)
@click.option("--strict", is_flag=True, help="Also fail when any installed plugin is broken.")
def validate(file, overrides, strict):
    """Check the experiment FILE without running it: exit 0 valid, 2 not (one line why).

    Reads the file, its plugins' parameters and any replayed recording, and
    counts the cases; imports nothing numerical it does not need, so it
    answers at once.

    \b
    A [tune] table is checked as a tuning (`ehcli tune`): its keys, bounds
    and scenarios, and the experiment it names (or the one it is in); an
    [identify] table as an identification (`ehcli identify plant`): its
    keys, bounds, channels and recordings.

    \b
    Examples:
      ehcli validate experiments/paper/fig14-c2.toml
      ehcli validate experiments/friction/compare-models.toml --set sweep.repeat=8 --strict
      ehcli validate experiments/paper/tune/fig14-c2.toml
    """
    from ehcli.config import load_experiment
    from ehcli.config.overrides import read_toml

    if strict:
        _refuse_broken_plugins()
    raw = read_toml(Path(file))
    found = []  # what is valid, said once everything is checked
    if "experiment" in raw or "tune" not in raw:
        experiment = load_experiment(file, list(overrides))
        found.append(f"{file}: valid, {len(experiment.cases)} case(s)")
    if "tune" in raw:  # a tuning (alone, or in its experiment): its keys, bounds, scenarios
        from ehcli.tune.problem import load_problem

        problem = load_problem(file, list(overrides))
        spec = problem.spec
        found.append(
            f"{file}: valid tuning of {os.path.normpath(problem.experiment_path)}, "
            f"{len(spec.keys)} key(s), "
            f"{len(spec.scenario_names)} scenario(s) x {spec.replicates} replicate(s)"
            + (
                f", {len(spec.held_out)} held-out scenario(s) x "
                f"{spec.validation_replicates} replicate(s)"
                if spec.held_out
                else ""
            )
        )
    if "identify" in raw:  # an identification: its keys, bounds, channels and recordings
        from ehcli.identify.problem import load_problem as load_identification

        fit = load_identification(file, list(overrides))
        found.append(
            f"{file}: valid identification, {len(fit.keys)} key(s) on "
            f"{', '.join(fit.channels)} of {len(fit.fitted)} recording(s)"
            + (f", {len(fit.held_out)} held out" if fit.held_out else "")
        )
    click.echo("\n".join(found))


@click.command()
def schema():
    """Print the experiment file's JSON Schema (for editors: see docs/plugins.md).

    \b
    Examples:
      ehcli schema > ehcli.schema.json
      ehcli schema | jq '.properties.controller'
    """
    from ehcli.config.json_schema import experiment_schema

    click.echo(json.dumps(experiment_schema(), indent=2))
