"""The sampled-data loop for one batch of cases.

At each sample ``t_k = k / sample_rate``: the sensors read the plant, the
controller computes the command, the command is recorded and held (zero-order
hold) while the compiled plant integrates one period::

    plant -> sensors -> controller -> hold -> plant ...
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Case, resolved_plant
from .contracts import ReferenceSample, stack_params
from .estimator import build_estimator
from .plant import (
    PARALLEL_MIN_CASES,
    PlantParams,
    advance,
    advance_parallel,
    bound_entry_point,
    equilibrium_state,
)
from .sensors import Sensors
from .signals import evaluate

__all__ = ["BatchResult", "StepError", "TIMESERIES_UNITS", "simulate_batch"]

#: Units of the recorded columns (``ctrl.*`` columns take the plugin's own).
TIMESERIES_UNITS: dict[str, str] = {
    "case": "", "t": "s", "x": "m", "v": "m/s", "p_load": "Pa", "x_spool": "m", "u": "V",
    "force": "N", "force_ref": "N", "friction": "N",
    "meas.x": "m", "meas.p_load": "Pa", "meas.x_spool": "m",
    "x_hat": "m", "v_hat": "m/s", "a_hat": "m/s^2", "force_hat": "N", "force_hat_smooth": "N",
}
_STATE_COLUMNS = ("x", "v", "p_load", "x_spool")


class StepError(RuntimeError):
    """A plugin raised, or returned something unusable, during the loop."""


@dataclass
class BatchResult:
    """What one batch recorded: arrays of shape ``(samples, n)`` by column name."""

    case_ids: list[int]
    t: np.ndarray
    columns: dict[str, np.ndarray]
    diverged_at: np.ndarray               # (n,), time [s] or NaN


class ReferenceBlocks:
    """The reference evaluated for blocks of samples at once (one numpy call per block)."""

    BLOCK = 1024

    def __init__(self, ref_args, t_axis):
        self.kind, *self.keys = ref_args
        self.t_axis = t_axis
        self.start = -1
        self.values = self.derivatives = None

    def at(self, k: int):
        """F_d and dF_d at sample ``k``, each shape (n,)."""
        if self.values is None or not self.start <= k < self.start + self.BLOCK:
            self.start = k
            t = self.t_axis[k:k + self.BLOCK, None]
            self.values, self.derivatives = evaluate(self.kind, *self.keys, t)
        return self.values[k - self.start], self.derivatives[k - self.start]


def _estimate_columns(estimates: np.ndarray, plant: PlantParams) -> dict[str, np.ndarray]:
    """x_hat, v_hat, a_hat and force_hat = m a_hat + k x_hat + b v_hat from (samples, n, 3)."""
    x, v, a = estimates[:, :, 0], estimates[:, :, 1], estimates[:, :, 2]
    return {"x_hat": x, "v_hat": v, "a_hat": a,
            "force_hat": plant.m * a + plant.k * x + plant.b * v}


def _initial_state(cases: list[Case], plant: PlantParams, force0: np.ndarray) -> np.ndarray:
    state = equilibrium_state(plant, force0)
    for i, case in enumerate(cases):
        x0 = case.config.plant.x0
        if x0 == "zero":
            state[i] = 0.0
        elif isinstance(x0, list):
            state[i] = x0
    return state


def simulate_batch(cases: list[Case]) -> BatchResult:
    """Run one batch of cases that share their plugins and structural settings.

    Parameters
    ----------
    cases : list of Case
        Grouped by :func:`ehcli.runner.batch_key`.

    Returns
    -------
    BatchResult

    Raises
    ------
    StepError
        When the controller raises or returns a command of the wrong shape.
    """
    first = cases[0].config
    n = len(cases)
    rate = first.experiment.sample_rate
    dt = 1.0 / rate
    samples = int(round(first.experiment.duration * rate))
    substeps = first.experiment.substeps

    plant = PlantParams.from_cases([resolved_plant(case.config.plant) for case in cases])
    friction_cls = cases[0].friction_cls
    friction = friction_cls(stack_params([case.friction_params for case in cases]), n)
    fparams = np.ascontiguousarray(friction.kernel_params(), dtype=np.float64)
    fstate = np.ascontiguousarray(friction.initial_states(), dtype=np.float64).reshape(
        n, friction_cls.n_states)

    reference = stack_params([case.config.reference for case in cases])
    ref_args = (reference.kind, reference.offset, reference.amplitude, reference.frequency,
                reference.start)
    state = _initial_state(cases, plant, evaluate(*ref_args, 0.0)[0])
    sensors = Sensors([case.config.sensors for case in cases], first.experiment.seed,
                      [case.index for case in cases])
    estimator = build_estimator([case.config.estimator for case in cases],
                                [case.config.sensors.position_noise for case in cases], dt,
                                samples)
    estimates = np.empty((samples, n, 3)) if estimator is not None else None

    controller_cls = cases[0].controller_cls
    try:
        controller = controller_cls(stack_params([case.controller_params for case in cases]),
                                    plant, friction, n, dt)
    except Exception as exc:
        raise StepError(f"controller {first.controller.model!r} failed to start: "
                        f"{type(exc).__name__}: {exc}") from exc

    t_axis = np.arange(samples) * dt
    # recorded per sample, split into named columns at the end
    states = np.empty((samples, n, 4))
    readings = np.empty((samples, 3, n))
    columns = {name: np.empty((samples, n)) for name in ("u", "force_ref", "friction")}
    signal_columns: dict[str, np.ndarray] = {}
    alive = np.ones(n, dtype=bool)
    diverged_at = np.full(n, np.nan)
    friction_now = np.zeros(n)
    # the kernel goes to the compiled loop as its address (see plant.kernel_from_address)
    kernel, stick_mode = friction_cls.kernel.address, bool(friction_cls.stick_mode)
    # friction at the initial state: an advance over zero time
    dispatcher = advance_parallel if n >= PARALLEL_MIN_CASES else advance
    step_plant = bound_entry_point(dispatcher, state, fstate, np.zeros(n), plant.matrix, fparams,
                                   kernel, stick_mode, 1, 0.0, 0.0, alive, diverged_at,
                                   friction_now)
    reference_blocks = ReferenceBlocks(ref_args, t_axis)

    for k in range(samples):
        t = t_axis[k]
        F_d, dF_d = reference_blocks.at(k)
        meas = sensors.read(t, state)
        if estimator is not None:
            s = estimator.step(meas.x)[:, :3]
            meas.x_hat, meas.v_hat, meas.a_hat = s[:, 0], s[:, 1], s[:, 2]
            # F̂ = m x'' + k x + b x'  (paper section 4: no load cell)
            meas.force_hat = plant.m * s[:, 2] + plant.k * s[:, 0] + plant.b * s[:, 1]
            estimates[k] = s
        try:
            u = controller.step(t, meas, ReferenceSample(F_d, dF_d))
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (n,):
                raise ValueError(f"returned a command of shape {u.shape}, expected ({n},)")
            signals = controller.signals()
        except Exception as exc:
            raise StepError(f"controller {first.controller.model!r} raised at t={t:.4g} s: "
                            f"{type(exc).__name__}: {exc}") from exc
        states[k] = state
        readings[k] = meas.x, meas.p_load, meas.x_spool
        columns["u"][k] = u
        columns["friction"][k] = friction_now
        columns["force_ref"][k] = F_d
        for name, value in signals.items():
            buffer = signal_columns.get(name)
            if buffer is None:
                buffer = signal_columns[name] = np.full((samples, n), np.nan)
            buffer[k] = value
        step_plant(state, fstate, u, plant.matrix, fparams, kernel, stick_mode, substeps, dt,
                   t + dt, alive, diverged_at, friction_now)

    ordered = {name: states[:, :, j] for j, name in enumerate(_STATE_COLUMNS)}
    ordered["u"] = columns["u"]
    # F = A x3 - F_f, the true force on the environment
    ordered["force"] = plant.A * ordered["p_load"] - columns["friction"]
    ordered["force_ref"] = columns["force_ref"]
    ordered["friction"] = columns["friction"]
    for j, name in enumerate(("meas.x", "meas.p_load", "meas.x_spool")):
        ordered[name] = readings[:, j]
    if estimator is not None:
        ordered.update(_estimate_columns(estimates, plant))
        if any(case.config.estimator.smooth for case in cases):
            smoothed = estimator.smooth()
            ordered["force_hat_smooth"] = _estimate_columns(smoothed[:, :, :3], plant)[
                "force_hat"]
    ordered.update({f"ctrl.{name}": buffer for name, buffer in signal_columns.items()})
    return BatchResult([case.index for case in cases], t_axis, ordered, diverged_at)
