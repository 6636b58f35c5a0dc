"""Tracking metrics of a run, over the window ``[metrics] start`` to the end.

- ``rms_error``, ``max_error`` [N]: of ``force_ref - force``.
- ``phase_lag_deg`` [deg], ``gain_ratio`` [-]: from least-squares fits of
  ``c0 + c1 sin(w t) + c2 cos(w t)`` to the reference and to the force at the
  reference frequency; lag = phase(reference) - phase(force), wrapped to
  (-180, 180]; gain = amplitude(force) / amplitude(reference). NaN unless the
  reference is a sine with a nonzero amplitude and frequency that runs in the
  window (both NaN for a sine that starts after the run ends); the lag is NaN
  too when the force has no component at that frequency (gain below
  :data:`FLAT`: an actuator that does not move has no phase).
- ``settled_rms_error`` [N]: ``rms_error`` without the ``settle`` seconds
  after each jump of a square or step reference (the flat parts only); equal
  to ``rms_error`` for other references or ``settle = 0``.
- ``u_rms`` [V]: of the command; ``saturation_fraction`` [-]: share of
  samples with ``|u| >= u_max``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ehcli.plugin.waveforms import WaveformParams

__all__ = [
    "ESTIMATE_METRIC_UNITS",
    "FLAT",
    "METRIC_UNITS",
    "best_lag",
    "correlate_full",
    "estimate_metrics",
    "tracking_metrics",
]

METRIC_UNITS: dict[str, str] = {
    "rms_error": "N",
    "max_error": "N",
    "phase_lag_deg": "deg",
    "gain_ratio": "",
    "settled_rms_error": "N",
    "u_rms": "V",
    "saturation_fraction": "",
}
#: Metrics of the force estimate against the true force (simulation only).
ESTIMATE_METRIC_UNITS: dict[str, str] = {
    "force_hat_rms_error": "N",
    "force_hat_lag_ms": "ms",
    "force_hat_smooth_rms_error": "N",
    "force_hat_smooth_lag_ms": "ms",
}
_MAX_LAG = 0.05  # s: the alignment search spans +-50 ms
#: An amplitude at most this share of the one it is compared with is none: the
#: least-squares fit's rounding (a flat signal fits about 1e-15 of the sine).
FLAT = 1e-6


def _sine_fit(t: np.ndarray, y: np.ndarray, omega: float) -> tuple[float, float]:
    """Amplitude and phase [rad] of the component of ``y`` at ``omega`` [rad/s]."""
    basis = np.column_stack([np.ones_like(t), np.sin(omega * t), np.cos(omega * t)])
    (_, s, c), *_ = np.linalg.lstsq(basis, y, rcond=None)
    # s sin + c cos = R sin(w t + phi)
    return float(np.hypot(s, c)), float(np.arctan2(c, s))


def _settled(t: np.ndarray, force_ref: np.ndarray, kind: str, settle: float) -> np.ndarray:
    """Samples at least ``settle`` seconds after the last jump of the reference."""
    if settle <= 0.0 or kind not in ("square", "step"):
        return np.ones(t.size, dtype=bool)
    jumps = np.flatnonzero(np.diff(force_ref) != 0.0) + 1
    last_jump = np.full(t.size, -np.inf)
    last_jump[jumps] = t[jumps]
    return t - np.maximum.accumulate(last_jump) >= settle


def tracking_metrics(
    t: np.ndarray,
    force: np.ndarray,
    force_ref: np.ndarray,
    u: np.ndarray,
    u_max: float,
    start: float,
    reference: WaveformParams,
    settle: float = 0.0,
) -> dict[str, float]:
    """Metrics of one case.

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s].
    force, force_ref, u : ndarray, shape (samples,)
        Force and desired force [N], command [V].
    u_max : float
        Command limit [V].
    start : float
        Start of the metrics window [s].
    reference : ehcli.plugin.waveforms.WaveformParams
        The reference, for the frequency of the sine fit.
    settle : float
        Seconds after each jump of a square or step reference left out of
        ``settled_rms_error``.

    Returns
    -------
    dict
        Keys of :data:`METRIC_UNITS`.
    """
    window = t >= start
    tw, fw, rw, uw = t[window], force[window], force_ref[window], u[window]
    if tw.size == 0:
        return dict.fromkeys(METRIC_UNITS, np.nan)
    error = rw - fw
    finite = bool(np.all(np.isfinite(error)))
    flat = _settled(t, force_ref, reference.kind, settle)[window]
    result = {
        "rms_error": float(np.sqrt(np.mean(error**2))) if finite else np.nan,
        "max_error": float(np.max(np.abs(error))) if finite else np.nan,
        "phase_lag_deg": np.nan,
        "gain_ratio": np.nan,
        "settled_rms_error": (
            float(np.sqrt(np.mean(error[flat] ** 2))) if finite and flat.any() else np.nan
        ),
        "u_rms": float(np.sqrt(np.mean(uw**2))),
        "saturation_fraction": float(np.mean(np.abs(uw) >= u_max)),
    }
    is_sine = reference.kind == "sine" and reference.amplitude != 0.0 and reference.frequency > 0.0
    if finite and is_sine and tw.size >= 3:
        omega = 2.0 * np.pi * reference.frequency
        ref_amplitude, ref_phase = _sine_fit(tw, rw, omega)
        amplitude, phase = _sine_fit(tw, fw, omega)
        # no sine in the window (it starts after the end): neither gain nor lag
        if ref_amplitude > FLAT * abs(reference.amplitude):
            result["gain_ratio"] = amplitude / ref_amplitude
            if amplitude > FLAT * ref_amplitude:  # else a still force: no phase
                lag = np.degrees(ref_phase - phase)
                result["phase_lag_deg"] = float(-((-lag + 180.0) % 360.0 - 180.0))
    return result


def correlate_full(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``scipy.signal.correlate(a, b, "full")`` by numpy's FFT (scipy.signal takes a
    second to import).

    Parameters
    ----------
    a, b : ndarray, shape (n,) and (m,)

    Returns
    -------
    ndarray, shape (n + m - 1,)
        ``a`` convolved with ``b`` reversed: index ``m - 1 + d`` is ``sum_k a[k] b[k - d]``.
    """
    size = a.size + b.size - 1
    nfft = 1 << (size - 1).bit_length()
    product = np.fft.rfft(a, nfft) * np.fft.rfft(b[::-1], nfft)
    return np.fft.irfft(product, nfft)[:size]


def best_lag(t: np.ndarray, estimate: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """The delay [s] that best aligns ``estimate`` with ``truth``, and the rms [N] there.

    Searches whole samples in +-50 ms (at most half the record); a positive
    delay means the estimate lags: ``estimate[k]`` matches ``truth[k - d]``.
    For every delay d the mean square of the overlap is
    ``(sum a^2 + sum b^2 - 2 sum a b) / m`` over the overlapping m samples,
    the cross sums from one FFT correlation.
    """
    if t.size < 4:
        return np.nan, np.nan
    dt = t[1] - t[0]
    n = t.size
    span = min(int(round(_MAX_LAG / dt)), n // 2)
    a, b = np.asarray(estimate, float), np.asarray(truth, float)
    cross = correlate_full(a, b)  # index n - 1 + d: sum a[k] b[k-d]
    a2 = np.concatenate([[0.0], np.cumsum(a * a)])
    b2 = np.concatenate([[0.0], np.cumsum(b * b)])
    lags = np.arange(-span, span + 1)
    m = n - np.abs(lags)
    # d >= 0: a[d:] with b[:n-d]; d < 0: a[:n+d] with b[-d:]
    sum_a2 = np.where(lags >= 0, a2[n] - a2[np.maximum(lags, 0)], a2[n + np.minimum(lags, 0)])
    sum_b2 = np.where(lags >= 0, b2[n - np.maximum(lags, 0)], b2[n] - b2[-np.minimum(lags, 0)])
    mean_square = (sum_a2 + sum_b2 - 2.0 * cross[n - 1 + lags]) / m
    best = int(np.argmin(mean_square))
    return lags[best] * dt, float(np.sqrt(max(mean_square[best], 0.0)))


def estimate_metrics(
    t: np.ndarray, force: np.ndarray, columns: Mapping[str, np.ndarray], start: float
) -> dict[str, float]:
    """RMS error [N] and best-aligning lag [ms] of force_hat (and force_hat_smooth).

    Parameters
    ----------
    t, force : ndarray, shape (samples,)
        Time [s] and the true force [N].
    columns : dict of ndarray
        ``force_hat`` and, when smoothed, ``force_hat_smooth`` for this case.
    start : float
        Start of the metrics window [s].
    """
    window = t >= start
    out = {}
    for name in ("force_hat", "force_hat_smooth"):
        if name not in columns:
            continue
        estimate = columns[name][window]
        if not (np.all(np.isfinite(estimate)) and np.all(np.isfinite(force[window]))):
            # no true or measured force to compare with (a replay without a load cell)
            out[f"{name}_rms_error"] = out[f"{name}_lag_ms"] = np.nan
            continue
        out[f"{name}_rms_error"] = float(np.sqrt(np.mean((estimate - force[window]) ** 2)))
        lag, _ = best_lag(t[window], estimate, force[window])
        out[f"{name}_lag_ms"] = 1e3 * lag if np.isfinite(lag) else np.nan
    return out
