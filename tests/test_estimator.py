"""The force estimator: batched Kalman against filterpy, consistency on analytic
signals, missing samples, and the fig14 comparison of estimators."""

import numpy as np
import pytest

from ehcli.config import load_experiment
from ehcli.engine.estimator import (
    ButterworthEstimator,
    EstimatorTable,
    KalmanBank,
    _process_variance,
    reference_filter,
)
from ehcli.engine.loop import simulate_batch
from ehcli.analysis.metrics import estimate_metrics
from tests.conftest import REPO

DT = 1e-3


def run_bank(bank, z):
    return np.array([bank.step(z[k]).copy() for k in range(z.shape[0])])


def test_batched_kalman_equals_filterpy_case_by_case():
    # two noise groups, two models' worth of bandwidths, and missing samples in one case
    N = 3000
    t = np.arange(N) * DT
    rng = np.random.default_rng(1)
    tables = [EstimatorTable(bandwidth=20.0), EstimatorTable(bandwidth=20.0),
              EstimatorTable(bandwidth=5.0), EstimatorTable(bandwidth=40.0)]
    sigma = [1e-6, 1e-6, 3e-6, 2e-6]
    z = 0.01 * np.sin(2 * np.pi * t)[:, None] + np.array(sigma) * rng.standard_normal((N, 4))
    z[100:110, 1] = np.nan
    z[2000, 3] = np.nan
    bank = KalmanBank(tables, sigma, DT, N, keep_history=True)
    ours = run_bank(bank, z)
    assert len(bank.groups) == 3, "cases sharing model and noise share one gain sequence"
    for i in range(4):
        R = sigma[i] ** 2
        kf = reference_filter(3, DT, R, _process_variance(tables[i], 3, R, DT))
        kf.x = np.array([[z[0, i]], [0.0], [0.0]])
        reference = []
        for k in range(N):
            if k > 0:
                kf.predict()
            kf.update(None if np.isnan(z[k, i]) else np.array([[z[k, i]]]))
            reference.append(kf.x[:, 0].copy())
        np.testing.assert_allclose(ours[:, i], np.array(reference), rtol=0, atol=1e-10)
        np.testing.assert_allclose(bank.posterior_covariance(N - 1)[i], kf.P, rtol=1e-9,
                                   atol=1e-20)


def test_rts_smoother_equals_filterpy():
    from filterpy.kalman import rts_smoother

    N = 800
    t = np.arange(N) * DT
    rng = np.random.default_rng(2)
    sigma = 2e-6
    z = (0.01 * np.sin(3 * t) + sigma * rng.standard_normal(N))[:, None]
    z[300:305] = np.nan
    table = EstimatorTable(bandwidth=15.0)
    bank = KalmanBank([table], [sigma], DT, N, keep_history=True)
    filtered = run_bank(bank, z)[:, 0]
    smoothed = bank.smooth()[:, 0]
    Ps = np.array([bank.posterior_covariance(k)[0] for k in range(N)])
    kf = reference_filter(3, DT, sigma**2, _process_variance(table, 3, sigma**2, DT))
    expected, *_ = rts_smoother(filtered, Ps, np.array([kf.F] * N), np.array([kf.Q] * N))
    np.testing.assert_allclose(smoothed, expected, rtol=0, atol=1e-10)


def test_cubic_errors_are_covered_by_the_filters_own_deviation():
    # a cubic is exactly a constant-jerk trajectory; with negligible process noise the
    # filter is consistent, so its 1-sigma band holds the true error ~68% of the time
    N, n, sigma = 2000, 60, 1e-5
    t = np.arange(N) * DT
    x, v, a = 0.1 * t**3 - 0.2 * t**2 + 0.05 * t, 0.3 * t**2 - 0.4 * t + 0.05, 0.6 * t - 0.4
    rng = np.random.default_rng(0)
    z = x[:, None] + sigma * rng.standard_normal((N, n))
    bank = KalmanBank([EstimatorTable(model="constant-jerk", process_noise=1e-14)] * n,
                      [sigma] * n, DT, N, keep_history=True)
    states = run_bank(bank, z)
    cover_v, cover_a = [], []
    for k in range(500, N, 25):
        P = bank.posterior_covariance(k)
        cover_v.append(np.mean(np.abs(states[k, :, 1] - v[k]) <= np.sqrt(P[:, 1, 1])))
        cover_a.append(np.mean(np.abs(states[k, :, 2] - a[k]) <= np.sqrt(P[:, 2, 2])))
    assert 0.60 <= np.mean(cover_v) <= 0.75
    assert 0.60 <= np.mean(cover_a) <= 0.75


def test_sine_errors_stay_within_the_noise_derived_bounds():
    # a sine is not a white-jerk process: the filter's band is conservative here, so
    # the check is the bound, not the 68% coverage: 3 sigma holds the error nearly always,
    # and sigma itself follows from the measurement noise (sigma_v ~ sigma_x / T)
    N, n, sigma = 6000, 40, 1e-6
    t = np.arange(N) * DT
    w = 2 * np.pi
    x, v, a = 0.01 * np.sin(w * t), 0.01 * w * np.cos(w * t), -0.01 * w * w * np.sin(w * t)
    rng = np.random.default_rng(3)
    z = x[:, None] + sigma * rng.standard_normal((N, n))
    bank = KalmanBank([EstimatorTable(bandwidth=20.0)] * n, [sigma] * n, DT, N, True)
    states = run_bank(bank, z)
    within_v, within_a = [], []
    for k in range(1000, N, 25):
        P = bank.posterior_covariance(k)
        within_v.append(np.mean(np.abs(states[k, :, 1] - v[k]) <= 3 * np.sqrt(P[:, 1, 1])))
        within_a.append(np.mean(np.abs(states[k, :, 2] - a[k]) <= 3 * np.sqrt(P[:, 2, 2])))
        assert np.sqrt(P[0, 1, 1]) < 1e-3 and np.sqrt(P[0, 2, 2]) < 0.3
    assert np.mean(within_v) > 0.99 and np.mean(within_a) > 0.99


def test_missing_samples_are_predict_only_steps(write_experiment):
    N = 400
    t = np.arange(N) * DT
    z = (0.3 * t)[:, None].repeat(2, axis=1)
    z[200:220, 1] = np.nan
    bank = KalmanBank([EstimatorTable(bandwidth=10.0)] * 2, [1e-6] * 2, DT, N, True)
    states = run_bank(bank, z)
    assert np.all(np.isfinite(states))
    # a predict-only step moves the position on by the estimated velocity
    np.testing.assert_allclose(states[219, 1, 0], states[199, 1, 0] + 20 * DT * states[199, 1, 1],
                               rtol=1e-6)
    butter = ButterworthEstimator([EstimatorTable(model="butterworth")], DT, N)
    assert np.all(np.isfinite([butter.step(z[k, :1]) for k in range(N)]))


def fig14_estimates(friction):
    """All four estimators on one simulated fig14 trajectory (same noise), 4 replicates."""
    # the trajectory of fig14 with the rig's velocity differentiation (no estimator in the loop)
    overrides = ["estimator.model=none", "sweep.repeat=4", 'controller.velocity="butterworth"']
    if not friction:
        overrides.append("friction.model=none")
    experiment = load_experiment(REPO / "experiments/paper/fig14-c2.toml", overrides)
    result = simulate_batch(experiment.cases)
    z, force, N = result.columns["meas.x"], result.columns["force"], result.t.size
    n = z.shape[1]
    m, k, b = 24.0, 16010.0, 310.0
    sigma = experiment.cases[0].config.sensors.position_noise
    rows = {}
    for label, estimator in (
            ("kalman", KalmanBank([EstimatorTable(smooth=True)] * n, [sigma] * n, DT, N, True)),
            ("butterworth", ButterworthEstimator([EstimatorTable(model="butterworth",
                                                                 smooth=True)] * n, DT, N,
                                                 True))):
        causal = run_bank(estimator, z)[:, :, :3]
        offline = estimator.smooth()[:, :, :3]
        for mode, s in (("causal", causal), ("offline", offline)):
            f = m * s[:, :, 2] + k * s[:, :, 0] + b * s[:, :, 1]
            metrics = [estimate_metrics(result.t, force[:, i], {"force_hat": f[:, i]}, 3.0)
                       for i in range(n)]
            rows[(label, mode)] = {key: float(np.mean([x[key] for x in metrics]))
                                   for key in metrics[0]}
    return rows


@pytest.mark.parametrize("friction", [False, True], ids=["no-friction", "karnopp"])
def test_kalman_beats_paper_butterworth_on_fig14(friction):
    """On fig14's trajectory (4 replicates), the causal Kalman estimate of the force beats
    the paper's Butterworth differentiation at less lag, and the RTS smoother beats both
    causal ones. With the gains of the earlier reproduction the Karnopp case did not hold
    (Kalman 2% worse); on the retuned fig14 trajectory it does (13.5 against 13.8 N)."""
    rows = fig14_estimates(friction)
    print(rows)
    kalman, butter = rows[("kalman", "causal")], rows[("butterworth", "causal")]
    assert kalman["force_hat_rms_error"] < butter["force_hat_rms_error"]
    assert kalman["force_hat_lag_ms"] <= butter["force_hat_lag_ms"]
    smoother = rows[("kalman", "offline")]["force_hat_rms_error"]
    assert smoother < kalman["force_hat_rms_error"]
    assert smoother < butter["force_hat_rms_error"]


def test_estimates_are_recorded_and_kalman_velocity_feeds_back(write_experiment, cli, tmp_path):
    import pandas as pd

    from tests.conftest import base_experiment

    doc = base_experiment(sensors={"position_noise": 1e-6},
                          estimator={"smooth": True},
                          controller={"velocity": "kalman"})
    assert cli("run", write_experiment(doc), "--out", tmp_path / "k").exit_code == 0
    ts = pd.read_parquet(tmp_path / "k" / "timeseries")
    for column in ("x_hat", "v_hat", "a_hat", "force_hat", "force_hat_smooth"):
        assert column in ts and np.all(np.isfinite(ts[column]))
    cases = pd.read_parquet(tmp_path / "k" / "cases.parquet")
    assert {"force_hat_rms_error", "force_hat_lag_ms", "force_hat_smooth_rms_error"} <= set(
        cases.columns)
    assert cases["force_hat_rms_error"][0] < 50.0
