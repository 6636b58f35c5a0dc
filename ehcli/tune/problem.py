"""A tuning problem: the experiment, its ``[tune]`` table, and the cases of a generation.

Every candidate runs in every scenario with ``replicates`` noise seeds. The
replicates are common random numbers: replicate r of every candidate draws
the sensor noise of case r of the experiment (``Case.stream = r``), so two
candidates differ by their gains only, and ``ehcli run best.toml --set
sweep.repeat=R`` reproduces the tuned objective of a one-scenario tuning.
The held-out validation draws streams ``R, R + 1, ...``: noise the search
never saw.
"""

from __future__ import annotations

import copy
import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ehcli.analysis.metrics import ESTIMATE_METRIC_UNITS, METRIC_UNITS
from ehcli.config import (
    Case,
    ExperimentFile,
    apply_overrides,
    build_case,
    read_toml,
    validate_base,
)
from ehcli.config.recording import Recording
from ehcli.errors import UserError
from ehcli.tune.spec import TuneTable, describe_error

__all__ = ["OBJECTIVE_UNITS", "ScenarioSet", "TuneProblem", "load_problem"]

#: Metrics of cases.parquet an objective may name, with their units.
OBJECTIVE_UNITS: dict[str, str] = {**METRIC_UNITS, **ESTIMATE_METRIC_UNITS, "u_rms_difference": "V"}


@dataclass
class TuneProblem:
    """What ``ehcli tune`` optimizes.

    Attributes
    ----------
    tune_path : Path
        The file holding ``[tune]``.
    experiment_path : Path
        The experiment tuned: ``tune_path`` itself, or ``[tune] experiment``.
    raw : dict
        The experiment as tuned (overrides applied), without ``[tune]``.
    overrides : dict
        The ``--set`` keys that apply to the experiment.
    spec : TuneTable
    config : ExperimentFile
    base : dict
        ``raw`` without ``[sweep]``: what every case starts from.
    recording : ehcli.config.recording.Recording or None
    duration : float
        Of every case [s].
    starts : dict
        Initial value of each key for the search (``start``, else the file's
        value when inside the bounds, else the middle of the range).
    file_values : dict
        Each key's value in the experiment as it is (the file's, else the
        default): what the user has, evaluated first on the same replicates.
    text : str
        The experiment file's text as read at the start: best.toml and
        ``--apply`` are built from it.
    """

    tune_path: Path
    experiment_path: Path
    raw: dict[str, Any]
    overrides: dict[str, Any]
    spec: TuneTable
    config: ExperimentFile
    base: dict[str, Any]
    recording: Recording | None
    duration: float
    starts: dict[str, float]
    file_values: dict[str, float]
    text: str

    @property
    def name(self) -> str:
        """The tuning's name: ``[tune] name``, else ``<experiment name>-tune``."""
        return self.spec.name or f"{self.config.experiment.name}-tune"

    @property
    def identity(self) -> str:
        """SHA-256 of the experiment and the study as tuned (:meth:`TuneTable.study`):
        a resume must match it."""
        canonical = json.dumps(
            {"experiment": self.raw, "tune": self.spec.study()}, sort_keys=True, default=str
        )
        return hashlib.sha256(canonical.encode()).hexdigest()

    @property
    def search_set(self) -> ScenarioSet:
        """The scenarios and noise streams the search scores candidates on."""
        spec = self.spec
        scenarios = [(n, spec.scenario_overrides(i)) for i, n in enumerate(spec.scenario_names)]
        return ScenarioSet(
            scenarios, list(range(spec.replicates)), nominal_weight=spec.nominal_weight
        )

    @property
    def validation_set(self) -> ScenarioSet | None:
        """The held-out scenarios, on noise streams the search never drew (None: none)."""
        spec = self.spec
        if not spec.held_out:
            return None
        first = spec.replicates
        return ScenarioSet(spec.held_out, list(range(first, first + spec.validation_replicates)))

    def cases(
        self,
        candidates: list[dict[str, float]],
        first_index: int,
        label: str,
        scenarios: ScenarioSet | None = None,
    ) -> tuple[list[Case], dict[int, str]]:
        """The cases of a generation, candidate-major, then scenario, then replicate.

        Parameters
        ----------
        candidates : list of dict
            Each candidate's dotted keys and values.
        first_index : int
            The first case's id.
        label : str
            Names the generation in messages.
        scenarios : ScenarioSet, optional
            Where to run them (default: :attr:`search_set`).

        Returns
        -------
        cases : list of Case
            For the candidates that validate.
        invalid : dict
            Candidate number -> the reason it did not validate.
        """
        chosen = scenarios or self.search_set
        cases: list[Case] = []
        invalid: dict[int, str] = {}
        index = first_index
        for c, values in enumerate(candidates):
            built: list[Case] = []
            try:
                for _, overrides in chosen.scenarios:
                    assignment = {**overrides, **values}
                    for stream in chosen.streams:
                        built.append(
                            build_case(
                                self.base,
                                index + len(built),
                                assignment,
                                f"{label} candidate {c}",
                                self.duration,
                                {},
                                stream=stream,
                            )
                        )
            except UserError as exc:
                invalid[c] = str(exc)
                built = []
            cases.extend(built)
            index += chosen.per_candidate
        return cases, invalid


@dataclass
class ScenarioSet:
    """Scenarios and the noise streams each runs: a candidate's cases."""

    scenarios: list[tuple[str, dict[str, Any]]]  # (name, dotted overrides)
    streams: list[int]  # Case.stream of each replicate
    #: > 0: the first scenario is the file as it is, weighted so in the objective
    nominal_weight: float = 0.0

    @property
    def names(self) -> list[str]:
        """Each scenario's name."""
        return [name for name, _ in self.scenarios]

    @property
    def per_candidate(self) -> int:
        """Cases per candidate: scenarios x replicates."""
        return len(self.scenarios) * len(self.streams)


def _experiment_raw(tune_path: Path, file_raw: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """The experiment a tune file tunes, as parsed (``[tune]`` removed)."""
    target = file_raw["tune"].get("experiment") if isinstance(file_raw["tune"], dict) else None
    if target is None:
        return tune_path, {k: v for k, v in file_raw.items() if k != "tune"}
    if not isinstance(target, str):
        raise UserError(f"{tune_path}: [tune] experiment: must be a path (got {target!r})")
    others = [k for k in file_raw if k != "tune"]
    if others:
        raise UserError(
            f"{tune_path}: [{others[0]}]: a tune file with [tune] experiment "
            "holds [tune] only; change the experiment file, or --set the key"
        )
    experiment_path = tune_path.parent / target
    if not experiment_path.exists():  # say which file names it, and where it was looked for
        raise UserError(
            f"{tune_path}: [tune] experiment: {target!r}: no such file "
            f"({os.path.normpath(experiment_path)}; a path relative to the tune file)"
        )
    return experiment_path, read_toml(experiment_path)


def load_problem(path: str | Path, overrides: Sequence[str] = ()) -> TuneProblem:
    """Read and check a tuning: the ``[tune]`` table, its keys, bounds and scenarios.

    Parameters
    ----------
    path : str or Path
        An experiment file with a ``[tune]`` table, or a file holding only
        ``[tune]`` whose ``experiment`` names the experiment file.
    overrides : sequence of str
        ``--set dotted.key=value``; ``tune.*`` keys change the table.

    Raises
    ------
    UserError
        One line naming the file, the key and the problem.
    """
    tune_path = Path(path)
    file_raw = read_toml(tune_path)
    if not isinstance(file_raw.get("tune"), dict):
        raise UserError(
            f"{tune_path}: no [tune] table; add one with the keys to tune, e.g. "
            '[tune.keys] "controller.K3" = { low = 1e-11, high = 1e-10, '
            'scale = "log" }'
        )
    experiment_path, raw = _experiment_raw(tune_path, file_raw)
    # read again: best.toml and --apply are built from this text, whatever changes later
    text = _read_text(experiment_path)
    raw = copy.deepcopy(raw)
    raw["tune"] = copy.deepcopy(file_raw["tune"])
    raw["tune"].pop("experiment", None)
    values = apply_overrides(raw, overrides, str(tune_path))
    tune_raw = raw.pop("tune")
    if file_raw["tune"].get("experiment") is not None:
        tune_raw["experiment"] = file_raw["tune"]["experiment"]
    try:
        spec = TuneTable.model_validate(tune_raw)
    except ValidationError as exc:
        raise UserError(f"{tune_path}: {describe_error(exc)}") from None
    if spec.objective not in OBJECTIVE_UNITS:
        raise UserError(
            f"{tune_path}: [tune] objective: unknown metric {spec.objective!r}; "
            f"one of {', '.join(OBJECTIVE_UNITS)}"
        )
    sweep = raw.get("sweep", {})
    if isinstance(sweep, dict) and any(k in sweep for k in ("grid", "zip", "random", "repeat")):
        raise UserError(
            f"{experiment_path}: [sweep]: a tuned experiment has no sweep of its "
            "own; use [tune] scenarios (override sets) and replicates (noise seeds)"
        )
    config, base, recording, duration = validate_base(raw, experiment_path)
    problem = TuneProblem(
        tune_path,
        experiment_path,
        raw,
        {k: v for k, v in values.items() if not k.startswith("tune.")},
        spec,
        config,
        base,
        recording,
        duration,
        {},
        {},
        text,
    )
    problem.starts, problem.file_values = _check_keys(problem)
    return problem


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None


def _check_keys(problem: TuneProblem) -> tuple[dict[str, float], dict[str, float]]:
    """Every key, at both bounds in every scenario, must validate as a float setting;
    every validation scenario must validate.

    Returns
    -------
    starts : dict
        Where the search starts.
    file_values : dict
        The experiment's own values of the keys.
    """
    spec, where = problem.spec, problem.tune_path
    starts, file_values = {}, {}
    for scenario_name, scenario in [*problem.search_set.scenarios, *spec.held_out]:
        both = sorted(set(scenario) & set(spec.keys))
        if both:  # the candidate's value would win: the scenario would not be what it says
            raise UserError(
                f'{where}: [tune] scenario {scenario_name!r} sets the tuned key "{both[0]}"; '
                "a scenario may vary only keys the search does not tune"
            )
    for scenario_name, scenario in spec.held_out:
        build_case(
            problem.base,
            0,
            scenario,
            f"{where}: [tune.validation] scenario {scenario_name!r}",
            problem.duration,
        )
    for s, scenario_name in enumerate(spec.scenario_names):
        scenario = spec.scenario_overrides(s)
        plain = build_case(
            problem.base,
            0,
            scenario,
            f"{where}: [tune] scenario {scenario_name!r}",
            problem.duration,
        )
        for key, bounds in spec.keys.items():
            current = plain.value(key)
            for value in (bounds.low, bounds.high):
                case = build_case(
                    problem.base,
                    0,
                    {**scenario, key: value},
                    f'{where}: [tune] keys."{key}" = {value!r}',
                    problem.duration,
                )
                got = case.value(key)
                if isinstance(got, bool) or not isinstance(got, float):
                    raise UserError(
                        f'{where}: [tune] keys."{key}": not a number setting '
                        f"(it validates as {got!r}); tune float keys only"
                    )
            if s == 0:
                inside = isinstance(current, float) and bounds.low <= current <= bounds.high
                starts[key] = (
                    bounds.start
                    if bounds.start is not None
                    else (current if inside else bounds.from_unit(0.5, spec.digits))
                )
                # what the user has: the file's value (or the default), inside the bounds or not
                file_values[key] = current if isinstance(current, float) else starts[key]
    return starts, file_values
