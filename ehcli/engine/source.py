"""What the numpy loop, the compiled loop and a driven run share: the simulated
source (the compiled plant, its friction, the sensors), the reference by
blocks, and a batch's record.

Below :mod:`ehcli.engine.loop`, :mod:`ehcli.engine.compiled_loop` and
:mod:`ehcli.engine.driven`, which import it, so that none of them imports
another's caller (no import circle).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehcli.config import Case
from ehcli.engine.kernels import bound_entry_point
from ehcli.engine.plant import PARALLEL_MIN_CASES, advance, advance_parallel
from ehcli.engine.sensors import Sensors
from ehcli.plugin.contracts import Measurement, stack_params
from ehcli.plugin.plant_params import PlantParams, equilibrium_state
from ehcli.plugin.waveforms import evaluate_waveform

__all__ = [
    "COMPILED",
    "NUMPY",
    "PROGRESS_INTERVAL",
    "STATE_COLUMNS",
    "BatchResult",
    "ProgressHook",
    "RefArgs",
    "ReferenceBlocks",
    "SimulatedSource",
]

#: Told how many samples of the batch are done (cumulative, every case at once).
ProgressHook = Callable[[int], None]
#: Seconds between two calls of a :data:`ProgressHook` (at most; a batch may end sooner).
PROGRESS_INTERVAL = 0.25

#: The reference's ``kind, offset, amplitude, frequency, start`` for
#: :func:`~ehcli.plugin.waveforms.evaluate_waveform` (floats stacked into arrays).
RefArgs = tuple[str, Any, Any, Any, Any]

#: The plant's states, recorded under these names.
STATE_COLUMNS = ("x", "v", "p_load", "x_spool")


#: :attr:`BatchResult.loop`'s values: the whole loop compiled, or numpy's per sample.
COMPILED, NUMPY = "compiled", "numpy"


@dataclass
class BatchResult:
    """What one batch recorded: arrays of shape ``(samples, n)`` by column name.

    ``loop`` is the loop the batch ran, ``"compiled"`` (:mod:`ehcli.engine.compiled_loop`,
    or a driven run's compiled blocks) or ``"numpy"`` (a Python loop over
    samples calling the controller's ``step``); ``loop_reason`` says why it
    ran numpy's (one line, e.g. ``controller 'x' has no compiled step``), ""
    when it ran compiled.
    """

    case_ids: list[int]
    t: np.ndarray
    columns: dict[str, np.ndarray]
    diverged_at: np.ndarray  # (n,), time [s] or NaN
    loop: str = COMPILED
    loop_reason: str = ""


class ReferenceBlocks:
    """The reference evaluated for blocks of samples at once (one numpy call per block)."""

    BLOCK = 1024

    def __init__(self, ref_args: RefArgs, t_axis: np.ndarray) -> None:
        self.kind = ref_args[0]
        keys: tuple[Any, Any, Any, Any] = ref_args[1:]
        # one reference for every case (a sweep that varies no reference key): evaluated
        # once and broadcast, the same numbers at 1/n of the sines
        self.n = max(np.size(key) for key in keys)
        shared = all(np.all(np.asarray(key) == np.asarray(key).flat[0]) for key in keys)
        if shared:
            offset, amplitude, frequency, start = (np.asarray(key).flat[:1] for key in keys)
            keys = (offset, amplitude, frequency, start)
        self.keys = keys
        self.t_axis = t_axis
        self._evaluate(0)

    def _evaluate(self, start: int) -> None:
        """The block of samples from ``start`` on."""
        self.start = start
        t = self.t_axis[start : start + self.BLOCK, None]
        values, derivatives = evaluate_waveform(self.kind, *self.keys, t)
        self.values: np.ndarray = values
        self.derivatives: np.ndarray = derivatives

    def at_block(self, start: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """F_d and dF_d of the block of samples from ``start``, each (samples, n), contiguous."""
        self._evaluate(start)
        rows = self.t_axis[start : start + self.BLOCK].size
        shape = (rows, n)
        return (
            np.ascontiguousarray(np.broadcast_to(self.values, shape), dtype=np.float64),
            np.ascontiguousarray(np.broadcast_to(self.derivatives, shape), dtype=np.float64),
        )

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """F_d and dF_d at sample ``k``, each shape (n,)."""
        if not self.start <= k < self.start + self.BLOCK:
            self._evaluate(k)
        row = k - self.start
        if self.values.shape[1] == self.n:
            return self.values[row], self.derivatives[row]
        return np.full(self.n, self.values[row, 0]), np.full(self.n, self.derivatives[row, 0])


def _initial_state(cases: list[Case], plant: PlantParams, force0: np.ndarray) -> np.ndarray:
    state = equilibrium_state(plant, force0)
    for i, case in enumerate(cases):
        x0 = case.config.plant.x0
        if x0 == "zero":
            state[i] = 0.0
        elif isinstance(x0, list):
            state[i] = x0
    return state


class SimulatedSource:
    """The loop's source for a simulation: the compiled plant, its friction, the sensors.

    Parameters
    ----------
    cases : list of Case
    plant : PlantParams
    dt : float
        Controller period [s].
    samples : int
    initial_force : ndarray, shape (n,)
        F_d(0), for the default equilibrium initial state.
    record_all : bool
        Record every state and reading; else only what the metrics need
        (the load pressure and the friction, for the force).
    """

    def __init__(
        self,
        cases: list[Case],
        plant: PlantParams,
        dt: float,
        samples: int,
        initial_force: np.ndarray,
        record_all: bool = True,
    ) -> None:
        first = cases[0].config
        n = len(cases)
        self.plant, self.dt, self.n = plant, dt, n
        self.substeps = first.experiment.substeps
        friction_cls = cases[0].friction_cls
        self.friction = friction_cls(stack_params([case.friction_params for case in cases]), n)
        self.fparams = np.ascontiguousarray(self.friction.kernel_params(), dtype=np.float64)
        self.fstate = np.ascontiguousarray(
            self.friction.initial_states(), dtype=np.float64
        ).reshape(n, friction_cls.n_states)
        self.state = _initial_state(cases, plant, initial_force)
        self.sensors = Sensors(
            [case.config.sensors for case in cases],
            first.experiment.seed,
            [case.stream_key for case in cases],
        )
        self.alive = np.ones(n, dtype=bool)
        self.diverged_at = np.full(n, np.nan)
        self.friction_now = np.zeros(n)
        # the kernel goes to the compiled loop as its address (see kernels.kernel_from_address)
        self.kernel = friction_cls.kernel.address
        self.stick_band = np.ascontiguousarray(self.friction.stick_band(), dtype=np.float64)
        dispatcher = advance_parallel if n >= PARALLEL_MIN_CASES else advance
        # friction at the initial state: an advance over zero time
        self._step = bound_entry_point(
            dispatcher,
            self.state,
            self.fstate,
            np.zeros(n),
            plant.matrix,
            self.fparams,
            self.kernel,
            self.stick_band,
            1,
            0.0,
            0.0,
            self.alive,
            self.diverged_at,
            self.friction_now,
        )
        self.record_all = record_all
        # the same attributes whatever is recorded: what is not, has no samples
        kept, pressures_only = (samples, 0) if record_all else (0, samples)
        #: the true states (samples, n, 4), when recording every column
        self.states = np.empty((kept, n, 4))
        #: the readings (samples, 3, n), when recording every column
        self.readings = np.empty((kept, 3, n))
        #: the load pressure alone (samples, n), when recording what the metrics need
        self.pressures = np.empty((pressures_only, n))
        self.frictions = np.empty((samples, n))
        #: the friction model's declared states, recorded as friction.<name>
        self.state_names = list(friction_cls.STATES)[: friction_cls.n_states] if record_all else []
        self.fstates = np.empty((samples, n, len(self.state_names)))

    def measure(self, k: int, t: float) -> Measurement:
        """The sensors' readings of the plant at sample k (and the true velocity)."""
        meas = self.sensors.read(t, self.state)
        if self.record_all:
            self.states[k] = self.state
            # one row at a time: assigning the tuple would build a temporary array first
            readings = self.readings[k]
            readings[0], readings[1], readings[2] = meas.x, meas.p_load, meas.x_spool
        else:
            self.pressures[k] = self.state[:, 2]
        self.frictions[k] = self.friction_now
        if self.state_names:
            self.fstates[k] = self.fstate[:, : len(self.state_names)]
        return meas

    def apply(self, k: int, u: np.ndarray, t: float) -> None:
        """Hold u over one period while the compiled plant integrates it."""
        self._step(
            self.state,
            self.fstate,
            u,
            self.plant.matrix,
            self.fparams,
            self.kernel,
            self.stick_band,
            self.substeps,
            self.dt,
            t + self.dt,
            self.alive,
            self.diverged_at,
            self.friction_now,
        )

    def columns(self) -> dict[str, np.ndarray]:
        """The true state, force and friction, and the sensor readings, (samples, n) each.

        Only ``p_load``, ``force`` and ``friction`` when recording for the metrics alone.
        """
        if not self.record_all:
            return {
                "p_load": self.pressures,
                "force": self.plant.A * self.pressures - self.frictions,
                "friction": self.frictions,
            }
        out = {name: self.states[:, :, j] for j, name in enumerate(STATE_COLUMNS)}
        # F = A x3 - F_f, the true force on the environment
        out["force"] = self.plant.A * out["p_load"] - self.frictions
        out["friction"] = self.frictions
        for j, name in enumerate(("meas.x", "meas.p_load", "meas.x_spool")):
            out[name] = self.readings[:, j]
        for j, name in enumerate(self.state_names):
            out[f"friction.{name}"] = self.fstates[:, :, j]
        return out
