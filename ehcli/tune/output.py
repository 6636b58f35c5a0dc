"""What a tuning leaves, made: best.toml's text, the convergence figure, tune.json's content.

The folder itself (``results/<name>/``, its staging, lock and history) is
the store's: :mod:`ehcli.store.tuning`.
"""

from __future__ import annotations

import time
from collections.abc import MutableMapping
from typing import TYPE_CHECKING, Any

import pandas as pd

from ehcli.tune.problem import OBJECTIVE_UNITS, TuneProblem

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn
    from matplotlib.figure import Figure

    from ehcli.tune.search import TuneResult
    from ehcli.tune.validation import ValidationResult

__all__ = [
    "best_document",
    "convergence_figure",
    "figure_png",
    "run_info",
    "set_dotted_toml",
    "trial_units",
]


def set_dotted_toml(document: MutableMapping[str, Any], key: str, value: Any) -> None:
    """Set ``table.key`` (any depth) in a tomlkit document, creating tables as needed."""
    import tomlkit

    node = document
    parts = key.split(".")
    for part in parts[:-1]:
        if part not in node:
            node[part] = tomlkit.table()
        node = node[part]
    node[parts[-1]] = value


def best_document(
    problem: TuneProblem, values: dict[str, float], header: str, keep_tune: bool = False
) -> str:
    """The experiment file's text with ``values`` written in, its comments kept.

    Parameters
    ----------
    problem : TuneProblem
    values : dict
        Dotted key -> value.
    header : str
        A comment put at the top (each line gets ``# ``).
    keep_tune : bool
        Keep the ``[tune]`` table (when writing back into a file that holds it).
    """
    import tomlkit

    document = tomlkit.parse(problem.text)  # the text tuned, whatever the file holds now
    if not keep_tune and "tune" in document:
        del document["tune"]
    for key, value in {**problem.overrides, **values}.items():
        set_dotted_toml(document, key, value)
    text = tomlkit.dumps(document)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return text


def trial_units(problem: TuneProblem) -> dict[str, str]:
    """The unit of each column of trials.parquet."""
    spec = problem.spec
    units = {"objective": OBJECTIVE_UNITS[spec.objective]}
    for name in spec.scenario_names:
        units.update({f"{name}.{m}": u for m, u in OBJECTIVE_UNITS.items()})
        units[f"{name}.{spec.objective}_sd"] = OBJECTIVE_UNITS[spec.objective]
    return units


def figure_png(figure: Figure) -> bytes:
    """A figure as PNG bytes; the figure is closed (pyplot keeps every open one)."""
    import io

    import matplotlib.pyplot as plt

    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


def convergence_figure(trials: pd.DataFrame, objective: str, direction: str, title: str) -> Figure:
    """Objective of every evaluation, the best so far, and the file's values marked.

    A log axis when every objective is positive (the part near the optimum
    is what matters); penalized evaluations are marked along the top.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit = OBJECTIVE_UNITS.get(objective, "")
    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")
    ok = trials["status"] == "ok"
    search = trials["role"] == "search"
    ax.plot(
        trials.loc[ok & search, "evaluation"],
        trials.loc[ok & search, "objective"],
        ".",
        ms=4,
        color="0.55",
        label="evaluation",
    )
    measured = trials["objective"].where(ok)
    best = measured.cummin() if direction == "minimize" else measured.cummax()
    ax.step(trials["evaluation"], best, where="post", color="C0", lw=2, label="best so far")
    start = trials[~search]
    if len(start) and ok[start.index[0]]:
        value = float(start["objective"].iloc[0])
        ax.axhline(value, color="C1", lw=1, ls="--")
        ax.plot([0], [value], "D", color="C1", ms=7, label=f"the file's values ({value:.4g})")
    finite = trials.loc[ok, "objective"]
    if len(finite) and (finite > 0).all():
        from matplotlib.ticker import FuncFormatter

        ax.set_yscale("log")
        plain = FuncFormatter(lambda value, _: f"{value:g}")  # 30, not 3 x 10^1
        ax.yaxis.set_major_formatter(plain)
        ax.yaxis.set_minor_formatter(plain)
    if (~ok).any():
        top = finite.max() if len(finite) else 1.0
        ax.plot(
            trials.loc[~ok, "evaluation"],
            [top] * int((~ok).sum()),
            "x",
            color="C3",
            label="diverged, unstable or failed (penalized)",
        )
    ax.set_xlabel("evaluation (0: the file's values)")
    ax.set_ylabel(f"{objective} [{unit}]" if unit else objective)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper right")
    return fig


def run_info(
    problem: TuneProblem,
    result: TuneResult,
    validation: ValidationResult | None,
    command: list[str],
    started: float,
) -> dict[str, Any]:
    """tune.json: what ran, on what, how it ended (``best`` None when no candidate ran ok).

    Where it came from is said as run.json says it (:func:`ehcli.run.provenance.origin`).
    """
    from ehcli.run.provenance import origin

    spec = problem.spec

    def trial(row: dict | None) -> dict | None:
        if row is None:
            return None
        keep = ("evaluation", "generation", "objective", "status", *spec.keys)
        return {k: row[k] for k in keep if k in row}

    return {
        "kind": "tuning",
        # as run.json says it: command, versions, code, experiment and its repository, host
        **origin(problem.experiment_path, command),
        "identity": problem.identity,
        "tune_file": str(problem.tune_path),
        "tune": spec.model_dump(),
        "overrides": problem.overrides,
        "scenarios": dict(problem.search_set.scenarios),
        "evaluations": int(len(result.trials)),
        "population": result.population,
        "generations": result.generations,
        "resumed_generations": result.resumed_generations,
        "stop": result.stop,
        "start": trial(result.start),
        "best": trial(result.best),
        "validation": None
        if validation is None
        else {
            "replicates": validation.replicates,
            "scenarios": dict(problem.spec.held_out),
            "objective": validation.objectives,
            "status": validation.statuses,
            "best_is_worse": validation.best_is_worse(spec.direction),
        },
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "timings": {"wall_seconds": time.time() - started, "generation_seconds": result.timings},
    }
