"""Conformance checks for plugin authors, to run under pytest.

    from ehcli.testing import check_controller, check_friction_model

    def test_my_controller_conforms():
        check_controller(MyController)

    def test_my_friction_conforms():
        check_friction_model(MyFriction)

Each check first applies the contract checks the loader applies (a subclass
of the contract's base, ``api_version`` of this major, ``Params`` a pydantic
model, ``step`` overridden, a friction kernel compiled with the contract's
signature, ``n_states`` and ``STATES``, ``SIGNALS``), then builds the plugin
for batches of n = 1 and n = 7 cases and asserts what the runner relies on:
shapes, finite output on nominal inputs, determinism, unknown parameters
refused, the batched result equal to a per-case loop, inputs not mutated,
signals named, shaped and declared, and ``needs`` / ``check_context``
answering in kind. A failure says which property broke.

:func:`smoke_controller` and :func:`smoke_friction_model` are the one cheap
step the loader runs on every plugin as it is discovered.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

import numpy as np
from pydantic import BaseModel, ValidationError

from ehcli.plugin.contracts import (
    NEEDS,
    Controller,
    ExperimentContext,
    FrictionModel,
    Measurement,
    ReferenceSample,
    stack_params,
)
from ehcli.plugin.plant_params import PRESETS, PlantParams
from ehcli.plugin.registry import contract_problem
from ehcli.plugin.smoke import (
    NOMINAL_DT,
    check_signal_shapes,
    nominal_inputs,
    smoke_controller,
    smoke_friction_model,
)

__all__ = [
    "check_compiled_step",
    "check_controller",
    "check_friction_model",
    "nominal_inputs",
    "smoke_controller",
    "smoke_friction_model",
]

_SAMPLES = 200

#: What :func:`nominal_inputs` gives: one (t, measurement, reference) per sample.
_Inputs = Sequence[tuple[float, Measurement, ReferenceSample]]


def _fail(plugin: type, what: str) -> NoReturn:
    raise AssertionError(f"{plugin.__name__}: {what}")


def _check_params(plugin: Any, kind: str, params: dict[str, Any]) -> BaseModel:
    problem = contract_problem(kind, plugin)
    if problem:
        _fail(plugin, problem)
    try:
        plugin.Params.model_validate({**params, "no_such_key_ehcli_check": 1.0})
    except ValidationError:
        pass
    else:
        _fail(plugin, "Params accepts an unknown key; give it ehcli.api.PluginParams as base")
    try:
        return plugin.Params.model_validate(params)
    except ValidationError as exc:
        _fail(plugin, f"Params refuses the parameters given to the check: {exc}")


def _smoke(
    plugin: Any, smoke: Callable[[Any, BaseModel, int], None], params: BaseModel, n: int
) -> None:
    try:
        smoke(plugin, params, n)
    except AssertionError as exc:
        _fail(plugin, str(exc))


def _run_controller(
    plugin: type[Controller],
    params: BaseModel,
    friction: FrictionModel,
    n: int,
    sequence: _Inputs,
    plant: PlantParams,
) -> tuple[np.ndarray, list[dict[str, np.ndarray]]]:
    controller = plugin(stack_params([params] * n), plant, friction, n, NOMINAL_DT)
    commands, signals = [], []
    for t, meas, ref in sequence:
        before = (meas.x.copy(), meas.p_load.copy(), ref.F_d.copy())
        u = np.asarray(controller.step(t, meas, ref))
        if not (
            np.array_equal(before[0], meas.x)
            and np.array_equal(before[1], meas.p_load)
            and np.array_equal(before[2], ref.F_d)
        ):
            _fail(plugin, f"step() changed its inputs in place at t={t}")
        if u.shape != (n,):
            _fail(plugin, f"step() returned shape {u.shape} for n = {n}; expected ({n},)")
        out = controller.signals()
        try:
            check_signal_shapes(out, n)
        except AssertionError as exc:
            _fail(plugin, str(exc))
        commands.append(u.astype(float).copy())
        signals.append({k: np.array(v, dtype=float) for k, v in out.items()})
    return np.array(commands), signals


def _split(sequence: _Inputs, i: int) -> _Inputs:
    """Case i of a batched input sequence, as a batch of one."""

    def one(value: np.ndarray) -> np.ndarray:
        return np.array(value[i : i + 1])

    def maybe(value: np.ndarray | None) -> np.ndarray | None:
        return None if value is None else one(value)

    out = []
    for t, meas, ref in sequence:
        out.append(
            (
                t,
                Measurement(
                    t=t,
                    x=one(meas.x),
                    p_load=one(meas.p_load),
                    x_spool=one(meas.x_spool),
                    v_true=maybe(meas.v_true),
                    x_hat=maybe(meas.x_hat),
                    v_hat=maybe(meas.v_hat),
                    a_hat=maybe(meas.a_hat),
                    force_hat=maybe(meas.force_hat),
                ),
                ReferenceSample(F_d=one(ref.F_d), dF_d=one(ref.dF_d)),
            )
        )
    return out


def _nominal_context() -> ExperimentContext:
    """The experiment the checks imagine: the paper's rig at 1 kHz, simulated, with an estimator."""
    return ExperimentContext(
        sample_rate=1.0 / NOMINAL_DT,
        duration=_SAMPLES * NOMINAL_DT,
        source="simulation",
        plant=dict(PRESETS["alleyne2000"]),
        estimator="constant-acceleration",
        friction="none",
    )


def _check_context_answer(plugin: Any, params: BaseModel) -> None:
    problems = plugin.check_context(params, _nominal_context())
    if not isinstance(problems, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in problems.items()
    ):
        _fail(plugin, f"check_context() must return a dict of key -> message, not {problems!r}")


def _check_declared_signals(plugin: type[Controller], signals: list[dict[str, np.ndarray]]) -> None:
    returned = sorted({name for sample in signals for name in sample})
    declared = plugin.SIGNALS
    if not declared:
        if returned:
            warnings.warn(
                f"{plugin.__name__}: signals() returns {', '.join(returned)} but "
                "SIGNALS declares none: they are recorded without units",
                stacklevel=3,
            )
        return
    undeclared = [name for name in returned if name not in declared]
    if undeclared:
        _fail(
            plugin,
            f"signals() returns {', '.join(undeclared)}, not declared in SIGNALS "
            "(declare each with its ehcli.api.Signal(unit, group, label))",
        )


def _check_needs(plugin: type[Controller], params: BaseModel) -> None:
    needs = plugin.needs(params)
    if not isinstance(needs, dict):
        _fail(
            plugin,
            f"needs() must return a dict of need -> the Params key that asks for it, not {needs!r}",
        )
    unknown = sorted(set(needs) - set(NEEDS))
    if unknown:
        _fail(
            plugin, f"needs() returned {', '.join(map(repr, unknown))}; known: {', '.join(NEEDS)}"
        )
    for need, key in needs.items():
        if key not in plugin.Params.model_fields:
            _fail(
                plugin,
                f"needs() gives {key!r} as the key asking for {need!r}, not a key of "
                "Params (messages and run notes name it)",
            )


def check_controller(
    plugin: type[Controller],
    params: dict[str, Any] | None = None,
    friction: type[FrictionModel] | None = None,
) -> None:
    """Assert that a controller class meets the Controller contract.

    Parameters
    ----------
    plugin : type
        The controller class (what its entry point names).
    params : dict, optional
        ``[controller]`` keys for the check (default: the Params defaults).
    friction : type, optional
        A FrictionModel class for feedforward (default: a zero-friction
        stand-in, the contract's base).
    """
    model = _check_params(plugin, "controller", params or {})
    _check_needs(plugin, model)
    _check_context_answer(plugin, model)
    _smoke(plugin, smoke_controller, model, 2)
    friction_cls = friction or FrictionModel
    friction_params = friction_cls.Params()
    for n in (1, 7):
        plant, sequence = nominal_inputs(n)
        fr = friction_cls(stack_params([friction_params] * n), n)
        first, signals = _run_controller(plugin, model, fr, n, copy.deepcopy(sequence), plant)
        if not np.all(np.isfinite(first)):
            _fail(plugin, f"non-finite command on nominal inputs (n = {n})")
        _check_declared_signals(plugin, signals)
        again, _ = _run_controller(plugin, model, fr, n, copy.deepcopy(sequence), plant)
        if not np.array_equal(first, again):
            _fail(plugin, "not deterministic: the same inputs gave other commands")
        if n > 1:
            for i in (0, n - 1):
                single_plant = PlantParams(plant.matrix[i : i + 1])
                fr1 = friction_cls(stack_params([friction_params]), 1)
                alone, _ = _run_controller(plugin, model, fr1, 1, _split(sequence, i), single_plant)
                if not np.allclose(alone[:, 0], first[:, i], rtol=1e-12, atol=1e-15):
                    _fail(
                        plugin,
                        f"case {i} of a batch of {n} differs from the same case run "
                        "alone: the batch mixes cases",
                    )


def _run_compiled(
    step: Any, sequence: _Inputs, friction: FrictionModel, n: int
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The compiled step over the inputs, case by case: commands (samples, n), signals."""
    import ctypes

    from ehcli.plugin.compiled import CONTROLLER_INPUTS

    estimate = getattr(type(friction), "estimate_kernel", None)
    address = 0 if estimate is None else estimate.address
    fparams = np.ascontiguousarray(friction.kernel_params(), dtype=np.float64)
    params = np.ascontiguousarray(step.params, dtype=np.float64)
    state = np.ascontiguousarray(step.state, dtype=np.float64).copy()
    if state.shape[1] == 0:
        state = np.zeros((n, 1))
    out = np.zeros(step.outputs)
    commands = np.empty((len(sequence), n))
    signals = {name: np.empty((len(sequence), n)) for name, _ in step.signals}

    def pointer(array: np.ndarray) -> Any:
        return array.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    nan = float("nan")
    for k, (t, meas, ref) in enumerate(sequence):
        for i in range(n):

            def at(value: np.ndarray | None, i: int = i) -> float:
                return nan if value is None else float(value[i])

            values = {
                "x": at(meas.x),
                "p_load": at(meas.p_load),
                "x_spool": at(meas.x_spool),
                "x_hat": at(meas.x_hat),
                "v_hat": at(meas.v_hat),
                "a_hat": at(meas.a_hat),
                "force_hat": at(meas.force_hat),
                "has_estimator": 0.0 if meas.x_hat is None else 1.0,
                "v_true": at(meas.v_true),
                "F_d": at(ref.F_d),
                "dF_d": at(ref.dF_d),
            }
            inputs = np.array([values[name] for name in CONTROLLER_INPUTS])
            step.kernel.ctypes(
                t,
                pointer(inputs),
                pointer(params[i]),
                pointer(state[i]),
                pointer(out),
                address,
                pointer(fparams[i]),
            )
            commands[k, i] = out[0]
            for name, slot in step.signals:
                signals[name][k, i] = out[slot]
    return commands, signals


def check_compiled_step(
    plugin: type[Controller],
    params: dict[str, Any] | None = None,
    friction: type[FrictionModel] | None = None,
    friction_params: dict[str, Any] | None = None,
) -> None:
    """Assert that a controller's compiled step gives the numbers its numpy ``step`` gives.

    Runs both on :func:`nominal_inputs` for two cases and compares the
    commands and every signal exactly (the compiled step must do the same
    arithmetic in the same order). Fails when :meth:`Controller.compiled`
    returns None for these parameters.

    Parameters
    ----------
    plugin : type
        The controller class.
    params : dict, optional
        ``[controller]`` keys (default: the Params defaults).
    friction : type, optional
        A FrictionModel class for feedforward (default: a zero-friction stand-in).
    friction_params : dict, optional
        Its keys (default: its Params defaults).
    """
    model = _check_params(plugin, "controller", params or {})
    friction_cls = friction or FrictionModel
    fmodel = friction_cls.Params.model_validate(friction_params or {})
    n = 2
    plant, sequence = nominal_inputs(n)
    fr = friction_cls(stack_params([fmodel] * n), n)
    controller = plugin(stack_params([model] * n), plant, fr, n, NOMINAL_DT)
    step = controller.compiled()
    if step is None:
        _fail(plugin, "compiled() returned None for these parameters")
    compiled_u, compiled_signals = _run_compiled(step, copy.deepcopy(sequence), fr, n)
    numpy_u, numpy_signals = _run_controller(plugin, model, fr, n, copy.deepcopy(sequence), plant)
    if not np.array_equal(compiled_u, numpy_u, equal_nan=True):
        worst = np.nanmax(np.abs(compiled_u - numpy_u))
        _fail(plugin, f"the compiled step's command differs from step()'s (by up to {worst:.3g})")
    names = [name for name, _ in step.signals]
    if names != list(numpy_signals[0]):
        _fail(
            plugin,
            f"the compiled step's signals {names} are not signals()'s {list(numpy_signals[0])}",
        )
    for name in names:
        expected = np.array([row[name] for row in numpy_signals])
        if not np.array_equal(compiled_signals[name], expected, equal_nan=True):
            _fail(plugin, f"the compiled step's signal {name!r} differs from signals()'s")


def check_friction_model(plugin: type[FrictionModel], params: dict[str, Any] | None = None) -> None:
    """Assert that a friction model class meets the FrictionModel contract.

    Checks the declarations (kernel compiled with the contract's signature,
    ``n_states``, ``STATES``), the Params, ``kernel_params``,
    ``initial_states``, ``stick_band`` and ``estimate`` for n = 1 and n = 7,
    and the kernel through the plant's compiled loop (finite force,
    determinism, batch equal to per-case runs). The model must be installed
    (an ``ehcli.friction`` entry point).
    """
    from ehcli.testing.friction_rig import run_rig

    params = params or {}
    model = _check_params(plugin, "friction", params)
    _check_context_answer(plugin, model)
    for n in (1, 7):
        _smoke(plugin, smoke_friction_model, model, n)
    _check_estimate_kernel(plugin, model)
    name = _entry_point_name(plugin)
    forces = np.linspace(-400.0, 400.0, 7)
    batch = run_rig(name, params, forces, damper=200.0, duration=0.2)
    friction = batch.columns["friction"]
    if not np.all(np.isfinite(friction)):
        _fail(plugin, "the kernel gave a non-finite friction force in the plant's loop")
    again = run_rig(name, params, forces, damper=200.0, duration=0.2)
    if not np.array_equal(friction, again.columns["friction"]):
        _fail(plugin, "the kernel is not deterministic")
    for i in (0, 6):
        alone = run_rig(name, params, forces[i : i + 1], damper=200.0, duration=0.2)
        if not np.array_equal(alone.columns["friction"][:, 0], friction[:, i]):
            _fail(plugin, f"case {i} of a batch differs from the same case run alone")


def _check_estimate_kernel(plugin: type[FrictionModel], params: BaseModel) -> None:
    """The compiled ``estimate_kernel``, when there is one, equals ``estimate`` exactly."""
    kernel = getattr(plugin, "estimate_kernel", None)
    if kernel is None:
        return
    import ctypes

    model = plugin(stack_params([params]), 1)
    row = np.ascontiguousarray(model.kernel_params()[0], dtype=np.float64)
    pointer = row.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    speeds = np.concatenate([[0.0], np.geomspace(1e-7, 2.0, 60)])
    for v in np.concatenate([speeds, -speeds]):
        expected = float(np.asarray(model.estimate(np.array([v])))[0])
        got = kernel.ctypes(float(v), pointer)
        if not (got == expected or (np.isnan(got) and np.isnan(expected))):
            _fail(plugin, f"estimate_kernel({v:.3g}) = {got!r}, estimate() = {expected!r}")


def _entry_point_name(plugin: type) -> str:
    """The name the plugin is installed under (``dist:name`` when another has it too)."""
    from ehcli.plugin.registry import discover

    for info in discover():
        if info.kind == "friction" and info.cls is plugin:
            return info.qualified_name if info.conflicts else info.name
    raise AssertionError(
        f"{plugin.__name__}: not installed as an ehcli.friction entry point "
        "(pip install your package, then check `ehcli plugins`)"
    )
