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

import numpy as np
from pydantic import ValidationError

from ehcli.plugin.contracts import (
    NEEDS,
    ExperimentContext,
    FrictionModel,
    Measurement,
    PluginParams,
    ReferenceSample,
    stack_params,
)
from ehcli.plugin.plant_params import PRESETS, PlantParams, equilibrium_state

__all__ = ["check_controller", "check_friction_model", "nominal_inputs", "smoke_controller",
           "smoke_friction_model"]

_SAMPLES = 200
_DT = 1e-3


def _fail(plugin, what: str):
    raise AssertionError(f"{plugin.__name__}: {what}")


def _check_params(plugin, kind: str, params: dict):
    from ehcli.plugin.registry import contract_problem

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


def nominal_inputs(n: int, samples: int = _SAMPLES, seed: int = 0):
    """A plausible measurement and reference sequence for n cases (the paper's rig at 1000 N).

    Returns a list of (t, Measurement, ReferenceSample), the cases differing
    slightly so that a plugin mixing cases up shows it.
    """
    rng = np.random.default_rng(seed)
    plant = PlantParams.from_cases([PRESETS["alleyne2000"]] * n)
    state = equilibrium_state(plant, np.full(n, 1000.0))
    offsets = np.linspace(0.0, 1.0, n)
    sequence = []
    for k in range(samples):
        t = k * _DT
        wobble = np.sin(2 * np.pi * 5.0 * t + offsets)
        x = state[:, 0] + 1e-4 * wobble + 1e-7 * rng.standard_normal(n)
        v = 1e-4 * 2 * np.pi * 5.0 * np.cos(2 * np.pi * 5.0 * t + offsets)
        meas = Measurement(t=t, x=x, p_load=state[:, 2] * (1 + 0.01 * wobble),
                           x_spool=state[:, 3] + 1e-6 * wobble, v_true=v,
                           x_hat=x, v_hat=v, a_hat=-(2 * np.pi * 5.0) ** 2 * (x - state[:, 0]),
                           force_hat=1000.0 + 10.0 * wobble)
        ref = ReferenceSample(F_d=np.full(n, 1000.0) + 50.0 * np.sin(2 * np.pi * t),
                              dF_d=np.full(n, 50.0 * 2 * np.pi) * np.cos(2 * np.pi * t))
        sequence.append((t, meas, ref))
    return plant, sequence


def _floats(value, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise AssertionError(f"{what} returned {type(value).__name__}, not an array of "
                             "floats") from None


def _check_signals(out, n: int) -> None:
    if not isinstance(out, dict) or not all(isinstance(k, str) and k.isidentifier()
                                            for k in out):
        raise AssertionError("signals() must return a dict keyed by identifier-like names")
    for name, value in out.items():
        if np.shape(value) != (n,):
            raise AssertionError(f"signal {name!r} has shape {np.shape(value)}; expected ({n},)")


def _null_friction(n: int) -> FrictionModel:
    """A zero-friction model for a controller's smoke step (the contract's base)."""
    return FrictionModel(stack_params([PluginParams()] * n), n)


def smoke_controller(plugin, params, n: int = 2) -> None:
    """Build a controller for ``n`` cases and step it once on nominal inputs.

    What the loader runs on every controller as it is discovered: the command
    must be a float array of shape ``(n,)``, finite, and ``signals()`` a dict
    of arrays of shape ``(n,)``. Raises AssertionError saying what is wrong.

    Parameters
    ----------
    plugin : type
        The controller class.
    params : pydantic.BaseModel
        One validated ``Params`` (used for every case).
    n : int
        Number of cases.
    """
    plant, sequence = nominal_inputs(n, samples=1)
    controller = plugin(stack_params([params] * n), plant, _null_friction(n), n, _DT)
    t, meas, ref = sequence[0]
    u = _floats(controller.step(t, meas, ref), "step()")
    if u.shape != (n,):
        raise AssertionError(f"step() returned shape {u.shape} for n = {n}; expected ({n},)")
    if not np.all(np.isfinite(u)):
        raise AssertionError("step() returned a non-finite command on nominal inputs")
    _check_signals(controller.signals(), n)


def smoke_friction_model(plugin, params, n: int = 2) -> None:
    """Build a friction model for ``n`` cases and ask it once for what the plant reads.

    What the loader runs on every friction model as it is discovered:
    ``kernel_params()`` of shape ``(n, q)`` and finite, ``initial_states()``
    of shape ``(n, n_states)``, ``stick_band()`` of shape ``(n,)``, and
    ``estimate(v)`` of shape ``(n,)``, finite, ``v`` left unchanged. The
    kernel itself is not called (:func:`check_friction_model` runs it in the
    plant's loop). Raises AssertionError saying what is wrong.
    """
    instance = plugin(stack_params([params] * n), n)
    kp = _floats(instance.kernel_params(), "kernel_params()")
    if kp.ndim != 2 or kp.shape[0] != n:
        raise AssertionError(f"kernel_params() has shape {kp.shape}; expected ({n}, q)")
    if not np.all(np.isfinite(kp)):
        raise AssertionError("kernel_params() is not finite")
    z0 = _floats(instance.initial_states(), "initial_states()")
    if z0.shape != (n, plugin.n_states):
        raise AssertionError(f"initial_states() has shape {z0.shape}; expected ({n}, "
                             f"{plugin.n_states})")
    if not np.all(np.isfinite(z0)):
        raise AssertionError("initial_states() is not finite")
    band = _floats(instance.stick_band(), "stick_band()")
    if band.shape != (n,) or not np.all(np.isfinite(band)):
        raise AssertionError(f"stick_band() must be {n} finite speeds, shape ({n},); got shape "
                             f"{band.shape}")
    v = np.linspace(-0.2, 0.2, n)
    v_before = v.copy()
    estimate = _floats(instance.estimate(v), "estimate(v)")
    if estimate.shape != (n,) or not np.all(np.isfinite(estimate)):
        raise AssertionError(f"estimate(v) must return {n} finite forces, shape ({n},); got "
                             f"shape {estimate.shape}")
    if not np.array_equal(v, v_before):
        raise AssertionError("estimate(v) changed its input in place")


def _smoke(plugin, smoke, params, n: int) -> None:
    try:
        smoke(plugin, params, n)
    except AssertionError as exc:
        _fail(plugin, str(exc))


def _run_controller(plugin, params, friction, n, sequence, plant):
    controller = plugin(stack_params([params] * n), plant, friction, n, _DT)
    commands, signals = [], []
    for t, meas, ref in sequence:
        before = (meas.x.copy(), meas.p_load.copy(), ref.F_d.copy())
        u = np.asarray(controller.step(t, meas, ref))
        if not (np.array_equal(before[0], meas.x) and np.array_equal(before[1], meas.p_load)
                and np.array_equal(before[2], ref.F_d)):
            _fail(plugin, f"step() changed its inputs in place at t={t}")
        if u.shape != (n,):
            _fail(plugin, f"step() returned shape {u.shape} for n = {n}; expected ({n},)")
        out = controller.signals()
        try:
            _check_signals(out, n)
        except AssertionError as exc:
            _fail(plugin, str(exc))
        commands.append(u.astype(float).copy())
        signals.append({k: np.array(v, dtype=float) for k, v in out.items()})
    return np.array(commands), signals


def _split(sequence, i):
    """Case i of a batched input sequence, as a batch of one."""
    def one(value):
        return None if value is None else np.array(value[i:i + 1])

    out = []
    for t, meas, ref in sequence:
        out.append((t, Measurement(t=t, x=one(meas.x), p_load=one(meas.p_load),
                                   x_spool=one(meas.x_spool), v_true=one(meas.v_true),
                                   x_hat=one(meas.x_hat), v_hat=one(meas.v_hat),
                                   a_hat=one(meas.a_hat), force_hat=one(meas.force_hat)),
                    ReferenceSample(F_d=one(ref.F_d), dF_d=one(ref.dF_d))))
    return out


def _nominal_context() -> ExperimentContext:
    """The experiment the checks imagine: the paper's rig at 1 kHz, simulated, with an estimator."""
    return ExperimentContext(sample_rate=1.0 / _DT, duration=_SAMPLES * _DT, source="simulation",
                             plant=dict(PRESETS["alleyne2000"]),
                             estimator="constant-acceleration", friction="none")


def _check_context_answer(plugin, params) -> None:
    problems = plugin.check_context(params, _nominal_context())
    if not isinstance(problems, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                 for k, v in problems.items()):
        _fail(plugin, f"check_context() must return a dict of key -> message, not {problems!r}")


def _check_declared_signals(plugin, signals: list[dict]) -> None:
    returned = sorted({name for sample in signals for name in sample})
    declared = plugin.SIGNALS
    if not declared:
        if returned:
            warnings.warn(f"{plugin.__name__}: signals() returns {', '.join(returned)} but "
                          "SIGNALS declares none: they are recorded without units",
                          stacklevel=3)
        return
    undeclared = [name for name in returned if name not in declared]
    if undeclared:
        _fail(plugin, f"signals() returns {', '.join(undeclared)}, not declared in SIGNALS "
                      "(declare each with its ehcli.api.Signal(unit, group, label))")


def check_controller(plugin, params: dict | None = None, friction=None) -> None:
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
    params = _check_params(plugin, "controller", params or {})
    needs = plugin.needs(params)
    try:
        unknown = sorted(set(needs) - set(NEEDS))
    except TypeError:
        _fail(plugin, f"needs() must return a set of names, not {needs!r}")
    if unknown:
        _fail(plugin, f"needs() returned {', '.join(map(repr, unknown))}; known: "
                      f"{', '.join(NEEDS)}")
    _check_context_answer(plugin, params)
    _smoke(plugin, smoke_controller, params, 2)
    friction_cls = friction or FrictionModel
    friction_params = friction_cls.Params()
    for n in (1, 7):
        plant, sequence = nominal_inputs(n)
        fr = friction_cls(stack_params([friction_params] * n), n)
        first, signals = _run_controller(plugin, params, fr, n, copy.deepcopy(sequence), plant)
        if not np.all(np.isfinite(first)):
            _fail(plugin, f"non-finite command on nominal inputs (n = {n})")
        _check_declared_signals(plugin, signals)
        again, _ = _run_controller(plugin, params, fr, n, copy.deepcopy(sequence), plant)
        if not np.array_equal(first, again):
            _fail(plugin, "not deterministic: the same inputs gave other commands")
        if n > 1:
            for i in (0, n - 1):
                single_plant = PlantParams(plant.matrix[i:i + 1])
                fr1 = friction_cls(stack_params([friction_params]), 1)
                alone, _ = _run_controller(plugin, params, fr1, 1, _split(sequence, i),
                                           single_plant)
                if not np.allclose(alone[:, 0], first[:, i], rtol=1e-12, atol=1e-15):
                    _fail(plugin, f"case {i} of a batch of {n} differs from the same case run "
                                  "alone: the batch mixes cases")


def check_friction_model(plugin, params: dict | None = None) -> None:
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
        alone = run_rig(name, params, forces[i:i + 1], damper=200.0, duration=0.2)
        if not np.array_equal(alone.columns["friction"][:, 0], friction[:, i]):
            _fail(plugin, f"case {i} of a batch differs from the same case run alone")


def _entry_point_name(plugin) -> str:
    """The name the plugin is installed under (``dist:name`` when another has it too)."""
    from ehcli.plugin.registry import discover

    for info in discover():
        if info.kind == "friction" and info.cls is plugin:
            return info.qualified_name if info.conflicts else info.name
    raise AssertionError(f"{plugin.__name__}: not installed as an ehcli.friction entry point "
                         "(pip install your package, then check `ehcli plugins`)")
