"""A tuning problem: the experiment, its ``[tune]`` table, and the cases of a generation.

Every candidate runs in every scenario with ``replicates`` noise seeds. The
replicates are common random numbers: replicate r of every candidate draws
the sensor noise of case r of the experiment (``Case.stream = r``), so two
candidates differ by their gains only, and ``ehcli run best.toml --set
sweep.repeat=R`` reproduces the tuned objective of a one-scenario tuning.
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

from pydantic import BaseModel, ValidationError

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

__all__ = ["OBJECTIVE_UNITS", "TuneProblem", "load_problem"]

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
        Initial value of each key (the file's value when inside the bounds).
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

    @property
    def name(self) -> str:
        """The tuning's name: ``[tune] name``, else ``<experiment name>-tune``."""
        return self.spec.name or f"{self.config.experiment.name}-tune"

    @property
    def identity(self) -> str:
        """SHA-256 of the experiment and the table as tuned: a resume must match it."""
        canonical = json.dumps(
            {"experiment": self.raw, "tune": self.spec.model_dump()}, sort_keys=True, default=str
        )
        return hashlib.sha256(canonical.encode()).hexdigest()

    def cases(
        self, candidates: list[dict[str, float]], first_index: int, label: str
    ) -> tuple[list[Case], dict[int, str]]:
        """The cases of a generation, candidate-major, then scenario, then replicate.

        Returns
        -------
        cases : list of Case
            For the candidates that validate.
        invalid : dict
            Candidate number -> the reason it did not validate.
        """
        cases: list[Case] = []
        invalid: dict[int, str] = {}
        spec = self.spec
        index = first_index
        for c, values in enumerate(candidates):
            built: list[Case] = []
            try:
                for s in range(len(spec.scenarios)):
                    assignment = {**spec.scenario_overrides(s), **values}
                    for r in range(spec.replicates):
                        built.append(
                            build_case(
                                self.base,
                                index + len(built),
                                assignment,
                                f"{label} candidate {c}",
                                self.duration,
                                {},
                                stream=r,
                            )
                        )
            except UserError as exc:
                invalid[c] = str(exc)
                built = []
            cases.extend(built)
            index += len(spec.scenarios) * spec.replicates
        return cases, invalid


def _validated_value(case: Case, key: str) -> Any:
    """The value ``key`` has in a validated case (plugin keys from its ``Params``)."""
    table, *rest = key.split(".")
    node: Any = {"controller": case.controller_params, "friction": case.friction_params}.get(
        table, getattr(case.config, table, None)
    )
    for part in rest:
        if isinstance(node, BaseModel):
            node = getattr(node, part, None)
        elif isinstance(node, dict):
            node = node.get(part)
        else:
            return None
    return node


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
    )
    problem.starts = _check_keys(problem)
    return problem


def _check_keys(problem: TuneProblem) -> dict[str, float]:
    """Every key, at both bounds in every scenario, must validate as a float setting."""
    spec, where = problem.spec, problem.tune_path
    starts = {}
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
            current = _validated_value(plain, key)
            for value in (bounds.low, bounds.high):
                case = build_case(
                    problem.base,
                    0,
                    {**scenario, key: value},
                    f'{where}: [tune] keys."{key}" = {value!r}',
                    problem.duration,
                )
                got = _validated_value(case, key)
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
    return starts
