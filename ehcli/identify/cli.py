"""The ``ehcli identify plant`` command's work: load, fit, report, store, write the tables.

The identification is stored as a run (``results/<name>/``, through
:class:`ehcli.store.RunWriter`: the same lock, staging and history): one case
per recording, the fitted plant driven by its command, the recorded
channels beside the simulated ones, with the fit metrics in cases.parquet;
and beside them ``parameters.parquet`` (value, standard error, interval,
status of every key), ``plant.toml`` (the ``[plant]`` and ``[friction]``
tables as fitted), ``fit.png`` (recorded against simulated, residuals),
``search.parquet`` (every CMA-ES evaluation) and ``identify.json``.
"""

from __future__ import annotations

import copy
import json
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import click
import pandas as pd

from ehcli.config import Experiment, read_toml
from ehcli.config.overrides import set_dotted
from ehcli.errors import UserError
from ehcli.identify.bootstrap import Bootstrap, bootstrap
from ehcli.identify.box import Box, box_of, robust_tune_text
from ehcli.identify.evaluate import Evaluator
from ehcli.identify.output import (
    correlation_lines,
    fit_figure,
    fit_lines,
    info,
    parameter_lines,
    parameters_frame,
    plant_tables,
)
from ehcli.identify.problem import IdentifyProblem, Recorded, load_problem
from ehcli.identify.search import Fit, check_start, fit
from ehcli.run.executors import open_executor
from ehcli.run.provenance import file_sha256
from ehcli.run.record import ROW_UNITS, run_info
from ehcli.store import RunWriter, StoreError, atomic_write_bytes, part_name, write_parquet
from ehcli.tune.output import figure_png

__all__ = ["IdentifyOptions", "run_identification", "write_text"]

#: The files an identification adds to its run folder.
PARAMETERS, PLANT, FIGURE, SEARCH, IDENTIFY_INFO = (
    "parameters.parquet",
    "plant.toml",
    "fit.png",
    "search.parquet",
    "identify.json",
)


@dataclass
class IdentifyOptions:
    """How ``ehcli identify plant`` was asked to run (the command's options)."""

    file: Path
    out: Path | None = None
    overrides: list[str] = field(default_factory=list)
    keys: list[str] = field(default_factory=list)  # --fit
    channels: list[str] = field(default_factory=list)
    bootstrap: int | None = None
    jobs: int = 1
    executor: str = "local"
    scheduler: str | None = None
    write_toml: Path | None = None
    template: Path | None = None  # --tune
    write_tune: Path | None = None
    box: Box = "random"
    box_points: int = 16
    box_widen: float = 1.0


def write_text(path: Path, text: str, option: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (an exclusive temporary file under an
    unpredictable name, then renamed: a link planted beside it is never written through)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, text.encode("utf-8"))
    except OSError as exc:
        raise UserError(f"{option} {path}: cannot write: {exc.strerror or exc}") from None


def _announce(problem: IdentifyProblem, options: IdentifyOptions) -> None:
    table = problem.table
    rate = problem.config.experiment.sample_rate
    samples = sum(r.recording.t.size for r in problem.fitted)
    click.echo(
        f"{problem.name}: fitting {', '.join(problem.keys)} on {', '.join(problem.channels)} "
        f"of {len(problem.fitted)} recording(s) ({samples} samples at {rate:g} Hz), "
        f"method {table.method}, weights {_weights_name(table.weights)}"
    )
    described = [
        f"{r.label} ({r.role}, {r.duration:.4g} s)" for r in [*problem.fitted, *problem.held_out]
    ]
    click.echo(f"recordings: {', '.join(described)}")
    if options.jobs > 1 or options.executor != "local":
        click.echo(f"executor: {options.executor}, {options.jobs} job(s)")


def _weights_name(weights: Any) -> str:
    if isinstance(weights, dict):
        return ", ".join(f"{c} {w:g}" for c, w in weights.items())
    return str(weights)


def run_identification(options: IdentifyOptions) -> int:
    """Run ``ehcli identify plant``; returns the exit status (0, or 1: it did not converge).

    Raises
    ------
    UserError
        Bad input, one line, before anything is written.
    StoreError
        When the filesystem fails while the run folder is written.
    """
    started = time.time()
    problem = load_problem(
        options.file, options.overrides, options.keys, options.channels, options.bootstrap
    )
    if options.template is not None:  # checked before the fit, not after it
        template = read_toml(options.template)
        if not isinstance(template.get("tune"), dict):
            raise UserError(
                f"--tune {options.template}: no [tune] table; give the experiment whose gains "
                "to tune, with its [tune] keys (README, 'Tuning gains')"
            )
    out = options.out or Path("results") / problem.name
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    runner = open_executor(options.executor, options.jobs, options.scheduler, batches=2)
    writer = None
    folder = None
    try:
        with tempfile.TemporaryDirectory(prefix="ehcli-identify-") as scratch:
            evaluator = Evaluator(problem, runner, options.jobs, Path(scratch))
            # the recording's command checked, and the keys the data see, before anything
            # is printed or written: a bad recording is one line
            checked = check_start(problem, evaluator)
            _announce(problem, options)
            writer = RunWriter(out, problem.identity)
            result = fit(problem, evaluator, checked, click.echo)
            boot = None
            if problem.table.bootstrap and result.free:
                boot = bootstrap(problem, evaluator, result, problem.table.bootstrap, click.echo)
        frame = parameters_frame(problem, result, boot)
        _report(problem, result, boot, frame)
        recordings = [*problem.fitted, *problem.held_out]
        start_rows = evaluator.run_on(
            problem.values(problem.unit_point(problem.starts)), recordings
        )
        rows = evaluator.run_on(result.values, recordings, writer.timeseries_dir)
        for line in fit_lines(problem, recordings, rows, start_rows):
            click.echo(line)
        timings = {
            "wall_seconds": time.time() - started,
            "simulations": evaluator.simulations,
            "simulated_seconds": evaluator.simulated_seconds,
            "executor_seconds": evaluator.seconds,
        }
        folder = _store(problem, options, writer, result, boot, frame, rows, recordings, timings)
    finally:
        runner.close()
        if writer is not None and folder is None:
            writer.remove()  # interrupted or failed: nothing to resume, nothing left behind
    rate = timings["simulated_seconds"] / max(timings["executor_seconds"], 1e-9)
    click.echo(
        f"{timings['simulations']} simulations, {timings['simulated_seconds']:.4g} simulated s "
        f"in {timings['executor_seconds']:.3g} s ({rate:.4g} simulated s per s)"
    )
    click.echo(
        f"results: {folder}/  (cases.parquet, timeseries/, {PARAMETERS}, {PLANT}, {FIGURE}, "
        f"{IDENTIFY_INFO})"
    )
    if not result.converged:
        _not_converged(problem, result, options)
        return 1
    _write_tables(problem, options, result, frame)
    return 0


def _report(
    problem: IdentifyProblem, result: Fit, boot: Bootstrap | None, frame: pd.DataFrame
) -> None:
    for line in parameter_lines(problem, frame):
        click.echo(line)
    for line in correlation_lines(result):
        click.echo(line)
    if boot is not None and not boot.converged:
        click.echo(
            f"note: the bootstrap's refits moved still after {boot.iterations} Gauss-Newton "
            "steps; its intervals are rough"
        )


def _not_converged(problem: IdentifyProblem, result: Fit, options: IdentifyOptions) -> None:
    last = result.stages[-1]
    values = ", ".join(f"{k} = {result.values[k]:.6g}" for k in result.free)
    unwritten = [
        name
        for name, path in (
            ("--write-toml", options.write_toml),
            ("--write-tune", options.write_tune),
        )
        if path is not None
    ]
    click.echo(
        f"WARNING: the fit did not converge ({last.name}: {last.message}); its last figures: "
        f"weighted cost {last.cost:.6g} after {last.evaluations} evaluations, {values}. Raise "
        "[identify] iterations (least squares) or budget (CMA-ES), or narrow the keys' bounds"
        + (f"; nothing written for {' and '.join(unwritten)}" if unwritten else ""),
        err=True,
    )


def _header(problem: IdentifyProblem) -> str:
    files = ", ".join(r.label for r in problem.fitted)
    return (
        f"Identified by `ehcli identify plant {problem.path}` ({time.strftime('%Y-%m-%d')}) "
        f"from {files}, on {', '.join(problem.channels)}."
    )


def _write_tables(
    problem: IdentifyProblem, options: IdentifyOptions, result: Fit, frame: pd.DataFrame
) -> None:
    """``--write-toml`` and ``--write-tune``, once the fit converged."""
    if options.write_toml is not None:
        write_text(
            options.write_toml, plant_tables(problem, result, _header(problem)), "--write-toml"
        )
        click.echo(f"plant table: {options.write_toml}")
    if options.write_tune is not None:
        assert options.template is not None  # the command checks it
        box = box_of(frame, problem.keys, options.box_widen)
        level = f"{100 * problem.table.level:g} %"
        widened = f" x {options.box_widen:g}" if options.box_widen != 1.0 else ""
        described = "; ".join(f"{k} {lo:.6g} .. {hi:.6g}" for k, (lo, hi) in box.items())
        header = (
            f"{_header(problem)}\nRobust tuning over the fitted keys' {level} intervals"
            f"{widened} ({options.box} box): {described}.\nMade from {options.template}."
        )
        text = robust_tune_text(
            options.template,
            result.values,
            box,
            header,
            options.box,
            options.box_points,
        )
        _check_tuning(options.write_tune, text)
        write_text(options.write_tune, text, "--write-tune")
        click.echo(f"robust tuning: {options.write_tune}  (run: ehcli tune {options.write_tune})")


def _check_tuning(out: Path, text: str) -> None:
    """The robust tuning's file must load as a tuning (else one line, nothing written)."""
    from ehcli.tune.problem import load_problem as load_tuning

    probe = out.with_name(f".{out.stem}.check{out.suffix}")
    write_text(probe, text, "--write-tune")
    try:
        load_tuning(probe)
    except UserError as exc:
        raise UserError(f"--write-tune {out}: the robust tuning would not load: {exc}") from None
    finally:
        probe.unlink(missing_ok=True)


def _fitted_raw(problem: IdentifyProblem, result: Fit) -> dict[str, Any]:
    """The experiment as fitted: the keys' values written in (experiment.toml)."""
    raw = copy.deepcopy(problem.raw)
    for key, value in result.values.items():
        set_dotted(raw, key, value, str(problem.path))
    return raw


def _store(
    problem: IdentifyProblem,
    options: IdentifyOptions,
    writer: RunWriter,
    result: Fit,
    boot: Bootstrap | None,
    frame: pd.DataFrame,
    rows: Sequence[dict],
    recordings: Sequence[Recorded],
    timings: dict[str, Any],
) -> Path:
    """The identification's run folder, moved into place."""
    raw = _fitted_raw(problem, result)
    cases = []
    for r, (recorded, row) in enumerate(zip(recordings, rows, strict=True)):
        row.update(recording=recorded.label, role=recorded.role)
        cases.extend(problem.cases([result.values], recorded, r))
    table = pd.DataFrame(list(rows)).sort_values("case", ignore_index=True)
    first = ["case", "status", "error", "recording", "role"]
    table = table[first + [c for c in table.columns if c not in first]]
    series = [pd.read_parquet(writer.timeseries_dir / part_name(r)) for r in range(len(recordings))]
    figure = fit_figure(problem, recordings, series, rows)
    experiment = Experiment(
        problem.path, raw, problem.config, cases, ["recording", "role"], problem.fitted[0].recording
    )
    run = run_info(
        experiment,
        time.time() - timings["wall_seconds"],
        timings,
        0,
        options.executor,
        options.jobs,
    )
    run["recordings"] = [
        {
            "file": str(r.path),
            "role": r.role,
            "sha256": file_sha256(r.path),
            "samples": int(r.recording.t.size),
            "missing_samples": r.recording.missing,
        }
        for r in recordings
    ]
    trials = pd.DataFrame(result.trials)
    try:
        atomic_write_bytes(writer.staging / FIGURE, figure_png(figure))
        atomic_write_bytes(
            writer.staging / PLANT, plant_tables(problem, result, _header(problem)).encode()
        )
        write_parquet(frame, writer.staging / PARAMETERS, {})
        if len(trials):
            write_parquet(trials, writer.staging / SEARCH, {"cost": ""})
        document = info(problem, result, frame, boot, timings)
        atomic_write_bytes(
            writer.staging / IDENTIFY_INFO,
            (json.dumps(document, indent=2, default=str) + "\n").encode(),
        )
    except OSError as exc:
        raise StoreError(f"writing {writer.staging}: {exc.strerror or exc}") from None
    units = {**ROW_UNITS, "recording": "", "role": ""}
    return writer.finish(table, units, raw, run)
