"""What a tuning leaves: ``results/<name>/`` with the trials, the best experiment, a plot.

    results/<name>/
      trials.parquet     every evaluation: generation, values, objective, status,
                         per-scenario metrics (the mean over its replicates)
      best.toml          the experiment with the best values written in, runnable as is
      convergence.png    objective against evaluations, best so far
      tune.json          the table as run, versions, stop reason, timings, the best

Like a run, a tuning is built in ``.<name>.partial`` beside its destination
(trials.parquet rewritten after every generation) and moved into place when
it ends, so an interruption leaves the last finished generation for
``ehcli tune --resume`` and never harms an earlier tuning's folder.
"""

from __future__ import annotations

import json
import time
from collections.abc import MutableMapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pandas as pd

from ehcli.store import atomic_write_bytes, move_into_place, open_staging, write_parquet
from ehcli.tune.problem import OBJECTIVE_UNITS, TuneProblem

if TYPE_CHECKING:  # matplotlib is imported when a figure is drawn
    from matplotlib.figure import Figure

    from ehcli.tune.search import TuneResult

__all__ = [
    "TuneWriter",
    "best_document",
    "convergence_figure",
    "run_info",
    "set_dotted_toml",
]


class TuneWriter:
    """The staging folder of a tuning, and its move into place.

    Parameters
    ----------
    out : Path
        Destination folder.
    identity : str
        :attr:`TuneProblem.identity`; a resume must match it.
    resume : bool
        Keep a matching staging folder's trials.
    """

    def __init__(self, out: Path, identity: str, resume: bool) -> None:
        self.out = Path(out)
        self.staging = open_staging(
            self.out, identity, resume, "another [tune] table, experiment or overrides"
        )

    def done(self) -> pd.DataFrame | None:
        """The trials of the generations already finished (on a resume)."""
        path = self.staging / "trials.parquet"
        return pd.read_parquet(path) if path.is_file() else None

    def save_trials(self, trials: pd.DataFrame, problem: TuneProblem) -> None:
        """Replace trials.parquet with every trial so far (atomically), units in its metadata."""
        spec = problem.spec
        units = {"objective": OBJECTIVE_UNITS[spec.objective]}
        for name in spec.scenario_names:
            units.update({f"{name}.{m}": u for m, u in OBJECTIVE_UNITS.items()})
            units[f"{name}.{spec.objective}_sd"] = OBJECTIVE_UNITS[spec.objective]
        write_parquet(trials, self.staging / "trials.parquet", units)

    def finish(self, best_toml: str, figure: Figure, info: dict[str, Any]) -> Path:
        """Write best.toml, convergence.png and tune.json; move the folder into place."""
        atomic_write_bytes(self.staging / "best.toml", best_toml.encode())
        figure.savefig(self.staging / "convergence.png", dpi=110)
        atomic_write_bytes(
            self.staging / "tune.json", (json.dumps(info, indent=2, default=str) + "\n").encode()
        )
        (self.staging / "meta.json").unlink()
        return move_into_place(self.staging, self.out)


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

    document = tomlkit.parse(problem.experiment_path.read_text(encoding="utf-8"))
    if not keep_tune and "tune" in document:
        del document["tune"]
    for key, value in {**problem.overrides, **values}.items():
        set_dotted_toml(document, key, value)
    text = tomlkit.dumps(document)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    return text


def convergence_figure(trials: pd.DataFrame, objective: str, direction: str, title: str) -> Figure:
    """Objective of every evaluation (penalized ones marked at the top) and the best so far."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit = OBJECTIVE_UNITS.get(objective, "")
    fig, ax = plt.subplots(figsize=(7.5, 4.2), layout="constrained")
    ok = trials["status"] == "ok"
    ax.plot(
        trials.loc[ok, "evaluation"],
        trials.loc[ok, "objective"],
        ".",
        ms=4,
        color="0.55",
        label="evaluation",
    )
    measured = trials["objective"].where(ok)
    best = measured.cummin() if direction == "minimize" else measured.cummax()
    ax.step(trials["evaluation"], best, where="post", color="C0", lw=2, label="best so far")
    if (~ok).any():
        top = trials.loc[ok, "objective"].max() if ok.any() else 1.0
        ax.plot(
            trials.loc[~ok, "evaluation"],
            [top] * int((~ok).sum()),
            "x",
            color="C3",
            label="diverged or failed (penalized)",
        )
    finite = trials.loc[ok, "objective"]
    if len(finite) and (finite > 0).all() and finite.max() / finite.min() > 20:
        ax.set_yscale("log")
    ax.set_xlabel("evaluation")
    ax.set_ylabel(f"{objective} [{unit}]" if unit else objective)
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center right")  # penalized evaluations sit along the top
    return fig


def run_info(
    problem: TuneProblem, result: TuneResult, command: list[str], started: float
) -> dict[str, Any]:
    """tune.json: what ran, on what, how it ended (``best`` None when no candidate ran ok)."""
    from ehcli.run.provenance import git_commit, library_versions

    spec = problem.spec
    return {
        "ehcli_command": command,
        "versions": library_versions(),
        "identity": problem.identity,
        "tune_file": str(problem.tune_path),
        "experiment_file": str(problem.experiment_path),
        "git_commit": git_commit(problem.experiment_path.resolve().parent),
        "tune": spec.model_dump(),
        "overrides": problem.overrides,
        "evaluations": int(len(result.trials)),
        "generations": result.generations,
        "resumed_generations": result.resumed_generations,
        "stop": result.stop,
        "best": (
            None
            if result.best is None
            else {
                k: v
                for k, v in result.best.items()
                if k in ("evaluation", "generation", "objective", *spec.keys)
            }
        ),
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "timings": {"wall_seconds": time.time() - started, "generation_seconds": result.timings},
    }
