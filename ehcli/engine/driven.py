"""The simulated plant driven by a recorded valve command: open loop on the rig's input.

``[experiment] source = "driven"`` with a ``[replay]`` table that maps the
recording's command ``u``: the command, resampled onto the controller's grid
(:mod:`ehcli.config.recording`) and held over each period as a controller's
command is (zero-order hold), drives the compiled plant; no controller and
no estimator run. A blank or non-finite recorded command holds the last one.
The sensors read the simulated plant as in a simulation (noise from each
case's own stream), and the recorded channels are stored beside the
simulated ones::

    x_recorded, p_load_recorded, p1_recorded, p2_recorded, x_spool_recorded, force_recorded

(those the ``[replay]`` table maps; their units are in
:data:`ehcli.engine.loop.TIMESERIES_UNITS`). What ``ehcli identify plant`` compares.

The plant's state holds the load pressure only. With a symmetric cylinder
and a symmetric, critically lapped valve returning to tank at zero pressure,
the chamber pressures sum to the supply (Merritt 1967), so the simulated
chamber pressures are ``p1 = (Ps + p_load) / 2`` and ``p2 = (Ps - p_load) / 2``
(stored when the recording maps ``p1`` and ``p2``).

Since the command is known in advance and nothing is fed back, each block of
samples runs compiled for every case at once, and the sensors' readings are
made afterwards, in numpy, from the recorded states.
"""

from __future__ import annotations

import time

import numba as nb
import numpy as np

from ehcli.config import Case, resolved_plant
from ehcli.config.recording import RECORDED_CHANNELS, Recording
from ehcli.engine.kernels import kernel_from_address
from ehcli.engine.plant import advance_case
from ehcli.engine.source import PROGRESS_INTERVAL, BatchResult, ProgressHook, SimulatedSource
from ehcli.plugin.contracts import stack_params
from ehcli.plugin.plant_params import PlantParams
from ehcli.plugin.waveforms import evaluate_waveform

__all__ = [
    "held_command",
    "load_driven_code",
    "simulate_driven",
]


def held_command(u: np.ndarray) -> np.ndarray:
    """The recorded command with each missing (NaN) sample holding the last one [V].

    Leading missing samples take the first recorded value; a command with no
    value at all is refused where the recording is read
    (:func:`ehcli.config.recording.read_recording`).
    """
    u = np.asarray(u, dtype=np.float64)
    finite = np.isfinite(u)
    if finite.all():
        return np.ascontiguousarray(u)
    # the index of the last finite sample at or before each sample (the first one before any)
    last = np.maximum.accumulate(np.where(finite, np.arange(u.size), -1))
    first = int(np.argmax(finite))
    return np.ascontiguousarray(u[np.where(last >= 0, last, first)])


# fmt: off
@nb.njit(cache=True, parallel=True)
def _drive_block(k0, k1, dt, substeps, u, state, fstate, u_now, params, fparams,
                 kernel_address, stick_band, alive, diverged_at, friction_now, z_all, zt_all,
                 kz_all, work_all, record_all, states, pressures, frictions, fstates):
    # fmt: on
    """Samples ``k0 .. k1 - 1`` of every case: record the state, hold ``u[k]``, integrate.

    The arrays are :class:`~ehcli.engine.source.SimulatedSource`'s (``states``
    ``(samples, n, 4)`` or ``pressures`` ``(samples, n)``, ``frictions``,
    ``fstates``) and :func:`ehcli.engine.plant.advance_case`'s; ``u`` is the
    held command, shape ``(samples,)``, the same for every case.
    """
    n = state.shape[0]
    kernel = kernel_from_address(kernel_address)
    h = dt / substeps
    n_fstates = fstates.shape[2]
    for i in nb.prange(n):
        for k in range(k0, k1):
            if record_all:
                for j in range(4):
                    states[k, i, j] = state[i, j]
            else:
                pressures[k, i] = state[i, 2]
            frictions[k, i] = friction_now[i]
            for j in range(n_fstates):
                fstates[k, i, j] = fstate[i, j]
            u_now[i] = u[k]
            # fmt: off
            advance_case(i, state, fstate, u_now, params, fparams, kernel, stick_band, substeps,
                         h, (k + 1) * dt, alive, diverged_at, friction_now, z_all, zt_all,
                         kz_all, work_all)
            # fmt: on


def _recording_state(source: SimulatedSource, recording: Recording, cases: list[Case]) -> None:
    """``x0 = "recording"``: at rest at the first recorded position and load pressure, the
    spool at the recorded one (else settled on the first command, ``K sat(u0)``)."""
    s = recording.signals
    plant = source.plant
    u0 = held_command(s["u"])[0]
    spool = np.clip(plant.K * np.clip(u0, -plant.u_max, plant.u_max), -plant.x4_max, plant.x4_max)
    first = {
        0: s.get("position", np.zeros(1))[0],
        2: s.get("p_load", np.zeros(1))[0],
        3: s["x_spool"][0] if "x_spool" in s else np.nan,
    }
    moved = False
    for i, case in enumerate(cases):
        if case.config.plant.x0 != "recording":
            continue
        source.state[i] = [first[0], 0.0, first[2], first[3]]
        if not np.isfinite(source.state[i, 3]):
            source.state[i, 3] = spool[i]
        source.state[i] = np.where(np.isfinite(source.state[i]), source.state[i], 0.0)
        moved = True
    if moved:  # the friction at the new initial state: an advance over zero time, as at start
        # fmt: off
        source._step(source.state, source.fstate, np.zeros(source.n), plant.matrix,
                     source.fparams, source.kernel, source.stick_band, 1, 0.0, 0.0, source.alive,
                     source.diverged_at, source.friction_now)
        # fmt: on


def _readings(source: SimulatedSource) -> None:
    """The sensors' readings of the recorded states, as :meth:`Sensors.read` makes them.

    The same draws, block by block, from each case's stream; the same
    quantization. Only when every column is recorded.
    """
    source.sensors.read_all(source.states, source.readings)


def _run(source: SimulatedSource, u: np.ndarray, progress: ProgressHook | None, block: int) -> None:
    """Every sample of the batch, compiled, a block of samples a call."""
    n = source.n
    nz = max(source.fstate.shape[1], 1)
    scratch = (np.empty((n, nz)), np.empty((n, nz)), np.empty((n, 4, nz)), np.empty((n, 2 + nz)))
    if source.record_all:
        states, pressures = source.states, np.empty((0, n))
    else:
        states, pressures = np.empty((0, n, 4)), source.pressures
    samples = u.size
    u_now = np.zeros(n)
    told = time.monotonic()
    for k0 in range(0, samples, block):
        k1 = min(k0 + block, samples)
        # fmt: off
        _drive_block(k0, k1, source.dt, source.substeps, u, source.state, source.fstate, u_now,
                     source.plant.matrix, source.fparams, source.kernel, source.stick_band,
                     source.alive, source.diverged_at, source.friction_now, *scratch,
                     source.record_all, states, pressures, source.frictions, source.fstates)
        # fmt: on
        if progress is not None and time.monotonic() - told >= PROGRESS_INTERVAL:
            progress(k1)
            told = time.monotonic()
    if progress is not None:
        progress(samples)


def simulate_driven(
    cases: list[Case],
    recording: Recording,
    record_all: bool = True,
    progress: ProgressHook | None = None,
    block: int = 1024,
) -> BatchResult:
    """Run one batch of cases on the plant driven by ``recording``'s command.

    Parameters
    ----------
    cases : list of Case
        Of one experiment with ``source = "driven"``, grouped by
        :func:`ehcli.run.planning.batch_key` (they differ in float settings).
    recording : Recording
        Resampled onto the controller's grid; maps ``u``.
    record_all : bool
        Record every column; else what the metrics need (the fit metrics'
        simulated and recorded channels among them): no sensor readings.
    progress : callable, optional
        Told the samples done (of every case at once) while the batch runs.
    block : int
        Samples per compiled call (progress is told between calls).

    Returns
    -------
    BatchResult
        A simulation's columns (``u`` the held recorded command, ``force_ref``
        the ``[reference]``), the simulated chamber pressures and the recorded
        channels beside them (see the module's docstring).
    """
    first = cases[0].config
    n = len(cases)
    dt = 1.0 / first.experiment.sample_rate
    plant = PlantParams.from_cases([resolved_plant(case.config.plant) for case in cases])
    reference = stack_params([case.config.reference for case in cases])
    ref_args = (
        reference.kind,
        reference.offset,
        reference.amplitude,
        reference.frequency,
        reference.start,
    )
    samples = recording.t.size
    u = held_command(recording.signals["u"])
    # every state is recorded, also for the metrics alone: the fit metrics compare them
    source = SimulatedSource(cases, plant, dt, samples, evaluate_waveform(*ref_args, 0.0)[0])
    _recording_state(source, recording, cases)
    _run(source, u, progress, block)
    t = np.arange(samples) * dt
    if record_all:
        _readings(source)
    recorded = source.columns()
    force_ref = np.broadcast_to(evaluate_waveform(*ref_args, t[:, None])[0], (samples, n))
    columns = {name: recorded[name] for name in ("x", "v", "p_load", "x_spool")}
    columns["u"] = np.repeat(u[:, None], n, axis=1)
    columns["force"] = recorded["force"]
    columns["force_ref"] = np.ascontiguousarray(force_ref)
    columns["friction"] = recorded["friction"]
    if record_all:
        for name in ("meas.x", "meas.p_load", "meas.x_spool"):
            columns[name] = recorded[name]
    signals = recording.signals
    if "p1" in signals and "p2" in signals:
        # p1 + p2 = Ps: a symmetric cylinder and valve, return at zero (the docstring)
        columns["p1"] = 0.5 * (plant.Ps + columns["p_load"])
        columns["p2"] = 0.5 * (plant.Ps - columns["p_load"])
    for channel, name in RECORDED_CHANNELS.items():
        if channel in signals:
            columns[name] = np.repeat(signals[channel][:, None], n, axis=1)
    if record_all:
        columns.update({k: v for k, v in recorded.items() if k.startswith("friction.")})
    return BatchResult([case.index for case in cases], t, columns, source.diverged_at)


def load_driven_code(cases: list[Case], recording: Recording) -> None:
    """Load the compiled driven loop from numba's cache (one sample of one case)."""
    short = Recording(
        recording.path, recording.t[:1], {k: v[:1] for k, v in recording.signals.items()}
    )
    simulate_driven(cases[:1], short, record_all=False)
