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
from .plant import PlantParams, advance, equilibrium_state
from .sensors import Sensors
from .signals import evaluate

__all__ = ["BatchResult", "StepError", "TIMESERIES_UNITS", "simulate_batch"]

#: Units of the recorded columns (``ctrl.*`` columns take the plugin's own).
TIMESERIES_UNITS: dict[str, str] = {
    "case": "", "t": "s", "x": "m", "v": "m/s", "p_load": "Pa", "x_spool": "m", "u": "V",
    "force": "N", "force_ref": "N", "friction": "N",
    "meas.x": "m", "meas.p_load": "Pa", "meas.x_spool": "m",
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

    controller_cls = cases[0].controller_cls
    try:
        controller = controller_cls(stack_params([case.controller_params for case in cases]),
                                    plant, friction, n, dt)
    except Exception as exc:
        raise StepError(f"controller {first.controller.model!r} failed to start: "
                        f"{type(exc).__name__}: {exc}") from exc

    t_axis = np.arange(samples) * dt
    columns = {name: np.empty((samples, n)) for name in (
        *_STATE_COLUMNS, "u", "force", "force_ref", "friction",
        "meas.x", "meas.p_load", "meas.x_spool")}
    signal_columns: dict[str, np.ndarray] = {}
    alive = np.ones(n, dtype=bool)
    diverged_at = np.full(n, np.nan)
    friction_now = np.zeros(n)
    kernel, stick_mode = friction_cls.kernel, bool(friction_cls.stick_mode)
    # friction at the initial state: an advance over zero time
    advance(state, fstate, np.zeros(n), plant.matrix, fparams, kernel, stick_mode, 1, 0.0,
            alive, friction_now)

    for k in range(samples):
        t = t_axis[k]
        F_d, dF_d = evaluate(*ref_args, t)
        meas = sensors.read(t, state)
        try:
            u = controller.step(t, meas, ReferenceSample(F_d, dF_d))
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (n,):
                raise ValueError(f"returned a command of shape {u.shape}, expected ({n},)")
            signals = controller.signals()
        except Exception as exc:
            raise StepError(f"controller {first.controller.model!r} raised at t={t:.4g} s: "
                            f"{type(exc).__name__}: {exc}") from exc
        for j, name in enumerate(_STATE_COLUMNS):
            columns[name][k] = state[:, j]
        columns["u"][k] = u
        columns["friction"][k] = friction_now
        columns["force"][k] = plant.A * state[:, 2] - friction_now
        columns["force_ref"][k] = F_d
        columns["meas.x"][k] = meas.x
        columns["meas.p_load"][k] = meas.p_load
        columns["meas.x_spool"][k] = meas.x_spool
        for name, value in signals.items():
            buffer = signal_columns.get(name)
            if buffer is None:
                buffer = signal_columns[name] = np.full((samples, n), np.nan)
            buffer[k] = value
        was_alive = alive.copy()
        advance(state, fstate, u, plant.matrix, fparams, kernel, stick_mode, substeps, dt,
                alive, friction_now)
        diverged_at[was_alive & ~alive] = t + dt

    columns.update({f"ctrl.{name}": buffer for name, buffer in signal_columns.items()})
    return BatchResult([case.index for case in cases], t_axis, columns, diverged_at)
