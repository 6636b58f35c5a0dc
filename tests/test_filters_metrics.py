"""Filters against scipy.signal.lfilter; metrics on analytic signals."""

import numpy as np
import pytest
from scipy import signal

from ehcli.analysis.metrics import tracking_metrics
from ehcli.plugin.filters import Differentiator, LowPass, butterworth2
from ehcli.plugin.waveforms import WaveformParams, evaluate_waveform


def test_lowpass_matches_scipy_lfilter_with_steady_state_start():
    rng = np.random.default_rng(0)
    x = 5.0 + rng.standard_normal((500, 3))
    cutoffs = np.array([20.0, 70.0, 0.0])
    lowpass = LowPass(cutoffs, 1000.0, 3)
    ours = np.array([lowpass(row) for row in x])
    for j, cutoff in enumerate(cutoffs[:2]):
        b, a = signal.butter(2, cutoff, fs=1000.0)
        expected, _ = signal.lfilter(b, a, x[:, j], zi=signal.lfilter_zi(b, a) * x[0, j])
        np.testing.assert_allclose(ours[:, j], expected, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(ours[:, 2], x[:, 2])  # cut-off 0: no filtering


@pytest.mark.parametrize("cutoff", [0.05, 1.0, 58.27, 70.0, 150.0, 400.0, 499.0])
@pytest.mark.parametrize("rate", [250.0, 1000.0, 10000.0])
def test_closed_form_butterworth_equals_scipy_butter(cutoff, rate):
    # an independent derivation: scipy's zpk route (buttap, bilinear_zpk)
    if cutoff >= rate / 2:
        pytest.skip("above Nyquist")
    b, a = butterworth2(cutoff, rate)
    b_ref, a_ref = signal.butter(2, cutoff, fs=rate)
    np.testing.assert_allclose(b, b_ref, rtol=1e-14, atol=0.0)
    np.testing.assert_allclose(a, a_ref, rtol=1e-14, atol=1e-15)


def test_differentiator_of_a_ramp_settles_on_its_slope():
    d = Differentiator(70.0, 1000.0, 1)
    out = [d(np.array([0.3 * k / 1000.0])) for k in range(200)]
    assert out[0][0] == 0.0
    np.testing.assert_allclose(out[-1], 0.3, rtol=1e-9)


def test_sine_metrics_recover_known_lag_and_gain():
    t = np.arange(0, 5, 1e-3)
    ref = WaveformParams(kind="sine", offset=1000.0, amplitude=131.0, frequency=1.0)
    force_ref, _ = evaluate_waveform("sine", 1000.0, 131.0, 1.0, 0.0, t)
    force = 1000.0 + 0.8 * 131.0 * np.sin(2 * np.pi * t - np.radians(30.0))
    u = np.where(t > 4.0, 10.0, 1.0)
    m = tracking_metrics(t, force, force_ref, u, 10.0, 1.0, ref)
    np.testing.assert_allclose(m["phase_lag_deg"], 30.0, atol=1e-9)
    np.testing.assert_allclose(m["gain_ratio"], 0.8, rtol=1e-9)
    np.testing.assert_allclose(m["max_error"], np.max(np.abs(force_ref - force)[t >= 1.0]))
    np.testing.assert_allclose(m["saturation_fraction"], 1.0 / 4.0, atol=1e-3)


def test_metrics_without_a_sine_have_nan_phase_and_gain():
    t = np.arange(0, 1, 1e-3)
    ref = WaveformParams(kind="step", offset=0.0, amplitude=100.0, start=0.5)
    m = tracking_metrics(t, np.zeros_like(t), np.ones_like(t), np.zeros_like(t), 10.0, 0.0, ref)
    assert np.isnan(m["phase_lag_deg"]) and np.isnan(m["gain_ratio"])
    assert m["rms_error"] == 1.0


def test_lag_correlation_equals_scipy_correlate():
    # the short circular FFT against scipy's direct full correlation, at every lag kept
    from ehcli.analysis.metrics import correlate_lags

    rng = np.random.default_rng(1)
    for n, span in ((4, 2), (5, 2), (1000, 50), (1023, 511), (9001, 50)):
        a, b = rng.standard_normal((3, n)), rng.standard_normal((3, n))
        found = correlate_lags(a, b, span)
        for row in range(3):
            full = signal.correlate(a[row], b[row], mode="full", method="direct")
            expected = full[n - 1 - span : n + span]
            np.testing.assert_allclose(found[row], expected, rtol=0, atol=1e-10 * n)


def test_best_lag_equals_a_direct_search():
    from ehcli.analysis.metrics import best_lag

    rng = np.random.default_rng(4)
    t = np.arange(3000) * 1e-3
    truth = 100 * np.sin(2 * np.pi * t) + rng.normal(0, 5, t.size)
    for shift in (-12, 0, 7):
        estimate = np.roll(truth, shift) + rng.normal(0, 3, t.size)
        direct = []
        for d in range(-50, 51):
            a, b = (estimate[d:], truth[: t.size - d]) if d >= 0 else (estimate[:d], truth[-d:])
            direct.append((np.sqrt(np.mean((a - b) ** 2)), d))
        rms, d = min(direct)
        lag, found_rms = best_lag(t, estimate, truth)
        assert round(lag * 1e3) == d == shift
        assert found_rms == pytest.approx(rms, rel=1e-9)


def test_a_batch_gives_the_single_cases_metrics():
    # every metric of 150 varied cases (three chunks) computed together, against each
    # case on its own, and the rms and the lag against direct numpy formulas
    from ehcli.analysis.metrics import best_lag, estimate_metrics

    rng = np.random.default_rng(7)
    t = np.arange(0, 3, 1e-3)
    n = 150
    amplitudes = rng.uniform(50, 150, n)
    frequencies = np.where(np.arange(n) % 3 == 0, 2.0, 1.0)
    kinds = ["square" if j % 5 == 0 else "sine" for j in range(n)]
    refs = [
        WaveformParams(kind=k, offset=1000.0, amplitude=a, frequency=f)
        for k, a, f in zip(kinds, amplitudes, frequencies, strict=True)
    ]
    force_ref = np.column_stack(
        [evaluate_waveform(r.kind, 1000.0, r.amplitude, r.frequency, 0.0, t)[0] for r in refs]
    )
    shift = rng.integers(-30, 30, n)
    force = np.column_stack([np.roll(force_ref[:, j], shift[j]) for j in range(n)])
    force += rng.normal(0, 5, force.shape)
    force[:, 4] = np.nan  # a case that does not finish: NaN metrics, the others unchanged
    u = rng.normal(0, 4, force.shape)
    u_max = rng.uniform(5, 10, n)
    hat = force_ref + rng.normal(0, 3, force.shape)
    batch = tracking_metrics(t, force, force_ref, u, u_max, 0.5, refs, settle=0.05)
    estimated = estimate_metrics(t, force, {"force_hat": hat}, 0.5)
    window = t >= 0.5
    for j in range(n):
        one = tracking_metrics(
            t, force[:, j], force_ref[:, j], u[:, j], u_max[j], 0.5, refs[j], 0.05
        )
        alone = estimate_metrics(t, force[:, j], {"force_hat": hat[:, j]}, 0.5)
        for key, value in {**one, **alone}.items():
            together = {**batch, **estimated}[key][j]
            # bit for bit: a case's numbers do not depend on the cases beside it
            np.testing.assert_array_equal(together, value, err_msg=key)
        if j == 4:
            assert np.isnan(batch["rms_error"][j]) and np.isnan(estimated["force_hat_lag_ms"][j])
            continue
        error = (force_ref - force)[window, j]
        assert batch["rms_error"][j] == pytest.approx(np.sqrt(np.mean(error**2)), rel=1e-12)
    lag, _ = best_lag(t, force, force_ref)
    finite = np.isfinite(lag)
    assert finite.sum() == n - 1
    alone = [best_lag(t, force[:, j], force_ref[:, j])[0] for j in range(n)]
    np.testing.assert_array_equal(lag, alone)
    # the roll found again, to a sample (the noise blurs the lowest amplitudes' minimum)
    assert np.max(np.abs(np.round(lag[finite] * 1e3) - shift[finite])) <= 1
