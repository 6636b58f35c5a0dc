"""The ``ehcli tune`` command's work: load, search with a line per generation, validate, store."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import ClassVar

import click
import numpy as np
import pandas as pd

from ehcli.errors import UserError
from ehcli.run.interrupts import Terminated, terminate_as_interrupt
from ehcli.run.options import Invocation
from ehcli.store import StoreError, TuneWriter
from ehcli.tune.apply import refusal, write_back
from ehcli.tune.output import (
    best_document,
    convergence_figure,
    figure_png,
    run_info,
    trial_units,
)
from ehcli.tune.problem import OBJECTIVE_UNITS, TuneProblem, load_problem
from ehcli.tune.search import Generation, TuneResult, population_of, tune
from ehcli.tune.spec import TuneTable
from ehcli.tune.validation import ValidationResult, validate

__all__ = ["TuneOptions", "run_tuning"]


@dataclass
class TuneOptions(Invocation):
    """How ``ehcli tune`` was asked to run (the command's options; see
    :class:`~ehcli.run.options.Invocation` for the shared ones)."""

    command: ClassVar[str] = "tune"

    apply_best: bool = False
    force: bool = False

    def flags(self) -> list[str]:
        return ["--apply"] * self.apply_best + ["--force"] * self.force


def _fmt(value: float) -> str:
    return "nan" if not np.isfinite(value) else f"{value:.4g}"


def _spread(mean: float, sd: float, unit: str) -> str:
    """``9.61 ± 0.32 N``, or ``9.61 N`` for one replicate (no sd to give)."""
    if not np.isfinite(sd):
        return f"{_fmt(mean)} {unit}".rstrip()
    return f"{_fmt(mean)} ± {_fmt(sd)} {unit}".rstrip()


def _relative(best: float, start: float) -> str:
    """The change from ``start`` to ``best``, in percent of ``start``."""
    if not (np.isfinite(best) and np.isfinite(start)) or start == 0:
        return ""
    return f" ({100 * (best - start) / abs(start):+.1f} %)"


def _announce(problem: TuneProblem) -> None:
    spec = problem.spec
    search = problem.search_set
    click.echo(
        f"{problem.name}: tuning {', '.join(spec.keys)} for the {spec.aggregate} "
        f"{spec.objective} over {len(search.scenarios)} scenario(s) x {spec.replicates} "
        f"replicate(s) ({search.per_candidate} case(s) a candidate), budget {spec.budget}"
    )
    held_out = problem.validation_set
    if held_out is not None:
        click.echo(
            f"validation: {len(held_out.scenarios)} held-out scenario(s) x "
            f"{len(held_out.streams)} replicate(s) of noise the search never draws, run "
            "after it on the best and on the file's values"
        )


def run_tuning(options: TuneOptions) -> None:
    """Run ``ehcli tune``: see :func:`ehcli.tune.search.tune` and :mod:`ehcli.store.tuning`.

    Parameters
    ----------
    options : TuneOptions
        What resumes the tuning is derived from them (every option as given).
    """
    started = time.time()
    again = options.resume_command()
    problem = load_problem(options.file, options.overrides)
    spec = problem.spec
    out = options.out or Path("results") / problem.name
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    unit = OBJECTIVE_UNITS[spec.objective]
    _announce(problem)
    writer = TuneWriter(out, problem.identity, options.resume)
    if options.executor == "local":  # a Dask worker compiles, or not, with its own cache
        _compile_note(problem)
    try:
        with terminate_as_interrupt():
            _tune_into(problem, writer, options, again, started, unit)
    finally:
        writer.close()


def _compile_note(problem: TuneProblem) -> None:
    """The line before a first tuning's silent half minute: what numba compiles first."""
    from ehcli.config import build_case
    from ehcli.engine.loop import compile_note

    case = build_case(problem.base, 0, {}, str(problem.tune_path), problem.duration)
    line = compile_note(case, problem.search_set.per_candidate, problem.recording)
    if line is not None:
        click.echo(f"note: {line}", err=True)


def _tune_into(
    problem: TuneProblem,
    writer: TuneWriter,
    options: TuneOptions,
    again: str,
    started: float,
    unit: str,
) -> None:
    spec = problem.spec
    done = writer.done() if options.resume else None
    if done is not None:
        generations = done.loc[done["role"] == "search", "generation"].nunique()
        where = f" of {writer.extends}" if writer.extends is not None else ""
        click.echo(f"resumed: {generations} generation(s){where} already stored")
    population = population_of(spec)
    if spec.budget < population:
        click.echo(
            f"budget {spec.budget} is below one population ({population}): running one "
            f"generation of {population} candidate(s)"
        )
    saved = trial_units(problem)

    def report(generation: Generation, trials: pd.DataFrame) -> None:
        writer.save_trials(trials, saved)
        _generation_line(spec, generation, trials, unit)

    try:
        result = tune(problem, done, report, options.jobs, options.executor, options.scheduler)
        if result.best is None:
            first = result.trials["error"].iloc[0]
            writer.remove()
            raise UserError(
                f"{options.file}: every candidate diverged, ran away or failed (first: "
                f"{first}); narrow the [tune] keys' bounds"
            )
        held_out = validate(
            problem,
            {key: result.best[key] for key in spec.keys},
            options.jobs,
            options.executor,
            options.scheduler,
        )
        _report(problem, result, held_out, unit)
        folder = _finish(problem, writer, result, held_out, started, unit)
    except KeyboardInterrupt as exc:
        what = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        click.echo(f"{what}; {_what_is_kept(writer, again)}", err=True)
        sys.exit(143 if isinstance(exc, Terminated) else 130)
    except StoreError as exc:
        click.echo(
            f"error: --out {writer.destination}: {exc}; {_what_is_kept(writer, again)}", err=True
        )
        sys.exit(1)
    click.echo(f"results: {folder}/  (trials.parquet, best.toml, convergence.png, tune.json)")
    if options.apply_best:
        _apply(problem, result, held_out, options.force)


def _what_is_kept(writer: TuneWriter, again: str) -> str:
    """What an interrupted tuning leaves, and the command that goes on from there."""
    if writer.done() is not None:
        return f"the finished generations are kept. Resume with: {again}"
    first = again.removesuffix(" --resume")
    return f"no generation had finished, nothing is kept. Start again with: {first}"


def _generation_line(
    spec: TuneTable, generation: Generation, trials: pd.DataFrame, unit: str
) -> None:
    ok = trials[trials["status"] == "ok"]["objective"]
    mine = [
        r["objective"] for r in generation.trials if r["status"] == "ok" and r["role"] == "search"
    ]
    failed = sum(r["status"] != "ok" for r in generation.trials)
    pick = min if spec.direction == "minimize" else max
    best = pick(ok) if len(ok) else np.nan
    mine_best = pick(mine) if mine else np.nan
    file_row = next((r for r in generation.trials if r["role"] == "file"), None)
    click.echo(
        f"generation {generation.number:>3}: {len(trials):>5} evaluations  "
        f"best {_fmt(best)} {unit}  this generation {_fmt(mine_best)} "
        f"(median {_fmt(float(np.median(mine)) if mine else np.nan)})"
        + (f"  {failed} penalized" if failed else "")
        + f"  {generation.seconds:.1f} s"
        + (
            f"\n  the file's values: {_fmt(file_row['objective'])} {unit}"
            + (f" ({file_row['status']})" if file_row["status"] != "ok" else "")
            if file_row is not None
            else ""
        )
    )


def _report(
    problem: TuneProblem, result: TuneResult, held_out: ValidationResult | None, unit: str
) -> None:
    """The tuning's result: why it stopped, the best against the file's values, per scenario,
    and the validation side by side."""
    spec = problem.spec
    best, start = result.best, result.start
    assert best is not None
    click.echo(f"stopped: {result.stop}")
    values = ", ".join(f"{k} = {best[k]:.4g}" for k in spec.keys)
    if best["role"] == "file":
        click.echo(
            f"best: the file's own values, {spec.objective} {_fmt(best['objective'])} "
            f"{unit}: {values}"
        )
    else:
        click.echo(
            f"best {spec.objective} {_fmt(best['objective'])} {unit}"
            f"{_relative(best['objective'], start['objective'])} against the file's values' "
            f"{_fmt(start['objective'])} {unit}"
            + (f" ({start['status']})" if start["status"] != "ok" else "")
            + f": {values}"
        )
    for name in problem.search_set.names:
        column = f"{name}.{spec.objective}"
        click.echo(
            f"  scenario {name}: {spec.objective} "
            f"{_spread(best[column], best.get(f'{column}_sd', np.nan), unit)}"
        )
    if held_out is None:
        return
    click.echo(
        f"validation ({len(problem.spec.held_out)} held-out scenario(s) x "
        f"{held_out.replicates} replicate(s)): {spec.objective} [{unit}]"
    )
    table = held_out.table
    rows = []
    for scenario, overrides in problem.spec.held_out:
        cells = []
        for candidate in ("file", "best"):
            row = table[(table["candidate"] == candidate) & (table["scenario"] == scenario)].iloc[0]
            cell = _spread(row["objective"], row["objective_sd"], "")
            cells.append(cell + ("" if row["status"] == "ok" else f" {row['status']}"))
        described = ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in overrides.items()
        )
        rows.append([scenario, *cells, described])
    rows.append(
        [
            spec.aggregate,
            *(
                _fmt(held_out.objectives[c])
                + ("" if held_out.statuses[c] == "ok" else f" {held_out.statuses[c]}")
                for c in ("file", "best")
            ),
            "",
        ]
    )
    from tabulate import tabulate

    text = tabulate(
        rows,
        headers=["scenario", "file's values", "best", "overrides"],
        tablefmt="plain",
        disable_numparse=True,
    )
    for line in text.splitlines():
        click.echo(f"  {line}")
    if held_out.best_is_worse(spec.direction):
        click.echo(
            f"WARNING: the best is WORSE than the file's own values on the held-out "
            f"validation ({spec.aggregate} {spec.objective} {_fmt(held_out.objectives['best'])}"
            f" against {_fmt(held_out.objectives['file'])} {unit}): the tuning does not "
            "generalize; widen [tune.conditions] or the replicates",
            err=True,
        )


def _finish(
    problem: TuneProblem,
    writer: TuneWriter,
    result: TuneResult,
    held_out: ValidationResult | None,
    started: float,
    unit: str,
) -> Path:
    spec = problem.spec
    best = result.best
    assert best is not None
    values = {key: best[key] for key in spec.keys}
    header = (
        f"Tuned by `ehcli tune {problem.tune_path}` ({time.strftime('%Y-%m-%d')}): "
        f"{spec.aggregate} {spec.objective} = {best['objective']:.4g} {unit} over "
        f"{len(problem.search_set.scenarios)} scenario(s) x {spec.replicates} noise "
        f"replicate(s), evaluation {int(best['evaluation'])} of {len(result.trials)} "
        f"(the file's values: {_fmt(result.start['objective'])} {unit})."
    )
    text = best_document(problem, values, header)
    figure = convergence_figure(
        result.trials,
        spec.objective,
        spec.direction,
        f"{problem.name}: CMA-ES, population {result.population}, {spec.aggregate} over "
        f"{problem.search_set.per_candidate} case(s)",
    )
    tables = {}
    if held_out is not None:
        tables["validation.parquet"] = (held_out.table, held_out.units(spec.objective))
    return writer.finish(
        {"best.toml": text.encode(), "convergence.png": figure_png(figure)},
        tables,
        run_info(problem, result, held_out, sys.argv, started),
    )


def _apply(
    problem: TuneProblem, result: TuneResult, held_out: ValidationResult | None, force: bool
) -> None:
    """``--apply``: write the best values into the experiment file, or say why not.

    With ``--force`` the values written are the best of the search's own
    candidates, even when the file's values did better.
    """
    spec = problem.spec
    best, start = result.best, result.start
    assert best is not None
    sign = 1.0 if spec.direction == "minimize" else -1.0
    improved = best["role"] != "file" and sign * best["objective"] < sign * start["objective"]
    worse = held_out is not None and held_out.best_is_worse(spec.direction)
    why = refusal(improved, worse, start["status"] != "ok", force)
    target = problem.experiment_path
    if why is not None:
        click.echo(
            f"not applied: {why}; {os.path.normpath(target)} is unchanged (--force writes anyway)"
        )
        return
    chosen = result.best_search if force and best["role"] == "file" else best
    if chosen is None:
        click.echo("not applied: no candidate of the search ran ok")
        return
    values = {key: chosen[key] for key in spec.keys}
    keep = target == problem.tune_path
    applied = best_document(replace(problem, overrides={}), values, "", keep_tune=keep)
    written = write_back(target, applied, problem.text)
    click.echo(f"applied{' (--force)' if force else ''}: {os.path.normpath(written)}")
