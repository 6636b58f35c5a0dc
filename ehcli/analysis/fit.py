"""How well a driven run reproduces its recording: per channel rmse, NRMSE and fit %.

A driven run (:mod:`ehcli.engine.driven`) stores each recorded channel beside
the simulated one. Over the metrics window (``[metrics] start`` to the end),
on the samples where the recording has a value, for each channel ``ch`` of
:data:`FIT_CHANNELS` both are there for:

- ``rmse_<ch>`` [the channel's unit]: ``sqrt(mean((sim - rec)^2))``;
- ``nrmse_<ch>`` [-]: ``||sim - rec|| / ||rec - mean(rec)||``, the error
  against the recording's own variation (MATLAB's ``compare`` and
  ``goodnessOfFit(..., 'NRMSE')``; 0 is a perfect fit, 1 the recording's mean);
- ``fit_<ch>`` [%]: ``100 (1 - nrmse_<ch>)``, the "fit" system-identification
  tools report (100 % perfect, 0 % no better than the mean, negative worse).

As :mod:`ehcli.analysis.metrics`, each case's samples are one contiguous row
and every sum runs along it, so a case gets the same numbers in any batch.
:func:`noise_level` estimates a recorded channel's sensor noise from the
recording alone (for ``[identify] weights = "noise"``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ehcli.config.recording import RECORDED_CHANNELS

__all__ = [
    "FIT_CHANNELS",
    "FORCE_ERROR_METRICS",
    "FIT_METRIC_UNITS",
    "channel_window",
    "fit_metrics",
    "noise_level",
]

#: Channel -> (simulated column, recorded column, unit): what a driven run can be compared on.
FIT_CHANNELS: dict[str, tuple[str, str, str]] = {
    "x": ("x", RECORDED_CHANNELS["position"], "m"),
    "p_load": ("p_load", RECORDED_CHANNELS["p_load"], "Pa"),
    "p1": ("p1", RECORDED_CHANNELS["p1"], "Pa"),
    "p2": ("p2", RECORDED_CHANNELS["p2"], "Pa"),
    "x_spool": ("x_spool", RECORDED_CHANNELS["x_spool"], "m"),
}

#: Units of the fit metrics of cases.parquet (a driven run's only).
FIT_METRIC_UNITS: dict[str, str] = {
    name: unit
    for channel, (_, _, own) in FIT_CHANNELS.items()
    for name, unit in (
        (f"rmse_{channel}", own),
        (f"nrmse_{channel}", ""),
        (f"fit_{channel}", "%"),
    )
}


#: The tracking metrics of the force error: a driven run tracks nothing (its force is
#: the plant's response to a recorded command), so they are NaN there.
FORCE_ERROR_METRICS = (
    "rms_error",
    "max_error",
    "phase_lag_deg",
    "gain_ratio",
    "settled_rms_error",
    "relative_rms_error",
    "error_growth",
    "peak_error",
)


def channel_window(t: np.ndarray, recorded: np.ndarray, start: float) -> np.ndarray:
    """The samples a channel is compared on: ``t >= start`` where the recording has a value.

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s].
    recorded : ndarray, shape (samples,)
        The recorded channel (NaN = missing).
    start : float
        Start of the window [s].

    Returns
    -------
    ndarray of bool, shape (samples,)
    """
    return (t >= start) & np.isfinite(recorded)


def fit_metrics(
    t: np.ndarray, columns: Mapping[str, np.ndarray], start: float
) -> dict[str, np.ndarray]:
    """rmse, NRMSE and fit % of every channel a driven batch records both ways.

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s].
    columns : mapping of str to ndarray, shape (samples, n)
        A batch's columns: the simulated and recorded ones of :data:`FIT_CHANNELS`.
    start : float
        Start of the metrics window [s].

    Returns
    -------
    dict of str to ndarray, shape (n,)
        Keys of :data:`FIT_METRIC_UNITS` for the channels present; NaN for a
        case whose simulation is not finite, or a channel with no sample in
        the window (its recording's variation nil: NRMSE and fit NaN).
    """
    out: dict[str, np.ndarray] = {}
    for channel, (simulated, recorded, _) in FIT_CHANNELS.items():
        if simulated not in columns or recorded not in columns:
            continue
        rec = np.asarray(columns[recorded], dtype=float)[:, 0]  # every case's: one recording
        window = channel_window(t, rec, start)
        sim = np.ascontiguousarray(np.asarray(columns[simulated], dtype=float)[window].T)
        y = rec[window]
        error = sim - y  # (n, samples in the window)
        rmse = np.sqrt(np.mean(error**2, axis=1)) if y.size else np.full(sim.shape[0], np.nan)
        spread = float(np.sqrt(np.sum((y - y.mean()) ** 2))) if y.size else 0.0
        nrmse = (
            np.sqrt(np.sum(error**2, axis=1)) / spread
            if spread > 0.0
            else np.full(sim.shape[0], np.nan)
        )
        out[f"rmse_{channel}"] = rmse
        out[f"nrmse_{channel}"] = nrmse
        out[f"fit_{channel}"] = 100.0 * (1.0 - nrmse)
    return out


def noise_level(recorded: np.ndarray) -> float:
    """A recorded channel's white-noise standard deviation, from the recording alone.

    From the third differences of the samples, which remove a smooth
    signal's polynomial trend while white noise of standard deviation s
    gives them a standard deviation of ``s sqrt(20)``; their median absolute
    deviation (times 1.4826, a normal's) resists the signal's fast parts.
    Biased up where the signal moves fast between samples: a first guess, for
    weighting the channels of a fit (``ehcli identify plant`` re-weights by the
    residuals of its first fit).

    Parameters
    ----------
    recorded : ndarray, shape (samples,)
        The channel [its unit], NaN = missing.

    Returns
    -------
    float
        The noise's standard deviation [the channel's unit]; 0 for a channel
        with fewer than 8 samples or no variation at all.
    """
    y = np.asarray(recorded, dtype=float)
    d3 = np.diff(y, n=3)
    d3 = d3[np.isfinite(d3)]
    if d3.size < 4:
        return 0.0
    mad = float(np.median(np.abs(d3 - np.median(d3))))
    return 1.4826 * mad / np.sqrt(20.0)
