"""The sampled loop compiled whole, for controllers that offer a compiled step.

The same loop as :func:`ehcli.engine.loop._run_loop` (sensors, estimator,
controller, zero-order hold, plant), with each case run from compiled code
for a block of samples at a time: no Python per sample. It runs the per-case
pieces the numpy objects it stands in for run: the Kalman bank's prediction
and update (:func:`~ehcli.engine.estimator.kalman_predict`,
:func:`~ehcli.engine.estimator.kalman_update`), the plugin layer's low-pass
and differentiator for the Butterworth estimator
(:func:`~ehcli.plugin.compiled.lowpass_step`), the hydraulic estimator's
step, the sensors' reading (:func:`~ehcli.engine.sensors.sense`), the
controller's kernel (which the built-ins' numpy ``step`` runs too). A case
gives the same numbers either way (tests/test_compiled_loop.py compares
them). Blocks are the sensors' and the reference's 1024 samples, so the
noise is drawn and the reference evaluated by the numpy code itself;
between blocks the loop reports progress.

Cases are independent within a block, so a batch runs them on numba's
threads, one case a task, for the whole block (one synchronisation per
block rather than one per sample).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numba as nb
import numpy as np

from ehcli.engine.estimator import (
    ButterworthEstimator,
    Estimator,
    HydraulicEstimator,
    KalmanBank,
    kalman_predict,
    kalman_update,
)
from ehcli.engine.hydraulic_estimator import HYDRAULIC_OUTPUTS, HYDRAULIC_STATES, hydraulic_step
from ehcli.engine.kernels import controller_from_address, kernel_from_address
from ehcli.engine.plant import advance_case
from ehcli.engine.sensors import NOISE_BLOCK, Sensors, sense
from ehcli.engine.source import ReferenceBlocks, SimulatedSource
from ehcli.plugin.compiled import (
    CONTROLLER_INPUTS,
    LOWPASS_STATES,
    CompiledStep,
    differentiator_step,
    lowpass_step,
    pack_lowpass,
)
from ehcli.plugin.lazy_numba import ensure_numba

__all__ = ["LOOP_DISPATCHER", "CompiledRun", "EstimatorArrays", "run_compiled_blocks"]

_ESTIMATOR_NONE, _ESTIMATOR_KALMAN, _ESTIMATOR_BUTTERWORTH, _ESTIMATOR_HYDRAULIC = 0, 1, 2, 3
_HYDRAULIC_STATES, _HYDRAULIC_OUTPUTS = len(HYDRAULIC_STATES), len(HYDRAULIC_OUTPUTS)
_IN = {name: j for j, name in enumerate(CONTROLLER_INPUTS)}
_IN_X, _IN_P, _IN_XS = _IN["x"], _IN["p_load"], _IN["x_spool"]
_IN_XH, _IN_VH, _IN_AH, _IN_FH = _IN["x_hat"], _IN["v_hat"], _IN["a_hat"], _IN["force_hat"]
_IN_HAS, _IN_VT, _IN_FD, _IN_DFD = _IN["has_estimator"], _IN["v_true"], _IN["F_d"], _IN["dF_d"]
# the plugin layer's compiled blocks (lowpass_step, ...) are typed as what they stand for
ensure_numba()
# the Butterworth estimator's state: position low-pass, then two differentiators
_BW_POSITION, _BW_VELOCITY, _BW_ACCELERATION = 0, LOWPASS_STATES, 2 * LOWPASS_STATES + 2


@dataclass
class EstimatorArrays:
    """The estimator of a batch as arrays for the compiled loop."""

    kind: int
    s: np.ndarray  # (n, d) Kalman states
    gains: np.ndarray  # (groups, L, d), each group's gain sequence, padded with its last
    lengths: np.ndarray  # (groups,) int64
    group_of: np.ndarray  # (n,) int64
    coefficients: np.ndarray  # (d,) dt^p / p!
    filter_params: np.ndarray  # (n, 8) Butterworth coefficients
    filter_state: np.ndarray  # (n, 13)
    covariance: np.ndarray  # (n, 9, 9) the hydraulic filter's
    model_plant: np.ndarray  # (n, 14) its model's plant parameters
    settings: np.ndarray  # (n, 11) its settings row

    @classmethod
    def of(cls, estimator: Estimator | None, n: int) -> EstimatorArrays:
        """Arrays for ``estimator`` (None: no estimator)."""
        empty = np.zeros((n, 1))
        none = cls(
            _ESTIMATOR_NONE,
            np.zeros((n, 3)),
            np.zeros((1, 1, 3)),
            np.ones(1, dtype=np.int64),
            np.zeros(n, dtype=np.int64),
            np.zeros(3),
            empty,
            empty,
            np.zeros((n, 1, 1)),
            empty,
            empty,
        )
        if isinstance(estimator, KalmanBank):
            sequences = [group.gains for group in estimator.groups]
            longest = max(len(g) for g in sequences)
            gains = np.stack(
                [np.concatenate([g, np.repeat(g[-1:], longest - len(g), 0)]) for g in sequences]
            )
            none.kind, none.gains = _ESTIMATOR_KALMAN, np.ascontiguousarray(gains)
            none.s = np.zeros((n, estimator.order))
            none.lengths = np.array([len(g) for g in sequences], dtype=np.int64)
            none.group_of = estimator.group_of.astype(np.int64)
            none.coefficients = np.ascontiguousarray(estimator.coefficients, dtype=np.float64)
        elif isinstance(estimator, ButterworthEstimator):
            none.kind = _ESTIMATOR_BUTTERWORTH
            none.filter_params = np.ascontiguousarray(pack_lowpass(estimator.motion.position))
            none.filter_state = np.zeros((n, 3 * LOWPASS_STATES + 4))
        elif isinstance(estimator, HydraulicEstimator):
            none.kind = _ESTIMATOR_HYDRAULIC
            none.s = np.zeros((n, _HYDRAULIC_STATES))
            none.covariance = np.zeros((n, _HYDRAULIC_STATES, _HYDRAULIC_STATES))
            none.model_plant, none.settings = estimator.plant, estimator.settings
        return none


# every case on its own for a block, one task a case of numba's parallel loop (also
# for a single case: the loop's outlined body compiles about twice as fast as the
# same loop in a plain function; measured: 128 cases, 4 s, one thread, 0.62 s
# against 1.05 s)
# fmt: off
# (numba types the 50 arguments; run_compiled_blocks documents them)
@nb.njit(cache=True, parallel=True)
def _run_block(  # type: ignore[no-untyped-def]
              k0, k1, dt, substeps, state, fstate, u_now, params, fparams, kernel_address,
              stick_band, alive, diverged_at, friction_now, z_all, zt_all, kz_all, work_all,
              noisy, sigma, noise, quantum, ref_values, ref_derivatives, est_kind, est_s,
              gains, gain_lengths, group_of, coefficients, filter_params, filter_state,
              est_covariance, est_plant, est_settings, history,
              controller_address, cparams, cstate, estimate_address, inputs_all, out_all,
              record_all, states, readings, pressures, frictions, fstates, estimates,
              estimated_force, commands, references, signals, signal_slots) -> None:
    """Samples k0..k1-1 of every case (the arguments: :func:`run_compiled_blocks`'s arrays)."""
    n = state.shape[0]
    # the friction kernel and the controller step, called through their addresses
    kernel = kernel_from_address(kernel_address)
    controller = controller_from_address(controller_address)
    for i in nb.prange(n):
        inputs, out = inputs_all[i], out_all[i]
        inputs_ptr, out_ptr = inputs.ctypes, out.ctypes
        cparams_ptr, cstate_ptr = cparams[i].ctypes, cstate[i].ctypes
        fparams_ptr = fparams[i].ctypes
        p_row = params[i]
        m, k_spring, b = p_row[0], p_row[1], p_row[2]  # PLANT_PARAMETERS' m, k, b
        h = dt / substeps
        s = est_s[i]
        d = s.shape[0]
        n_fstates = fstates.shape[2]
        rate = 1.0 / dt
        # the hydraulic estimator's scratch and outputs (HydraulicEstimator's step)
        work = np.empty((6, _HYDRAULIC_STATES, _HYDRAULIC_STATES))
        vec = np.empty((6, _HYDRAULIC_STATES))
        est_out = np.zeros(_HYDRAULIC_OUTPUTS)
        keep_history = history.shape[0] > 0
        for k in range(k0, k1):
            t = k * dt
            F_d, dF_d = ref_values[k - k0, i], ref_derivatives[k - k0, i]
            # the sensors (Sensors.read): true value + sigma * noise, then quantized
            x1, x2, x3, x4 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
            if record_all:
                for j in range(4):
                    states[k, i, j] = state[i, j]
            else:
                pressures[k, i] = x3
            frictions[k, i] = friction_now[i]
            for j in range(n_fstates):
                fstates[k, i, j] = fstate[i, j]
            row = k - k0
            meas0 = sense(x1, sigma[0, i], noise[i, row, 0], quantum[0, i], noisy)
            meas1 = sense(x3, sigma[1, i], noise[i, row, 1], quantum[1, i], noisy)
            meas2 = sense(x4, sigma[2, i], noise[i, row, 2], quantum[2, i], noisy)
            if record_all:
                readings[k, 0, i], readings[k, 1, i], readings[k, 2, i] = meas0, meas1, meas2
            # the estimator (KalmanBank.step / ButterworthEstimator.step)
            x_hat = v_hat = a_hat = force_hat = np.nan
            if est_kind == 1:
                z = meas0
                if k == 0:
                    for j in range(d):
                        s[j] = 0.0
                    s[0] = 0.0 if np.isnan(z) else z
                else:
                    kalman_predict(s, coefficients)  # s- = F s
                if not np.isnan(z):  # a missing position is a predict-only step
                    gain = gains[group_of[i], min(k, gain_lengths[group_of[i]] - 1)]
                    kalman_update(s, gain, z)  # s = s- + K (z - s-_0)
                x_hat, v_hat, a_hat = s[0], s[1], s[2]
                if keep_history:  # KalmanBank.history_s, for its smoother
                    for j in range(d):
                        history[k, i, j] = s[j]
            elif est_kind == 2:
                fp, fs = filter_params[i], filter_state[i]
                if keep_history:  # ButterworthEstimator.history_z, for its smoother
                    history[k, i, 0] = meas0
                # ButterworthDerivatives: one low-pass (its coefficients at 0 of fp)
                v_hat = differentiator_step(meas0, rate, fp, 0, fs, _BW_VELOCITY)
                x_hat = lowpass_step(meas0, fp, 0, fs, _BW_POSITION)
                a_hat = differentiator_step(v_hat, rate, fp, 0, fs, _BW_ACCELERATION)
            elif est_kind == 3:
                # the command held over the last period: u_now, 0 V before the first
                hydraulic_step(s, est_covariance[i], meas0, meas1, meas2, u_now[i], k == 0,
                               est_plant[i], est_settings[i], work, vec, est_out)
                x_hat, v_hat, a_hat = est_out[0], est_out[1], est_out[2]
                if record_all:
                    for j in range(3, _HYDRAULIC_OUTPUTS):
                        estimates[k, i, j] = est_out[j]
            if est_kind != 0:
                # F^ = m a^ + k x^ + b v^ (force_from_motion)
                force_hat = m * a_hat + k_spring * x_hat + b * v_hat
                if record_all:
                    estimates[k, i, 0] = x_hat
                    estimates[k, i, 1] = v_hat
                    estimates[k, i, 2] = a_hat
                else:
                    estimated_force[k, i] = force_hat
            # the controller's compiled step
            inputs[0], inputs[1], inputs[2] = meas0, meas1, meas2
            inputs[3], inputs[4], inputs[5], inputs[6] = x_hat, v_hat, a_hat, force_hat
            inputs[7] = 0.0 if est_kind == 0 else 1.0
            inputs[8], inputs[9], inputs[10] = x2, F_d, dF_d
            controller(t, inputs_ptr, cparams_ptr, cstate_ptr, out_ptr, estimate_address,
                       fparams_ptr)
            u = out[0]
            commands[k, i] = u
            references[k, i] = F_d
            if record_all:
                for j in range(signal_slots.shape[0]):
                    signals[j, k, i] = out[signal_slots[j]]
            # hold u over the period while the plant integrates
            u_now[i] = u
            advance_case(i, state, fstate, u_now, params, fparams, kernel, stick_band,
                         substeps, h, t + dt, alive, diverged_at, friction_now, z_all,
                         zt_all, kz_all, work_all)
# fmt: on


@dataclass
class CompiledRun:
    """What :func:`run_compiled_blocks` recorded (the source records its own columns)."""

    commands: np.ndarray  # (samples, n)
    references: np.ndarray  # (samples, n)
    estimates: np.ndarray | None  # (samples, n, width), or (samples, n) force_hat, or None
    signals: dict[str, np.ndarray]  # (samples, n) each


def _history(estimator: Estimator | None, n: int) -> np.ndarray:
    """Where the loop keeps a smoothing estimator's history: its own array,
    (samples, n, d) (a Kalman bank's states; a Butterworth's positions, d = 1),
    or an empty one when it keeps none."""
    if isinstance(estimator, KalmanBank) and estimator.history_s is not None:
        return estimator.history_s
    if isinstance(estimator, ButterworthEstimator) and estimator.history_z is not None:
        return estimator.history_z[:, :, None]
    return np.empty((0, n, 1))


def _hand_over_history(estimator: Estimator | None, arrays: EstimatorArrays, samples: int) -> None:
    """Leave the estimator as its numpy ``step`` would have after ``samples``, for ``smooth()``."""
    if isinstance(estimator, KalmanBank):
        estimator.filled(samples, arrays.s)
    elif isinstance(estimator, ButterworthEstimator):
        estimator.filled(samples)


#: The compiled loop's numba dispatcher (what a first run compiles: ``kernels.is_cached``).
LOOP_DISPATCHER = _run_block


def run_compiled_blocks(
    source: SimulatedSource,
    estimator: Estimator | None,
    step: CompiledStep,
    reference_blocks: ReferenceBlocks,
    samples: int,
    record_all: bool,
    progress: Callable[[int], None] | None = None,
    interval: float = 0.25,
) -> CompiledRun:
    """Run every sample of a batch through the compiled loop.

    Parameters
    ----------
    source : ehcli.engine.source.SimulatedSource
        The plant, its friction and sensors, and the arrays it records into.
    estimator : KalmanBank, ButterworthEstimator, HydraulicEstimator or None
        With a history (smoothing), the loop fills it, and leaves the
        estimator ready for its ``smooth()``.
    step : CompiledStep
        The controller's compiled step for this batch.
    reference_blocks : ehcli.engine.source.ReferenceBlocks
        The reference, evaluated a block of samples at a time.
    samples : int
    record_all : bool
        Record every column (else what the metrics need).
    progress : callable, optional
        Told the samples done, at least every ``interval`` seconds [s].
    """
    n = source.n
    sensors: Sensors = source.sensors
    arrays = EstimatorArrays.of(estimator, n)
    friction = source.friction
    estimate_kernel = getattr(type(friction), "estimate_kernel", None)
    estimate_address = 0 if estimate_kernel is None else estimate_kernel.address
    commands, references = np.empty((samples, n)), np.empty((samples, n))
    width = 3 if estimator is None else estimator.width
    estimates = np.empty((samples, n, width)) if record_all else np.empty((0, n, width))
    estimated_force = np.empty((0, n)) if record_all else np.empty((samples, n))
    names = [name for name, _ in step.signals] if record_all else []
    signals = np.full((len(names), samples, n), np.nan)
    slots = np.array([slot for _, slot in step.signals][: len(names)], dtype=np.int64)
    nz = max(source.fstate.shape[1], 1)
    scratch = (
        np.empty((n, nz)),
        np.empty((n, nz)),
        np.empty((n, 4, nz)),
        np.empty((n, 2 + nz)),
    )
    if record_all:
        states, readings, pressures = source.states, source.readings, np.empty((0, n))
    else:
        states, readings, pressures = np.empty((0, n, 4)), np.empty((0, 3, n)), source.pressures
    fstates = source.fstates
    cparams = np.ascontiguousarray(step.params, dtype=np.float64)
    cstate = np.ascontiguousarray(step.state, dtype=np.float64)
    if cstate.shape[1] == 0:
        cstate = np.zeros((n, 1))
    inputs = np.zeros((n, len(CONTROLLER_INPUTS)))
    out = np.zeros((n, step.outputs))
    block = _run_block  # entered once a block
    u_now = np.zeros(n)
    history = _history(estimator, n)
    told = time.monotonic()
    for k0 in range(0, samples, NOISE_BLOCK):
        k1 = min(k0 + NOISE_BLOCK, samples)
        if sensors.noisy:
            sensors.refill()  # the draws Sensors.read would take for these samples
        values, derivatives = reference_blocks.at_block(k0, n)
        # fmt: off
        block(k0, k1, source.dt, source.substeps, source.state, source.fstate, u_now,
              source.plant.matrix, source.fparams, source.kernel, source.stick_band, source.alive,
              source.diverged_at, source.friction_now, *scratch, sensors.noisy, sensors.sigma,
              sensors.draws, sensors.quantum, values, derivatives, arrays.kind, arrays.s,
              arrays.gains, arrays.lengths, arrays.group_of, arrays.coefficients,
              arrays.filter_params, arrays.filter_state, arrays.covariance, arrays.model_plant,
              arrays.settings, history, step.kernel.address, cparams, cstate,
              estimate_address, inputs, out, record_all, states, readings, pressures,
              source.frictions, fstates, estimates, estimated_force, commands, references,
              signals, slots)
        # fmt: on
        if progress is not None and time.monotonic() - told >= interval:
            progress(k1)
            told = time.monotonic()
    if progress is not None:
        progress(samples)
    if history.shape[0] > 0:
        _hand_over_history(estimator, arrays, samples)
    recorded: np.ndarray | None = None
    if estimator is not None:
        recorded = estimates if record_all else estimated_force
    return CompiledRun(
        commands, references, recorded, {name: signals[j] for j, name in enumerate(names)}
    )
