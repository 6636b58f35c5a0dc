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
signals named, shaped and declared, ``needs`` / ``check_context``
answering in kind, and ``needs`` complete: each need an experiment can lack
(the estimator, the true state) either declared, or not needed: a short run
without it works. A failure says which property broke.

A controller is checked with a friction model for its feedforward (default:
ehcli's ``none``, whose estimate is zero) and with an estimator (default
``constant-acceleration``; ``"none"``: the measurements carry no estimate).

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
from ehcli.plugin.registry import contract_problem, discover, registered_plugins
from ehcli.plugin.smoke import (
    NOMINAL_DT,
    check_signal_shapes,
    nominal_inputs,
    one_line,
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


#: The estimator the checks run with unless told otherwise.
DEFAULT_ESTIMATOR = "constant-acceleration"


def _nominal_context(
    estimator: str = DEFAULT_ESTIMATOR, friction: str = "none", source: str = "simulation"
) -> ExperimentContext:
    """The experiment the checks imagine: the paper's rig at 1 kHz, simulated, with an estimator."""
    return ExperimentContext(
        sample_rate=1.0 / NOMINAL_DT,
        duration=_SAMPLES * NOMINAL_DT,
        source=source,
        plant=dict(PRESETS["alleyne2000"]),
        estimator=estimator,
        friction=friction,
    )


def _check_context_answer(plugin: Any, params: BaseModel, context: ExperimentContext) -> None:
    problems = plugin.check_context(params, context)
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


#: The needs an experiment may lack, and how such an experiment is said.
_REMOVABLE = {"estimator": '[estimator] model = "none"', "true_state": "a replay (no v_true)"}


def _check_needs_complete(
    plugin: type[Controller],
    params: BaseModel,
    friction: _Friction,
    estimator: str,
) -> None:
    """Each need an experiment can lack is declared, or the controller runs without it.

    A declared need: the experiment without it must be refused at validate (the
    config's own check, :func:`ehcli.config.plugin_tables.check_needs`). An
    undeclared one: one short case without it must run (finite commands), since
    validate lets such an experiment through; a raise or a NaN there means
    ``needs()`` leaves out what the controller reads.
    """
    from ehcli.config.plugin_tables import check_needs
    from ehcli.config.tables import PluginTable
    from ehcli.errors import UserError

    declared = plugin.needs(params)
    table = PluginTable(model=plugin.__name__)
    for need, without in _REMOVABLE.items():
        context = _nominal_context(
            estimator="none" if need == "estimator" else estimator,
            friction=friction.name,
            source="replay" if need == "true_state" else "simulation",
        )
        if need in declared:
            try:
                check_needs(table, plugin, params, context, "check")
            except UserError:
                continue
            _fail(plugin, f"needs() declares {need!r} but validate accepts {without}")
        plant, sequence = nominal_inputs(
            1,
            samples=20,
            estimator=estimator != "none" and need != "estimator",
            true_state=need != "true_state",
        )
        instance = friction.build(1)
        try:
            commands, _ = _run_controller(plugin, params, instance, 1, sequence, plant)
        except AssertionError:
            raise
        except Exception as exc:
            _fail(
                plugin,
                f"raised {one_line(exc)} with {without}, but needs() does not declare "
                f"{need!r}: validate would pass such an experiment and its run would fail; "
                f"declare it in needs(), e.g. {{{need!r}: the key that asks for it}}",
            )
        if not np.all(np.isfinite(commands)):
            _fail(
                plugin,
                f"non-finite command with {without}, but needs() does not declare {need!r}",
            )


class _Friction:
    """The friction model a controller is checked with: its class, parameters and name."""

    def __init__(
        self, cls: type[FrictionModel] | None, params: dict[str, Any] | None = None
    ) -> None:
        if cls is None:
            from ehcli.core_plugins import NoFriction

            cls = NoFriction
        self.cls = cls
        self.params = cls.Params.model_validate(params or {})
        self.name = _installed_name(cls, "friction") or cls.__name__

    def build(self, n: int) -> FrictionModel:
        return self.cls(stack_params([self.params] * n), n)


def _check_estimator(plugin: type[Controller], params: BaseModel, estimator: str) -> None:
    """A ValueError when the check is asked to run without an estimator the plugin needs."""
    needs = plugin.needs(params)
    if estimator == "none" and "estimator" in needs:
        raise ValueError(
            f"{plugin.__name__} needs the estimator (its key {needs['estimator']!r}); "
            'check it with an estimator, not "none"'
        )


def check_controller(
    plugin: type[Controller],
    params: dict[str, Any] | None = None,
    friction: type[FrictionModel] | None = None,
    *,
    friction_params: dict[str, Any] | None = None,
    estimator: str = DEFAULT_ESTIMATOR,
) -> None:
    """Assert that a controller class meets the Controller contract.

    Parameters
    ----------
    plugin : type
        The controller class (what its entry point names).
    params : dict, optional
        ``[controller]`` keys for the check (default: the Params defaults).
    friction : type, optional
        A FrictionModel class for feedforward (default: ehcli's ``none``,
        zero friction; ``load_plugin("friction", "karnopp-stribeck")`` for
        another).
    friction_params : dict, optional
        Its keys (default: its Params defaults).
    estimator : str
        The ``[estimator]`` model the checks imagine (``"none"``: the
        measurements carry no ``x_hat``, ``v_hat``, ``a_hat``, ``force_hat``).

    Raises
    ------
    AssertionError
        Saying which property broke.
    ValueError
        When ``estimator`` is ``"none"`` and the controller needs one.
    """
    model = _check_params(plugin, "controller", params or {})
    _check_needs(plugin, model)
    _check_estimator(plugin, model, estimator)
    fr = _Friction(friction, friction_params)
    _check_context_answer(plugin, model, _nominal_context(estimator, fr.name))
    _smoke(plugin, smoke_controller, model, 2)
    _check_needs_complete(plugin, model, fr, estimator)
    for n in (1, 7):
        plant, sequence = nominal_inputs(n, estimator=estimator != "none")
        first, signals = _run_controller(
            plugin, model, fr.build(n), n, copy.deepcopy(sequence), plant
        )
        if not np.all(np.isfinite(first)):
            _fail(plugin, f"non-finite command on nominal inputs (n = {n})")
        _check_declared_signals(plugin, signals)
        again, _ = _run_controller(plugin, model, fr.build(n), n, copy.deepcopy(sequence), plant)
        if not np.array_equal(first, again):
            _fail(plugin, "not deterministic: the same inputs gave other commands")
        if n > 1:
            for i in (0, n - 1):
                single_plant = PlantParams(plant.matrix[i : i + 1])
                alone, _ = _run_controller(
                    plugin, model, fr.build(1), 1, _split(sequence, i), single_plant
                )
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
    *,
    estimator: str = DEFAULT_ESTIMATOR,
    required: bool = True,
) -> bool:
    """Assert that a controller's compiled step gives the numbers its numpy ``step`` gives.

    Runs both on :func:`nominal_inputs` for two cases and compares the
    commands and every signal exactly (the compiled step must do the same
    arithmetic in the same order).

    Parameters
    ----------
    plugin : type
        The controller class.
    params : dict, optional
        ``[controller]`` keys (default: the Params defaults).
    friction : type, optional
        A FrictionModel class for feedforward (default: ehcli's ``none``). A
        compiled step calls its ``estimate_kernel``; a controller returns None
        from ``compiled()`` for a model without one.
    friction_params : dict, optional
        Its keys (default: its Params defaults).
    estimator : str
        The ``[estimator]`` model (``"none"``: no estimate in the inputs, the
        kernel's ``has_estimator`` input 0 and the estimates NaN).
    required : bool
        Whether ``compiled()`` returning None for these parameters fails the
        check (default) or only makes it return False.

    Returns
    -------
    bool
        True when the compiled step was checked; False when ``compiled()``
        returned None and ``required`` is False.
    """
    model = _check_params(plugin, "controller", params or {})
    _check_estimator(plugin, model, estimator)
    fr = _Friction(friction, friction_params)
    n = 2
    plant, sequence = nominal_inputs(n, estimator=estimator != "none")
    controller = plugin(stack_params([model] * n), plant, fr.build(n), n, NOMINAL_DT)
    step = controller.compiled()
    if step is None:
        if not required:
            return False
        _fail(plugin, f"compiled() returned None for these parameters and friction {fr.name!r}")
    compiled_u, compiled_signals = _run_compiled(step, copy.deepcopy(sequence), fr.build(n), n)
    numpy_u, numpy_signals = _run_controller(
        plugin, model, fr.build(n), n, copy.deepcopy(sequence), plant
    )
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
    return True


def check_friction_model(plugin: type[FrictionModel], params: dict[str, Any] | None = None) -> None:
    """Assert that a friction model class meets the FrictionModel contract.

    Checks the declarations (kernel compiled with the contract's signature,
    ``n_states``, ``STATES``), the Params, ``kernel_params``,
    ``initial_states``, ``stick_band`` and ``estimate`` for n = 1 and n = 7,
    and the kernel through the plant's compiled loop (finite force,
    determinism, batch equal to per-case runs). The model need not be
    installed: the loop runs it registered for the check when it is not.
    """
    params = params or {}
    model = _check_params(plugin, "friction", params)
    _check_context_answer(plugin, model, _nominal_context())
    for n in (1, 7):
        _smoke(plugin, smoke_friction_model, model, n)
    _check_estimate_kernel(plugin, model)
    name = _installed_name(plugin, "friction")
    if name is not None:
        _check_in_the_loop(plugin, name, params)
        return
    name = f"{plugin.__name__.lower()}-under-check"
    with registered_plugins({name: plugin}):
        _check_in_the_loop(plugin, name, params)


def _check_in_the_loop(plugin: type[FrictionModel], name: str, params: dict[str, Any]) -> None:
    """The kernel in the plant's loop: finite, deterministic, each case as if alone."""
    from ehcli.testing.friction_rig import run_rig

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


def _installed_name(plugin: type, kind: str) -> str | None:
    """The name the plugin is installed (or registered) under (``dist:name`` when another
    has it too), or None."""
    for info in discover(full=False):  # the classes: no smoke steps, no kernels compiled
        if info.kind == kind and info.cls is plugin:
            return info.qualified_name if info.conflicts else info.name
    return None
