"""The ``ehcli tune`` command's work: load, search with a line per generation, store."""

from __future__ import annotations

import os
import shutil
import sys
import time
from pathlib import Path

import click
import numpy as np

from ehcli.errors import UserError
from ehcli.store import atomic_write_bytes
from ehcli.tune.output import TuneWriter, best_document, convergence_figure, run_info
from ehcli.tune.problem import OBJECTIVE_UNITS, load_problem
from ehcli.tune.search import tune

__all__ = ["run_tuning"]


def _fmt(value: float) -> str:
    return "nan" if not np.isfinite(value) else f"{value:.4g}"


def run_tuning(
    file: Path,
    out: Path | None,
    overrides: list[str],
    jobs: int,
    executor: str,
    scheduler: str | None,
    resume: bool,
    apply_best: bool,
) -> None:
    """Run ``ehcli tune``: see :func:`ehcli.tune.search.tune` and :mod:`ehcli.tune.output`."""
    started = time.time()
    problem = load_problem(file, overrides)
    spec = problem.spec
    out = out or Path("results") / problem.name
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    unit = OBJECTIVE_UNITS[spec.objective]
    per_candidate = len(spec.scenarios) * spec.replicates
    click.echo(
        f"{problem.name}: tuning {', '.join(spec.keys)} for the {spec.aggregate} "
        f"{spec.objective} over {len(spec.scenarios)} scenario(s) x {spec.replicates} "
        f"replicate(s) ({per_candidate} case(s) a candidate), budget {spec.budget}"
    )
    writer = TuneWriter(out, problem.identity, resume)
    done = writer.done() if resume else None
    if done is not None:
        click.echo(f"resumed: {done['generation'].nunique()} generation(s) already stored")

    def report(generation, trials):
        writer.save_trials(trials, problem)
        ok = trials[trials["status"] == "ok"]["objective"]
        mine = [row["objective"] for row in generation.trials if row["status"] == "ok"]
        failed = sum(row["status"] != "ok" for row in generation.trials)
        best = (ok.min() if spec.direction == "minimize" else ok.max()) if len(ok) else np.nan
        mine_best = (min(mine) if spec.direction == "minimize" else max(mine)) if mine else np.nan
        click.echo(
            f"generation {generation.number:>3}: {len(trials):>5} evaluations  "
            f"best {_fmt(best)} {unit}  this generation {_fmt(mine_best)} "
            f"(median {_fmt(float(np.median(mine)) if mine else np.nan)})"
            + (f"  {failed} penalized" if failed else "")
            + f"  {generation.seconds:.1f} s"
        )

    try:
        result = tune(problem, done, report, jobs, executor, scheduler)
    except KeyboardInterrupt:
        again = " ".join(["ehcli tune", str(file), *(f"--set {o}" for o in overrides)])
        click.echo(
            f"interrupted; the finished generations are kept. Resume with: {again} --resume",
            err=True,
        )
        sys.exit(130)
    best = result.best
    if best is None:
        first = result.trials["error"].iloc[0]
        shutil.rmtree(writer.staging, ignore_errors=True)
        raise UserError(
            f"{file}: every candidate diverged or failed (first: {first}); narrow "
            "the [tune] keys' bounds"
        )
    values = {key: best[key] for key in spec.keys}
    header = (
        f"Tuned by `ehcli tune {file}` ({time.strftime('%Y-%m-%d')}): {spec.aggregate} "
        f"{spec.objective} = {best['objective']:.4g} {unit} over "
        f"{len(spec.scenarios)} scenario(s) x {spec.replicates} noise replicate(s), "
        f"evaluation {int(best['evaluation'])} of {len(result.trials)}."
    )
    text = best_document(problem, values, header)
    figure = convergence_figure(
        result.trials,
        spec.objective,
        spec.direction,
        f"{problem.name}: CMA-ES, population {len(result.trials) // max(result.generations, 1)}",
    )
    folder = writer.finish(text, figure, run_info(problem, result, sys.argv, started))
    click.echo(
        f"stopped: {result.stop}; best {spec.objective} {best['objective']:.4g} {unit}: "
        + ", ".join(f"{k} = {v:.4g}" for k, v in values.items())
    )
    for name in spec.scenario_names:
        column = f"{name}.{spec.objective}"
        sd = best.get(f"{column}_sd", np.nan)
        click.echo(f"  scenario {name}: {spec.objective} {_fmt(best[column])} ± {_fmt(sd)} {unit}")
    click.echo(f"results: {folder}/  (trials.parquet, best.toml, convergence.png, tune.json)")
    if apply_best:
        target = problem.experiment_path
        keep = target == problem.tune_path
        applied = best_document(_without_overrides(problem), values, "", keep_tune=keep)
        atomic_write_bytes(target, applied.encode("utf-8"))
        click.echo(f"applied: {os.path.normpath(target)}")


def _without_overrides(problem):
    """The problem as it is in its file: --set overrides are not written back."""
    from dataclasses import replace

    return replace(problem, overrides={})
