"""The experiment file: parse, apply overrides, validate, expand the sweep.

Every table and key is validated by pydantic in strict mode (a TOML value
keeps its type; an integer is taken for a float); any unknown key, wrong
type or out-of-range value becomes a :class:`~ehcli.errors.UserError` whose
single line names the file, the table and the key. Plugin tables
(``[controller]``, ``[friction]``) are validated by the plugin's own
``Params``. The cases of a sweep are built when asked for
(:class:`CaseSequence`): a sweep of up to :data:`VALIDATE_EVERY_CASE` cases
is validated case by case at load, a larger one by its probes (every value
of every axis, each draw's extremes).
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

from pydantic import BaseModel, ValidationError

from ehcli.config.limits import check_values
from ehcli.config.messages import describe
from ehcli.config.overrides import apply_overrides, blame_override, read_toml, set_dotted
from ehcli.config.plugin_tables import (
    check_needs,
    check_plugin_context,
    plugin_params,
    selects_subtable,
)
from ehcli.config.recording import Recording, read_recording, require_command
from ehcli.config.sweeps import SweepTable
from ehcli.config.tables import ExperimentFile, PlantTable
from ehcli.errors import UserError
from ehcli.plugin.contracts import Controller, ExperimentContext, FrictionModel
from ehcli.plugin.plant_params import PLANT_PARAMETERS, PRESETS

__all__ = [
    "VALIDATE_EVERY_CASE",
    "Case",
    "CaseSequence",
    "Experiment",
    "build_case",
    "experiment_context",
    "load_experiment",
    "resolved_plant",
    "validate_base",
]


@dataclass
class Case:
    """One case of an experiment: its validated configuration and plugin parameters."""

    index: int
    values: dict[str, Any]  # dotted key -> value, for every swept or overridden key
    config: ExperimentFile
    controller_cls: type[Controller]
    controller_params: BaseModel
    friction_cls: type[FrictionModel]
    friction_params: BaseModel
    #: Key of the case's random streams (default: its index). Cases that share it
    #: see the same sensor noise: ``ehcli tune`` gives every candidate the same
    #: replicates (common random numbers), so candidates differ by their gains only.
    stream: int | None = None

    @property
    def stream_key(self) -> int:
        """The key its random streams are drawn from."""
        return self.index if self.stream is None else self.stream

    def value(self, key: str) -> Any:
        """The value dotted ``key`` has in this validated case (None: no such setting).

        A plugin's key is read from its validated ``Params``, whether written in
        its table or in its model's subtable, in either spelling:
        ``controller.K3``, ``controller.alleyne-c2.K3`` and
        ``friction."my-dist:dahl".Fc`` (when that is the case's model).
        """
        table, *rest = _key_parts(key, key)
        node: Any = getattr(self.config, table, None)
        if table in ("controller", "friction") and rest and rest != ["model"]:
            prefer = self.config.plugins.prefer
            if len(rest) == 2 and selects_subtable(table, node.model, rest[0], prefer):
                rest = rest[1:]
            node = self.controller_params if table == "controller" else self.friction_params
        for part in rest:
            node = node.get(part) if isinstance(node, dict) else getattr(node, part, None)
        return node


#: Up to this many cases, loading an experiment validates (and keeps) every case.
VALIDATE_EVERY_CASE = 10_000


class CaseSequence(Sequence[Case]):
    """An experiment's cases, each built and validated when first asked for.

    Case ``i`` is the same whenever it is built (its sweep point is a
    function of ``i``, :meth:`~ehcli.config.sweeps.SweepTable.point`). A case
    is kept while anything else holds it (a weak cache), so a batch being
    planned or run is not built twice and a finished one is freed.
    """

    def __init__(
        self,
        base: dict[str, Any],
        sweep: SweepTable,
        where: str,
        duration: float,
        override_values: dict[str, Any],
    ) -> None:
        self._base = base
        self._sweep = sweep
        self._where = where
        self._duration = duration
        self._overrides = override_values
        self._count = sweep.count()
        self._cache: weakref.WeakValueDictionary[int, Case] = weakref.WeakValueDictionary()
        self._kept: list[Case] = []  # strong references, for small sweeps

    def __len__(self) -> int:
        return self._count

    @overload
    def __getitem__(self, index: int) -> Case: ...

    @overload
    def __getitem__(self, index: slice) -> list[Case]: ...

    def __getitem__(self, index: int | slice) -> Case | list[Case]:
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(self._count))]
        if index < 0:
            index += self._count
        if not 0 <= index < self._count:
            raise IndexError(f"case {index} of {self._count}")
        case = self._cache.get(index)
        if case is None:
            case = self._build(index)
            self._cache[index] = case
        return case

    def __iter__(self) -> Iterator[Case]:
        for index in range(self._count):
            yield self[index]

    @property
    def kept(self) -> bool:
        """Whether every case is built and held (a small sweep): a pass over them is free."""
        return len(self._kept) == self._count

    def keep_all(self) -> None:
        """Build every case now and hold them (what loading a small sweep does)."""
        self._kept = list(self)

    def _build(self, index: int) -> Case:
        assignment, replicate = self._sweep.point(index)
        label = (
            self._where
            if not assignment
            else (
                f"{self._where}: case {index} ("
                + ", ".join(f"{k}={v!r}" for k, v in assignment.items())
                + ")"
            )
        )
        replicate_column = {"sweep.replicate": replicate} if self._sweep.repeat > 1 else {}
        return build_case(
            self._base,
            index,
            assignment,
            label,
            self._duration,
            {**self._overrides, **assignment, **replicate_column},
        )


@dataclass
class Experiment:
    """A loaded experiment file, with its overrides applied; its cases built on demand."""

    path: Path
    raw: dict[str, Any]  # the file as run (overrides applied)
    config: ExperimentFile  # the file without its sweep
    cases: Sequence[Case] = field(default_factory=list)
    varied_keys: list[str] = field(default_factory=list)
    recording: Recording | None = None  # the recording, when source = "replay" or "driven"


#: The lumped constants proportional to the effective bulk modulus (docs/model.md section 1).
BULK_MODULUS_CONSTANTS = ("a", "lam", "c_pos", "c_neg")


def resolved_plant(plant: PlantTable) -> dict[str, float]:
    """The preset's parameters with the table's overrides, by docs/model.md name.

    ``beta_scale`` multiplies the constants that lump the bulk modulus,
    a = 4 A βe / Vt, λ = 4 Ctm βe / Vt, c = 4 Cd w βe / (Vt sqrt(ρ)), after the
    overrides: one key for "βe 20 % low" (entrained air, a warm oil).
    """
    values = dict(PRESETS[plant.preset])
    for name in PLANT_PARAMETERS:
        override = getattr(plant, name)
        if override is not None:
            values[name] = float(override)
    for name in BULK_MODULUS_CONSTANTS:
        values[name] *= plant.beta_scale
    return values


def _validate(raw: dict[str, Any], where: str) -> ExperimentFile:
    try:
        # strict at the call too: it reaches the tables defined outside config ([reference])
        return ExperimentFile.model_validate(raw, strict=True)
    except ValidationError as exc:
        raise UserError(f"{where}: {describe(exc, ExperimentFile)}") from None


def validate_base(
    raw: dict[str, Any], path: Path
) -> tuple[ExperimentFile, dict[str, Any], Recording | None, float]:
    """Validate an experiment as parsed; read its recording for a replay.

    Returns
    -------
    config : ExperimentFile
        The whole file, validated.
    base : dict
        ``raw`` without ``[sweep]`` and ``[tune]``: what every case starts from.
    recording : Recording or None
    duration : float
        Of every case [s].
    """
    where = str(path)
    check_values(raw, where, magnitude=False)  # before anything walks it: nesting, NaN, inf
    base = copy.deepcopy(raw)
    base.pop("sweep", None)
    base.pop("tune", None)
    config = _validate(raw, where)
    base_config = _validate(base, where)
    check_values(raw, where)  # keys without a bound of their own (a plugin's) get the floor
    recording = None
    if config.experiment.source in ("replay", "driven"):
        assert config.replay is not None  # ExperimentFile's check: a replay has its table
        recording = read_recording(
            config.replay,
            path.resolve().parent,
            config.experiment.sample_rate,
            config.experiment.duration,
        )
        if config.experiment.source == "driven":
            require_command(recording, config.replay)
    duration = recording.duration if recording is not None else config.experiment.duration
    assert duration is not None  # ExperimentFile's check: a simulation has a duration
    # the file's own values, before a sweep replaces any: a wrong one is an error even then
    _plugins(base_config, duration, where)
    return config, base, recording, duration


def experiment_context(config: ExperimentFile, duration: float) -> ExperimentContext:
    """What a plugin may check its parameters against (see ``check_context``)."""
    return ExperimentContext(
        sample_rate=config.experiment.sample_rate,
        duration=duration,
        source=config.experiment.source,
        plant=resolved_plant(config.plant),
        estimator=config.estimator.model,
        friction=config.friction.model,
    )


def _plugins(
    config: ExperimentFile, duration: float, where: str
) -> tuple[type[Controller], BaseModel, type[FrictionModel], BaseModel]:
    """Both plugins' classes and parameters, checked against the experiment."""
    context = experiment_context(config, duration)
    _check_estimator_context(config, context, where)
    prefer = config.plugins.prefer
    controller_cls, controller_params = plugin_params(
        "controller", config.controller, where, prefer
    )
    friction_cls, friction_params = plugin_params("friction", config.friction, where, prefer)
    check_plugin_context(
        "controller", config.controller, controller_cls, controller_params, context, where, prefer
    )
    check_plugin_context(
        "friction", config.friction, friction_cls, friction_params, context, where, prefer
    )
    check_needs(config.controller, controller_cls, controller_params, context, where, prefer)
    return controller_cls, controller_params, friction_cls, friction_params


def _check_estimator_context(
    config: ExperimentFile, context: ExperimentContext, where: str
) -> None:
    estimator = config.estimator
    if estimator.model == "butterworth" and estimator.cutoff >= context.nyquist:
        raise UserError(
            f"{where}: [estimator] cutoff: must be below the Nyquist frequency, "
            f"{context.nyquist:g} Hz at sample_rate {context.sample_rate:g} Hz "
            f"(got {estimator.cutoff!r})"
        )
    if estimator.model == "hydraulic":
        _check_hydraulic_estimator(config, where)


def _check_hydraulic_estimator(config: ExperimentFile, where: str) -> None:
    """What the hydraulic estimator reads must be there (docs/model.md section 6)."""
    model = '[estimator] model = "hydraulic"'
    if config.estimator.smooth:
        raise UserError(
            f"{where}: [estimator] smooth: not available with {model} (the smoother is the "
            "kinematic filters'); set smooth = false or choose constant-acceleration"
        )
    replay = config.replay
    if replay is None:
        return
    pressure = replay.p_load is not None or replay.p1 is not None
    needs = (
        ("position", replay.position is not None, "the position"),
        ("p_load", pressure, "the load pressure (p_load, or p1 and p2)"),
        ("u", replay.u is not None, "the recorded valve command, which drives its model"),
    )
    for key, mapped, what in needs:
        if not mapped:
            raise UserError(
                f"{where}: [replay] {key}: not mapped, and {model} reads {what}; map it or "
                "choose another estimator"
            )


def _copy_tables(value: Any) -> Any:
    """A copy of parsed TOML: its tables and arrays new, its values (immutable) shared.

    ``copy.deepcopy`` does the same for TOML's types at several times the cost
    (its memo and dispatch): half of building a case, once per case of a sweep.
    """
    if isinstance(value, dict):
        return {key: _copy_tables(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_copy_tables(item) for item in value]
    return value


def build_case(
    base: dict[str, Any],
    index: int,
    assignment: dict[str, Any],
    label: str,
    duration: float,
    values: dict[str, Any] | None = None,
    stream: int | None = None,
) -> Case:
    """One validated case: ``base`` (an experiment without its sweep) with ``assignment`` set.

    Parameters
    ----------
    base : dict
        The experiment file as parsed, without ``[sweep]`` and ``[tune]``.
    index : int
        The case's id in its run.
    assignment : dict
        Dotted key -> value, set on a copy of ``base`` before validation.
    label : str
        Names the case in error messages (the file, and the assignment).
    duration : float
        The run's duration [s] (a replay's is its recording's).
    values : dict, optional
        What the case records as its varied keys (default: ``assignment``).
    stream : int, optional
        Key of its random streams (default: ``index``).

    Raises
    ------
    UserError
        When the case does not validate.
    """
    case_raw = _copy_tables(base)
    for key, value in assignment.items():
        set_dotted(case_raw, key, value, f"{label}: [sweep] grid")
    case_config = _validate(case_raw, label)
    if case_config.metrics.start >= duration:
        raise UserError(
            f"{label}: [metrics] start: must be below the duration, {duration:g} s "
            f"(got {case_config.metrics.start!r})"
        )
    controller_cls, controller_params, friction_cls, friction_params = _plugins(
        case_config, duration, label
    )
    return Case(
        index,
        dict(assignment) if values is None else values,
        case_config,
        controller_cls,
        controller_params,
        friction_cls,
        friction_params,
        stream,
    )


def _key_parts(key: str, where: str) -> list[str]:
    """The tables and key of a dotted key, as :func:`set_dotted` reads it (quotes too)."""
    probe: dict[str, Any] = {}
    set_dotted(probe, key, None, where)
    parts, node = [], probe
    while isinstance(node, dict) and node:
        ((name, node),) = node.items()
        parts.append(name)
    return parts


def _check_model_keys(config: ExperimentFile, keys: list[str], where: str) -> None:
    """A swept or set ``kind.<model>.key`` must be for a model that some case selects.

    ``<model>`` may be ``dist:name`` (``friction."my-dist:dahl".Fc``), and is the
    selected model's in either spelling (:func:`selects_subtable`).
    """
    prefer = config.plugins.prefer
    for kind in ("controller", "friction"):
        table = getattr(config, kind)
        models = [table.model]
        for source in (config.sweep.grid, config.sweep.zip):
            models += [str(m) for m in source.get(f"{kind}.model", []) if str(m) not in models]
        for key in keys:
            parts = _key_parts(key, where)
            if len(parts) != 3 or parts[0] != kind:
                continue
            if not any(selects_subtable(kind, model, parts[1], prefer) for model in models):
                runs = (
                    f"[{kind}] model is {table.model!r}"
                    if len(models) == 1
                    else f"the cases run {', '.join(map(repr, models))}"
                )
                raise UserError(
                    f"{where}: {key}: sets a key of {kind} {parts[1]!r}, which no "
                    f"case selects ({runs}); every case would run the same"
                )


def load_experiment(path: str | Path, overrides: Sequence[str] = ()) -> Experiment:
    """Load, override, validate and expand an experiment file.

    Parameters
    ----------
    path : str or Path
        The experiment file (TOML).
    overrides : sequence of str
        ``dotted.key=value`` strings, applied in order before validation.

    Returns
    -------
    Experiment
        With one :class:`Case` per point of the sweep (a :class:`CaseSequence`);
        every case validated when there are at most :data:`VALIDATE_EVERY_CASE`,
        the sweep's probes otherwise.

    Raises
    ------
    UserError
        For any problem with the file, an override or a case.
    """
    path = Path(path)
    raw = read_toml(path)
    try:
        return _load(path, raw, overrides)
    except UserError as exc:  # a value a --set gave: that --set's error, not the file's
        raise blame_override(exc, str(path), overrides) from None


def _load(path: Path, raw: dict[str, Any], overrides: Sequence[str]) -> Experiment:
    """:func:`load_experiment` once the file is read."""
    override_values = apply_overrides(raw, overrides, str(path))
    config, base, recording, duration = validate_base(raw, path)
    where = str(path)
    sweep = config.sweep
    keys = (
        list(sweep.grid)
        + list(sweep.zip)
        + (list(sweep.random.distributions()) if sweep.random else [])
    )
    repeat = sweep.repeat
    experiment = Experiment(
        path,
        raw,
        config,
        recording=recording,
        varied_keys=list(override_values)
        + [k for k in keys if k not in override_values]
        + (["sweep.replicate"] if repeat > 1 else []),
    )
    _check_model_keys(config, keys + list(override_values), where)
    cases = CaseSequence(base, sweep, where, duration, override_values)
    if len(cases) <= VALIDATE_EVERY_CASE:
        cases.keep_all()
    else:
        for index in sweep.probes():
            cases[index]  # validates it; a larger sweep is checked by its probes
    experiment.cases = cases
    return experiment
