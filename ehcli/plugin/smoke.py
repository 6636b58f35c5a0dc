"""The smoke step: what the loader runs on every plugin as it is discovered.

A plugin is built with its default parameters for two cases and stepped once
on inputs a real batch could see; the conformance suite
(:mod:`ehcli.testing.conformance`) reuses these pieces for its longer runs.
"""

from __future__ import annotations

import contextlib
import io
import warnings
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from ehcli.plugin.contracts import (
    Controller,
    FrictionModel,
    Measurement,
    PluginParams,
    ReferenceSample,
    stack_params,
)
from ehcli.plugin.plant_params import PRESETS, PlantParams, equilibrium_state

__all__ = [
    "NOMINAL_DT",
    "check_signal_shapes",
    "nominal_inputs",
    "one_line",
    "smoke_controller",
    "smoke_friction_model",
    "smoke_problem",
]

#: Controller period of :func:`nominal_inputs` [s].
NOMINAL_DT = 1e-3


def nominal_inputs(
    n: int,
    samples: int = 200,
    seed: int = 0,
    *,
    estimator: bool = True,
    true_state: bool = True,
) -> tuple[PlantParams, list[tuple[float, Measurement, ReferenceSample]]]:
    """A plausible measurement and reference sequence for n cases (the paper's rig at 1000 N).

    Parameters
    ----------
    n : int
        Number of cases.
    samples : int
        Number of samples, at :data:`NOMINAL_DT`.
    seed : int
        Of the position noise.
    estimator : bool
        Whether the measurements carry the estimator's ``x_hat``, ``v_hat``,
        ``a_hat``, ``force_hat`` (False: None, as with ``[estimator] model =
        "none"``).
    true_state : bool
        Whether they carry ``v_true`` (False: None, as in a replay).

    Returns
    -------
    plant : PlantParams
        The paper's rig for n cases.
    sequence : list of (t, Measurement, ReferenceSample)
        The cases differing slightly, so that a plugin mixing cases up shows it.
    """
    rng = np.random.default_rng(seed)
    plant = PlantParams.from_cases([PRESETS["alleyne2000"]] * n)
    state = equilibrium_state(plant, np.full(n, 1000.0))
    offsets = np.linspace(0.0, 1.0, n)
    sequence = []
    for k in range(samples):
        t = k * NOMINAL_DT
        wobble = np.sin(2 * np.pi * 5.0 * t + offsets)
        x = state[:, 0] + 1e-4 * wobble + 1e-7 * rng.standard_normal(n)
        v = 1e-4 * 2 * np.pi * 5.0 * np.cos(2 * np.pi * 5.0 * t + offsets)
        meas = Measurement(
            t=t,
            x=x,
            p_load=state[:, 2] * (1 + 0.01 * wobble),
            x_spool=state[:, 3] + 1e-6 * wobble,
            v_true=v if true_state else None,
            x_hat=x if estimator else None,
            v_hat=v if estimator else None,
            a_hat=-((2 * np.pi * 5.0) ** 2) * (x - state[:, 0]) if estimator else None,
            force_hat=1000.0 + 10.0 * wobble if estimator else None,
        )
        ref = ReferenceSample(
            F_d=np.full(n, 1000.0) + 50.0 * np.sin(2 * np.pi * t),
            dF_d=np.full(n, 50.0 * 2 * np.pi) * np.cos(2 * np.pi * t),
        )
        sequence.append((t, meas, ref))
    return plant, sequence


def _floats(value: object, what: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise AssertionError(
            f"{what} returned {type(value).__name__}, not an array of floats"
        ) from None


def check_signal_shapes(out: object, n: int) -> None:
    """AssertionError unless ``out`` (what ``signals()`` gave) maps identifiers to arrays (n,)."""
    if not isinstance(out, dict) or not all(isinstance(k, str) and k.isidentifier() for k in out):
        raise AssertionError("signals() must return a dict keyed by identifier-like names")
    for name, value in out.items():
        if np.shape(value) != (n,):
            raise AssertionError(f"signal {name!r} has shape {np.shape(value)}; expected ({n},)")


def _null_friction(n: int) -> FrictionModel:
    """A zero-friction model for a controller's smoke step (the contract's base)."""
    return FrictionModel(stack_params([PluginParams()] * n), n)


def smoke_controller(plugin: type[Controller], params: BaseModel, n: int = 2) -> None:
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
    controller = plugin(stack_params([params] * n), plant, _null_friction(n), n, NOMINAL_DT)
    t, meas, ref = sequence[0]
    u = _floats(controller.step(t, meas, ref), "step()")
    if u.shape != (n,):
        raise AssertionError(f"step() returned shape {u.shape} for n = {n}; expected ({n},)")
    if not np.all(np.isfinite(u)):
        raise AssertionError("step() returned a non-finite command on nominal inputs")
    check_signal_shapes(controller.signals(), n)


def smoke_friction_model(plugin: type[FrictionModel], params: BaseModel, n: int = 2) -> None:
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
        raise AssertionError(
            f"initial_states() has shape {z0.shape}; expected ({n}, {plugin.n_states})"
        )
    if not np.all(np.isfinite(z0)):
        raise AssertionError("initial_states() is not finite")
    band = _floats(instance.stick_band(), "stick_band()")
    if band.shape != (n,) or not np.all(np.isfinite(band)):
        raise AssertionError(
            f"stick_band() must be {n} finite speeds, shape ({n},); got shape {band.shape}"
        )
    v = np.linspace(-0.2, 0.2, n)
    v_before = v.copy()
    estimate = _floats(instance.estimate(v), "estimate(v)")
    if estimate.shape != (n,) or not np.all(np.isfinite(estimate)):
        raise AssertionError(
            f"estimate(v) must return {n} finite forces, shape ({n},); got shape {estimate.shape}"
        )
    if not np.array_equal(v, v_before):
        raise AssertionError("estimate(v) changed its input in place")


def smoke_problem(kind: str, cls: Any) -> tuple[str | None, str | None]:
    """Build ``cls`` with its default parameters for two cases and step it once.

    Returns ``(error, note)``: ``error`` says what the smoke step found wrong
    (None: nothing); ``note`` says why it was skipped (default parameters
    that do not validate, say a required key).
    """
    try:
        params = cls.Params()
    except ValidationError as exc:
        missing = [".".join(map(str, e["loc"])) for e in exc.errors() if e["type"] == "missing"]
        why = f"required key(s) {', '.join(missing)}" if missing else "invalid defaults"
        return None, f"smoke step skipped at load: Params() has {why}"
    except Exception as exc:
        return f"Params() raised {one_line(exc)}", None
    smoke = smoke_controller if kind == "controller" else smoke_friction_model
    try:
        # quietly: a listing (--json) must not get a plugin's prints, nor numpy's warnings
        with (
            warnings.catch_warnings(),
            np.errstate(all="ignore"),
            contextlib.redirect_stdout(io.StringIO()),
        ):
            warnings.simplefilter("ignore")
            smoke(cls, params)
    except AssertionError as exc:
        return f"smoke step on 2 cases: {exc}", None
    except Exception as exc:
        return f"smoke step on 2 cases raised {one_line(exc)}", None
    return None, None


def one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
