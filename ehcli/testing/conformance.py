"""Conformance checks for plugin authors, to run under pytest.

    from ehcli.testing import check_controller, check_friction_model

    def test_my_controller_conforms():
        check_controller(MyController)

    def test_my_friction_conforms():
        check_friction_model(MyFriction)

Each check builds the plugin for batches of n = 1 and n = 7 cases and
asserts what the runner relies on: shapes, finite output on nominal inputs,
determinism, unknown parameters refused, the batched result equal to a
per-case loop, inputs not mutated, signals named and shaped right, and the
declared plugin API version. A failure says which property broke.
"""

from __future__ import annotations

import copy

import numpy as np
from pydantic import ValidationError

from ehcli import API_VERSION
from ehcli.plugin.contracts import Measurement, ReferenceSample, stack_params
from ehcli.plugin.plant_params import PRESETS, PlantParams, equilibrium_state

__all__ = ["check_controller", "check_friction_model", "nominal_inputs"]

_SAMPLES = 200
_DT = 1e-3


def _fail(plugin, what: str):
    raise AssertionError(f"{plugin.__name__}: {what}")


def _check_params(plugin, params: dict):
    if str(getattr(plugin, "api_version", "")).split(".")[0] != API_VERSION.split(".")[0]:
        _fail(plugin, f"declares api_version {getattr(plugin, 'api_version', None)!r}; this ehcli "
                      f"has {API_VERSION}")
    try:
        plugin.Params.model_validate({**params, "no_such_key_ehcli_check": 1.0})
    except ValidationError:
        pass
    else:
        _fail(plugin, "Params accepts an unknown key; give it ehcli.contracts.PluginParams as base")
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
        if not isinstance(out, dict) or not all(isinstance(k, str) and k.isidentifier()
                                                for k in out):
            _fail(plugin, "signals() must return a dict keyed by identifier-like names")
        for name, value in out.items():
            if np.shape(value) != (n,):
                _fail(plugin, f"signal {name!r} has shape {np.shape(value)}; expected ({n},)")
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


def check_controller(plugin, params: dict | None = None, friction=None) -> None:
    """Assert that a controller class meets the Controller contract.

    Parameters
    ----------
    plugin : type
        The controller class (what its entry point names).
    params : dict, optional
        ``[controller]`` keys for the check (default: the Params defaults).
    friction : type, optional
        A FrictionModel class for feedforward (default: the built-in ``none``
        when installed, else a zero-friction stand-in).
    """
    from ehcli.plugin.contracts import FrictionModel

    params = _check_params(plugin, params or {})
    friction_cls = friction or FrictionModel
    for n in (1, 7):
        plant, sequence = nominal_inputs(n)
        fr = friction_cls(stack_params([friction_cls.Params()] * n), n)
        first, signals = _run_controller(plugin, params, fr, n, copy.deepcopy(sequence), plant)
        if not np.all(np.isfinite(first)):
            _fail(plugin, f"non-finite command on nominal inputs (n = {n})")
        again, _ = _run_controller(plugin, params, fr, n, copy.deepcopy(sequence), plant)
        if not np.array_equal(first, again):
            _fail(plugin, "not deterministic: the same inputs gave other commands")
        if n > 1:
            for i in (0, n - 1):
                single_plant = PlantParams(plant.matrix[i:i + 1])
                fr1 = friction_cls(stack_params([friction_cls.Params()]), 1)
                alone, _ = _run_controller(plugin, params, fr1, 1, _split(sequence, i),
                                           single_plant)
                if not np.allclose(alone[:, 0], first[:, i], rtol=1e-12, atol=1e-15):
                    _fail(plugin, f"case {i} of a batch of {n} differs from the same case run "
                                  "alone: the batch mixes cases")


def check_friction_model(plugin, params: dict | None = None) -> None:
    """Assert that a friction model class meets the FrictionModel contract.

    Checks the Params, the kernel through the plant's compiled loop (shapes,
    finite force, determinism, batch equal to per-case runs), its internal
    states, ``stick_band`` and ``estimate``.
    """
    from ehcli.testing.friction_rig import run_rig

    params = params or {}
    model = _check_params(plugin, params)
    for n in (1, 7):
        instance = plugin(stack_params([model] * n), n)
        kp = np.asarray(instance.kernel_params())
        if kp.ndim != 2 or kp.shape[0] != n:
            _fail(plugin, f"kernel_params() has shape {kp.shape}; expected ({n}, q)")
        z0 = np.asarray(instance.initial_states())
        if z0.shape != (n, plugin.n_states):
            _fail(plugin, f"initial_states() has shape {z0.shape}; expected ({n}, "
                          f"{plugin.n_states})")
        if np.shape(instance.stick_band()) != (n,):
            _fail(plugin, f"stick_band() must have shape ({n},)")
        v = np.linspace(-0.2, 0.2, n)
        v_before = v.copy()
        estimate = np.asarray(instance.estimate(v))
        if estimate.shape != (n,) or not np.all(np.isfinite(estimate)):
            _fail(plugin, f"estimate(v) must return {n} finite forces")
        if not np.array_equal(v, v_before):
            _fail(plugin, "estimate(v) changed its input in place")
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
    from ehcli.plugin.registry import discover

    for info in discover():
        if info.kind == "friction" and info.cls is plugin:
            return info.name
    raise AssertionError(f"{plugin.__name__}: not installed as an ehcli.friction entry point "
                         "(pip install your package, then check `ehcli plugins`)")
