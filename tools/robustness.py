"""The paper's controllers off the point they were tuned at (issue 24): one row a condition.

Every controller file of experiments/paper (full = fig10, C1 = fig12, C2 =
fig14, PI = pi-baseline) runs each condition with ``REPLICATES`` noise
seeds, all of a file's conditions in one batch (a zip sweep, metrics only).
A condition sets experiment keys, which the plant and the controllers' model
terms both see (the plant's Ps, β and c_neg are the controller's too, as an
experiment file states them); the friction rows are the exception that the
issue asks for: the plant's friction scaled (every coefficient of its law)
while the feedforward keeps assuming the file's (``feedforward_scale``
divided by the same factor), so the feedforward is off by that much.

``study()`` gives the table; ``verdicts()`` checks the paper's claims on each
row; ``make paper`` writes both into docs/paper/RESULTS.md and
tests/test_paper_claims.py asserts the issue's bounds on them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehcli.config import load_experiment, resolved_plant
from ehcli.engine.loop import simulate_batch
from ehcli.run.batch import case_rows

__all__ = ["CONTROLLERS", "REPLICATES", "Cell", "conditions", "study", "verdicts"]

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper"
#: The controllers compared, by their experiment file.
CONTROLLERS = {
    "full": "fig10-full.toml",
    "C1": "fig12-c1.toml",
    "C2": "fig14-c2.toml",
    "PI": "pi-baseline.toml",
}
#: Noise replicates per condition.
REPLICATES = 8
#: Friction keys scaled together by a friction row (those a model has).
_FRICTION_KEYS = ("Fs", "Fc", "sigma_s", "viscous")


@dataclass
class Cell:
    """One controller under one condition: rms error over the replicates and their statuses."""

    mean: float  # over the ok and unstable cases [N]
    sd: float
    unstable: int
    diverged: int
    lag: float  # mean phase lag [deg]

    def text(self) -> str:
        """``3.49 ± 0.12`` with ``(2 unstable)`` where some ran away."""
        bad = [
            f"{n} {what}"
            for n, what in ((self.unstable, "unstable"), (self.diverged, "diverged"))
            if n
        ]
        core = f"{self.mean:.3g} ± {self.sd:.2g}" if np.isfinite(self.mean) else "–"
        return core + (f" ({', '.join(bad)})" if bad else "")


def conditions(
    path: Path, online: dict[str, Any] | None = None
) -> list[tuple[str, dict[str, Any]]]:
    """The rows of the study for one experiment file, as (label, dotted overrides).

    ``online``: controller keys that switch the friction feedforward to its
    on-line estimate; with them the friction rows are repeated so.
    """
    experiment = load_experiment(path)
    case = experiment.cases[0]
    plant = resolved_plant(case.config.plant)
    offset = case.config.reference.offset
    rows: list[tuple[str, dict[str, Any]]] = [
        ("nominal", {}),
        ("0.5 Hz", {"reference.frequency": 0.5}),
        ("2 Hz", {"reference.frequency": 2.0}),
        (f"{offset:g} ± 50 N", {"reference.amplitude": 50.0}),
        (f"{offset:g} ± 250 N", {"reference.amplitude": 250.0}),
        ("c_neg 5e9", {"plant.c_neg": 5.0e9}),
        ("c_neg 8e9", {"plant.c_neg": 8.0e9}),
    ]
    for label, factor in (("β −20 %", 0.8), ("β +20 %", 1.2)):
        # a, lambda and c all scale with the bulk modulus (docs/model.md section 1)
        rows.append((label, {"plant.beta_scale": factor}))
    for label, factor in (("Ps −20 %", 0.8), ("Ps +20 %", 1.2)):
        rows.append((label, {"plant.Ps": factor * plant["Ps"]}))
    params = case.friction_params.model_dump()
    scaled = [k for k in _FRICTION_KEYS if k in params]
    has_feedforward = getattr(case.controller_params, "friction_feedforward", False)
    for label, factor in (("friction +25 %", 1.25), ("friction −25 %", 0.75)):
        row = {f"friction.{k}": factor * params[k] for k in scaled}
        if has_feedforward:  # the feedforward keeps assuming the file's friction
            row["controller.feedforward_scale"] = case.controller_params.feedforward_scale / factor
        rows.append((label, row))
        if online and has_feedforward:
            rows.append((f"{label}, on-line estimate", {**row, **online}))
    return rows


def _zip(rows: list[tuple[str, dict[str, Any]]], path: Path) -> dict[str, list[Any]]:
    """The rows as one zip sweep: every key a row sets, its file value in the others."""
    case = load_experiment(path).cases[0]
    plant = resolved_plant(case.config.plant)

    def as_in_the_file(key: str) -> Any:
        table, name = key.split(".", 1)
        return plant[name] if table == "plant" and name in plant else case.value(key)

    keys = list(dict.fromkeys(k for _, row in rows for k in row))
    return {k: [row.get(k, as_in_the_file(k)) for _, row in rows] for k in keys}


def study(
    replicates: int = REPLICATES, online: dict[str, Any] | None = None, folder: Path = PAPER
) -> tuple[list[str], dict[str, dict[str, Cell]]]:
    """Each condition x controller: rms error mean ± sd over ``replicates``, unstable counts.

    Returns
    -------
    labels : list of str
        The rows, in order (a controller without a row's keys has no cell there).
    cells : dict
        Controller -> row label -> :class:`Cell`.
    """
    labels: list[str] = []
    cells: dict[str, dict[str, Cell]] = {}
    for name, file in CONTROLLERS.items():
        path = folder / file
        rows = conditions(path, online)
        labels += [label for label, _ in rows if label not in labels]
        zipped = "{" + ", ".join(f'"{k}" = {_toml(v)}' for k, v in _zip(rows, path).items()) + "}"
        experiment = load_experiment(
            path, [f"sweep.zip={zipped}", f"sweep.repeat={replicates}", 'output.timeseries="none"']
        )
        result = simulate_batch(experiment.cases)
        found = case_rows(experiment.cases, result, None, [])
        cells[name] = {}
        for r, (label, _) in enumerate(rows):
            mine = found[r * replicates : (r + 1) * replicates]
            rms = np.array([row["rms_error"] for row in mine], dtype=float)
            lag = np.array([row["phase_lag_deg"] for row in mine], dtype=float)
            statuses = [row["status"] for row in mine]
            cells[name][label] = Cell(
                float(np.nanmean(rms)) if np.isfinite(rms).any() else np.nan,
                float(np.nanstd(rms, ddof=1)) if np.isfinite(rms).sum() > 1 else np.nan,
                statuses.count("unstable"),
                statuses.count("diverged"),
                float(np.nanmean(lag)) if np.isfinite(lag).any() else np.nan,
            )
    return labels, cells


def _toml(values: list[Any]) -> str:
    return (
        "[" + ", ".join(repr(float(v)) if isinstance(v, float) else repr(v) for v in values) + "]"
    )


def verdicts(labels: list[str], cells: dict[str, dict[str, Cell]]) -> dict[str, dict[str, bool]]:
    """The paper's claims on every row: the order full < C1 < C2 in rms error, C2 lagging
    C1, PI worse than C1, and no controller running away.

    Returns row label -> claim -> whether it holds (absent where a cell is missing).
    """
    out: dict[str, dict[str, bool]] = {}
    for label in labels:
        row = {name: cells[name].get(label) for name in cells}
        checks: dict[str, bool] = {}
        full, c1, c2, pi = (row.get(n) for n in ("full", "C1", "C2", "PI"))
        if full and c1 and c2:
            checks["full < C1 < C2"] = bool(full.mean < c1.mean < c2.mean)
            checks["C2 lags C1"] = bool(c2.lag > c1.lag)
        if pi and c1:
            checks["PI worse than C1"] = bool(pi.mean > c1.mean)
        checks["none unstable"] = all(c.unstable + c.diverged == 0 for c in row.values() if c)
        out[label] = checks
    return out


def markdown(labels: list[str], cells: dict[str, dict[str, Cell]]) -> str:
    """The table, a row a condition, and each row's verdicts."""
    names = list(cells)
    checks = verdicts(labels, cells)
    claims = list(dict.fromkeys(c for row in checks.values() for c in row))
    head = "| condition | " + " | ".join(names) + " | " + " | ".join(claims) + " |"
    rule = "|---" * (1 + len(names) + len(claims)) + "|"
    lines = [head, rule]
    for label in labels:
        values = [cells[n][label].text() if label in cells[n] else "" for n in names]
        marks = [
            ("holds" if checks[label][c] else "**no**") if c in checks[label] else ""
            for c in claims
        ]
        lines.append(f"| {label} | " + " | ".join(values + marks) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import time

    t0 = time.time()
    labels, cells = study()
    print(markdown(labels, cells))
    print(f"{time.time() - t0:.0f} s")
