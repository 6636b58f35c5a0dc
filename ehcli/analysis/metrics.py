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
- ``relative_rms_error`` [-]: ``rms_error`` over the reference's own rms
  about its mean in the window (1 is the error of a force held at the
  reference's mean); NaN for a reference constant in the window.
- ``error_growth`` [-]: the force error's rms over the window's last quarter
  over that of its first quarter (above 1: the error envelope grows).
- ``peak_error`` [N]: the largest ``|force_ref - force|`` of the whole run,
  the transient before the window included.

A loop that runs away is told by the last five (:mod:`ehcli.analysis.stability`).

Every function takes one case (arrays of shape ``(samples,)``, floats back)
or a batch of them (``(samples, n)``, arrays of shape ``(n,)`` back). A batch
is computed in chunks of :data:`CHUNK` cases, each case's samples one
contiguous row, and every sum runs along a row: a case gets the same numbers
whatever cases share its batch, at a fraction of the calls of one at a time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ehcli.plugin.waveforms import WaveformParams

__all__ = [
    "CHUNK",
    "ESTIMATE_METRIC_UNITS",
    "FLAT",
    "METRIC_UNITS",
    "best_lag",
    "correlate_lags",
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
    "relative_rms_error": "",
    "error_growth": "",
    "peak_error": "N",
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
#: Cases a batch's metrics take at a time (a chunk of 10 s at 1 kHz is 5 MB a signal).
CHUNK = 64


def _rows(values: np.ndarray, window: np.ndarray, columns: slice) -> np.ndarray:
    """The window of some cases, one contiguous row a case: shape (cases, window)."""
    return np.ascontiguousarray(values[window, columns].T)


def _batch(*arrays: np.ndarray) -> tuple[bool, list[np.ndarray]]:
    """Whether the arrays are one case, and each as (samples, n)."""
    one = np.ndim(arrays[0]) == 1
    return one, [np.asarray(a, dtype=float).reshape(len(a), -1) for a in arrays]


def _sine_fit(projection: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Amplitude and phase [rad] of the component at ``w`` of each row of ``y``.

    ``projection`` is the pseudo-inverse (3, window) of the basis [1, sin(w t),
    cos(w t)]: the least-squares coefficients are its rows' dot products with
    ``y`` (cases, window), each summed along its own row, so that a case's
    numbers do not depend on the cases beside it (a solve with many right-hand
    sides does, in the last bits).
    """
    s = np.sum(y * projection[1], axis=1)
    c = np.sum(y * projection[2], axis=1)
    # s sin + c cos = R sin(w t + phi)
    return np.hypot(s, c), np.arctan2(c, s)


def _settled(t: np.ndarray, force_ref: np.ndarray, settle: float) -> np.ndarray:
    """Per row of ``force_ref`` (cases, samples): samples at least ``settle`` seconds
    after its last jump."""
    jumps = np.diff(force_ref, axis=1) != 0.0
    last_jump = np.where(jumps, t[1:], -np.inf)
    last_jump = np.concatenate([np.full((len(force_ref), 1), -np.inf), last_jump], axis=1)
    return t - np.maximum.accumulate(last_jump, axis=1) >= settle


def _root_mean_square(values: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.sqrt(np.mean(values**2, axis=axis))


def tracking_metrics(
    t: np.ndarray,
    force: np.ndarray,
    force_ref: np.ndarray,
    u: np.ndarray,
    u_max: float | np.ndarray,
    start: float,
    reference: WaveformParams | Sequence[WaveformParams],
    settle: float = 0.0,
) -> dict[str, float] | dict[str, np.ndarray]:
    """Metrics of one case, or of a batch of cases that share the metrics window.

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s].
    force, force_ref, u : ndarray, shape (samples,) or (samples, n)
        Force and desired force [N], command [V].
    u_max : float or ndarray, shape (n,)
        Command limit [V].
    start : float
        Start of the metrics window [s].
    reference : WaveformParams, or a sequence of n
        The reference, for the frequency of the sine fit.
    settle : float
        Seconds after each jump of a square or step reference left out of
        ``settled_rms_error``.

    Returns
    -------
    dict
        Keys of :data:`METRIC_UNITS`: floats for one case, arrays (n,) for a batch.
    """
    one, (force, force_ref, u) = _batch(force, force_ref, u)
    n = force.shape[1]
    references = [reference] * n if isinstance(reference, WaveformParams) else list(reference)
    limits = np.broadcast_to(np.asarray(u_max, dtype=float), (n,))
    out = {key: np.full(n, np.nan) for key in METRIC_UNITS}
    window = t >= start
    tw = t[window]
    if tw.size:
        for first in range(0, n, CHUNK):
            cases = slice(first, min(first + CHUNK, n))
            _tracking_chunk(out, cases, t, window, force, force_ref, u, limits, references, settle)
    if one:
        return {key: float(values[0]) for key, values in out.items()}
    return out


def _tracking_chunk(out, cases, t, window, force, force_ref, u, limits, references, settle):
    """:func:`tracking_metrics` of the cases ``cases`` into ``out``'s rows."""
    tw = t[window]
    fw, rw, uw = (_rows(a, window, cases) for a in (force, force_ref, u))
    error = rw - fw
    finite = np.all(np.isfinite(error), axis=1)
    out["rms_error"][cases] = np.where(finite, _root_mean_square(error), np.nan)
    out["max_error"][cases] = np.where(finite, np.max(np.abs(error), axis=1), np.nan)
    out["u_rms"][cases] = _root_mean_square(uw)
    out["saturation_fraction"][cases] = np.mean(np.abs(uw) >= limits[cases, None], axis=1)
    # the reference's rms about its own mean: the error of a force held at that mean
    spread = _root_mean_square(rw - np.mean(rw, axis=1, keepdims=True))
    varies = spread > FLAT * np.max(np.abs(rw), axis=1)
    out["relative_rms_error"][cases] = np.where(
        finite & varies, out["rms_error"][cases] / np.where(varies, spread, 1.0), np.nan
    )
    quarter = error.shape[1] // 4
    if quarter:
        first, last = (
            _root_mean_square(part) for part in (error[:, :quarter], error[:, -quarter:])
        )
        out["error_growth"][cases] = np.where(
            finite & (first > 0.0), last / np.where(first > 0.0, first, 1.0), np.nan
        )
    whole = np.ones(t.size, dtype=bool)
    full_error = _rows(force_ref, whole, cases) - _rows(force, whole, cases)
    out["peak_error"][cases] = np.where(
        np.all(np.isfinite(full_error), axis=1), np.max(np.abs(full_error), axis=1), np.nan
    )
    chosen = references[cases]
    # the flat parts: only a square or a step has jumps to leave out
    jumpy = np.array([r.kind in ("square", "step") for r in chosen]) & (settle > 0.0)
    flat = np.ones(error.shape, dtype=bool)
    if jumpy.any():
        flat[jumpy] = _settled(t, np.ascontiguousarray(force_ref[:, cases].T[jumpy]), settle)[
            :, window
        ]
    counted = flat.sum(axis=1)
    if jumpy.any():
        squares = np.where(flat, error**2, 0.0).sum(axis=1)
        settled = np.sqrt(squares / np.maximum(counted, 1))
    else:  # every sample counts: the rms error itself
        settled = out["rms_error"][cases]
    out["settled_rms_error"][cases] = np.where(finite & (counted > 0), settled, np.nan)
    # gain and lag at the reference's frequency: one pseudo-inverse of the basis a frequency
    frequencies = np.array([r.frequency if _is_sine(r) else np.nan for r in chosen])
    if tw.size < 3:
        return
    for frequency in np.unique(frequencies[np.isfinite(frequencies) & finite]):
        rows = np.flatnonzero((frequencies == frequency) & finite)
        omega = 2.0 * np.pi * frequency
        basis = np.column_stack([np.ones_like(tw), np.sin(omega * tw), np.cos(omega * tw)])
        projection = np.linalg.pinv(basis)
        ref_amplitude, ref_phase = _sine_fit(projection, rw[rows])
        amplitude, phase = _sine_fit(projection, fw[rows])
        declared = np.abs([chosen[j].amplitude for j in rows])
        # no sine in the window (it starts after the end): neither gain nor lag
        present = ref_amplitude > FLAT * declared
        moving = present & (amplitude > FLAT * ref_amplitude)  # else a still force: no phase
        lag = np.degrees(ref_phase - phase)
        at = np.arange(cases.start, cases.stop)[rows]
        out["gain_ratio"][at] = np.where(
            present, amplitude / np.where(present, ref_amplitude, 1.0), np.nan
        )
        out["phase_lag_deg"][at] = np.where(moving, -((-lag + 180.0) % 360.0 - 180.0), np.nan)


def _is_sine(reference: WaveformParams) -> bool:
    return reference.kind == "sine" and reference.amplitude != 0.0 and reference.frequency > 0.0


def _fast_length(size: int) -> int:
    """The smallest 2^a 3^b 5^c >= size: a length pocketfft transforms fast."""
    best = 1 << (size - 1).bit_length()
    five = 1
    while five < best:
        three = five
        while three < best:
            two = three
            while two < size:
                two *= 2
            best = min(best, two)
            three *= 3
        five *= 5
    return best


def correlate_lags(a: np.ndarray, b: np.ndarray, span: int) -> np.ndarray:
    """Cross sums ``sum_k a[k] b[k - d]`` for d = -span..span, per row, by FFT.

    Parameters
    ----------
    a, b : ndarray, shape (rows, samples)
    span : int
        Largest |d|, below ``samples``.

    Returns
    -------
    ndarray, shape (rows, 2 span + 1)
        Column ``span + d`` is delay d (``scipy.signal.correlate(a, b)[samples - 1 + d]``).

    Notes
    -----
    A circular correlation of length L >= samples + span equals the linear one
    for |d| <= span (the wrapped terms meet the zero padding): about half the
    length of the full correlation's FFT.
    """
    samples = a.shape[1]
    size = _fast_length(samples + span)
    product = np.fft.rfft(a, size, axis=1) * np.conj(np.fft.rfft(b, size, axis=1))
    circular = np.fft.irfft(product, size, axis=1)  # index d mod size: sum a[k] b[k - d]
    return np.concatenate([circular[:, size - span :], circular[:, : span + 1]], axis=1)


def best_lag(
    t: np.ndarray, estimate: np.ndarray, truth: np.ndarray
) -> tuple[float, float] | tuple[np.ndarray, np.ndarray]:
    """The delay [s] that best aligns ``estimate`` with ``truth``, and the rms [N] there.

    Searches whole samples in +-50 ms (at most half the record); a positive
    delay means the estimate lags: ``estimate[k]`` matches ``truth[k - d]``.
    For every delay d the mean square of the overlap is
    ``(sum a^2 + sum b^2 - 2 sum a b) / m`` over the overlapping m samples,
    the cross sums from one FFT correlation. NaN where a signal is not finite.

    Parameters
    ----------
    t : ndarray, shape (samples,)
    estimate, truth : ndarray, shape (samples,) or (samples, n)

    Returns
    -------
    lag, rms : floats, or ndarrays of shape (n,) for a batch
    """
    one, (estimate, truth) = _batch(estimate, truth)
    n_cases = estimate.shape[1]
    lag, rms = np.full(n_cases, np.nan), np.full(n_cases, np.nan)
    if t.size >= 4:
        every = np.ones(t.size, dtype=bool)
        for first in range(0, n_cases, CHUNK):
            cases = slice(first, min(first + CHUNK, n_cases))
            found = _best_lag_rows(t, _rows(estimate, every, cases), _rows(truth, every, cases))
            lag[cases], rms[cases] = found
    if one:
        return float(lag[0]), float(rms[0])
    return lag, rms


def _best_lag_rows(t: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`best_lag` of rows of estimates ``a`` and truths ``b`` (rows, samples)."""
    dt = t[1] - t[0]
    n = t.size
    span = min(int(round(_MAX_LAG / dt)), n // 2)
    cross = correlate_lags(a, b, span)  # column span + d: sum a[k] b[k-d]
    zero = np.zeros((len(a), 1))
    a2 = np.concatenate([zero, np.cumsum(a * a, axis=1)], axis=1)
    b2 = np.concatenate([zero, np.cumsum(b * b, axis=1)], axis=1)
    lags = np.arange(-span, span + 1)
    m = n - np.abs(lags)
    # d >= 0: a[d:] with b[:n-d]; d < 0: a[:n+d] with b[-d:]
    ahead, behind = np.maximum(lags, 0), np.minimum(lags, 0)
    sum_a2 = np.where(lags >= 0, a2[:, [n]] - a2[:, ahead], a2[:, n + behind])
    sum_b2 = np.where(lags >= 0, b2[:, n - ahead], b2[:, [n]] - b2[:, -behind])
    mean_square = (sum_a2 + sum_b2 - 2.0 * cross) / m
    best = np.argmin(mean_square, axis=1)
    lowest = mean_square[np.arange(len(a)), best]
    found = np.all(np.isfinite(mean_square), axis=1)  # NaN for a row that is not finite
    return np.where(found, lags[best] * dt, np.nan), np.sqrt(np.maximum(lowest, 0.0))


def estimate_metrics(
    t: np.ndarray, force: np.ndarray, columns: Mapping[str, np.ndarray], start: float
) -> dict[str, float] | dict[str, np.ndarray]:
    """RMS error [N] and best-aligning lag [ms] of force_hat (and force_hat_smooth).

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s].
    force : ndarray, shape (samples,) or (samples, n)
        The true force [N].
    columns : dict of ndarray
        ``force_hat`` and, when smoothed, ``force_hat_smooth``, shaped as ``force``.
    start : float
        Start of the metrics window [s].

    Returns
    -------
    dict
        Keys of :data:`ESTIMATE_METRIC_UNITS` for the estimates given: floats
        for one case, arrays (n,) for a batch.
    """
    one, (force,) = _batch(force)
    n_cases = force.shape[1]
    window = t >= start
    out = {}
    for name in ("force_hat", "force_hat_smooth"):
        if name not in columns:
            continue
        estimate = np.asarray(columns[name], dtype=float).reshape(force.shape)
        error, lag = np.full(n_cases, np.nan), np.full(n_cases, np.nan)
        for first in range(0, n_cases, CHUNK):
            cases = slice(first, min(first + CHUNK, n_cases))
            a, b = _rows(estimate, window, cases), _rows(force, window, cases)
            # NaN where there is no true or measured force to compare with (a
            # replay without a load cell)
            rows = np.flatnonzero(np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1))
            at = rows + first
            error[at] = _root_mean_square(a[rows] - b[rows])
            if rows.size and window.sum() >= 4:
                lag[at] = _best_lag_rows(t[window], a[rows], b[rows])[0]
        out[f"{name}_rms_error"], out[f"{name}_lag_ms"] = error, 1e3 * lag
    if one:
        return {key: float(values[0]) for key, values in out.items()}
    return out
