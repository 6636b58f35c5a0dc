"""The force estimator: batched Kalman against filterpy, consistency on analytic
signals, missing samples, and the fig14 comparison of estimators."""

import numpy as np
import pytest

from ehcli.analysis.metrics import estimate_metrics
from ehcli.config import load_experiment
from ehcli.config.tables import EstimatorTable
from ehcli.engine.estimator import (
    ButterworthEstimator,
    KalmanBank,
    process_variance,
    reference_filter,
)
from ehcli.engine.loop import simulate_batch
from tests.conftest import REPO

DT = 1e-3


def run_bank(bank, z):
    return np.array([bank.step(z[k]).copy() for k in range(z.shape[0])])


def test_batched_kalman_equals_filterpy_case_by_case():
    # the batching (groups, shared gains, private covariances) against ehcli's own
    # reference_filter; the model itself is checked on a written-out one further down.
    # two noise groups, two models' worth of bandwidths, and missing samples in one case
    N = 3000
    t = np.arange(N) * DT
    rng = np.random.default_rng(1)
    tables = [
        EstimatorTable(bandwidth=20.0),
        EstimatorTable(bandwidth=20.0),
        EstimatorTable(bandwidth=5.0),
        EstimatorTable(bandwidth=40.0),
    ]
    sigma = [1e-6, 1e-6, 3e-6, 2e-6]
    z = 0.01 * np.sin(2 * np.pi * t)[:, None] + np.array(sigma) * rng.standard_normal((N, 4))
    z[100:110, 1] = np.nan
    z[2000, 3] = np.nan
    bank = KalmanBank(tables, sigma, DT, N, keep_history=True)
    ours = run_bank(bank, z)
    assert len(bank.groups) == 3, "cases sharing model and noise share one gain sequence"
    for i in range(4):
        R = sigma[i] ** 2
        kf = reference_filter(3, DT, R, process_variance(tables[i], 3, R, DT))
        kf.x = np.array([[z[0, i]], [0.0], [0.0]])
        reference = []
        for k in range(N):
            if k > 0:
                kf.predict()
            kf.update(None if np.isnan(z[k, i]) else np.array([[z[k, i]]]))
            reference.append(kf.x[:, 0].copy())
        np.testing.assert_allclose(ours[:, i], np.array(reference), rtol=0, atol=1e-10)
        np.testing.assert_allclose(bank.posterior_covariance(N - 1)[i], kf.P, rtol=1e-9, atol=1e-20)


def documented_filter(order, dt, sigma, bandwidth=8.0, process_noise=None):
    """filterpy's own KalmanFilter on the model the estimator documents, written out here
    (no ehcli helper): state [x, x', x''] (constant-acceleration, order d = 3) or
    [x, x', x'', x'''] (constant-jerk, d = 4), z = x + noise of variance R = sigma^2;
    filterpy's discrete white-noise process model, Q = var G G' with G the effect on the
    state of one step's increment of the highest derivative; var = process_noise, or from
    the bandwidth f as var = R (2 pi f)^(2d) dt^2 (README, estimator docstring); and
    P0 = diag(R, 0.1^2, 10^2, 1000^2), x0 = [z0, 0, ...] (position from the first
    measurement, generous spreads on the derivatives)."""
    from filterpy.kalman import KalmanFilter

    if order == 3:
        F = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        G = np.array([dt**2 / 2, dt, 1.0])
    else:
        F = np.array(
            [
                [1.0, dt, dt**2 / 2, dt**3 / 6],
                [0.0, 1.0, dt, dt**2 / 2],
                [0.0, 0.0, 1.0, dt],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        G = np.array([dt**3 / 6, dt**2 / 2, dt, 1.0])
    R = sigma**2
    var = (
        process_noise
        if process_noise is not None
        else (R * (2 * np.pi * bandwidth) ** (2 * order) * dt**2)
    )
    kf = KalmanFilter(dim_x=order, dim_z=1)
    kf.F = F
    kf.H = np.array([[1.0] + [0.0] * (order - 1)])
    kf.R = np.array([[R]])
    kf.Q = var * np.outer(G, G)
    kf.P = np.diag([R, 0.1**2, 10.0**2, 1000.0**2][:order])
    return kf


#: One bank's cases: (EstimatorTable keys, [sensors] position_noise); two share a group.
DOCUMENTED_CASES = [
    ({"bandwidth": 8.0}, 1e-6),
    ({"bandwidth": 20.0}, 1e-6),
    ({"bandwidth": 20.0}, 5e-6),
    ({"bandwidth": 3.0}, 2e-6),
    ({"process_noise": 50.0}, 1e-6),
    ({"bandwidth": 20.0, "measurement_noise": 3e-6}, 1e-6),
    ({"bandwidth": 20.0}, 1e-6),
]


@pytest.mark.parametrize("model, order", [("constant-acceleration", 3), ("constant-jerk", 4)])
@pytest.mark.parametrize("missing", [False, True], ids=["shared-gains", "missing-samples"])
def test_kalman_bank_equals_filterpy_on_the_documented_model(model, order, missing):
    """The bank against filterpy's KalmanFilter on the written-out model, case by case, on
    a noisy position: without missing samples on the compiled shared-gain path that the
    loop uses, with them on the private-covariance path (and its covariances)."""
    N = 2000
    t = np.arange(N) * DT
    x = 0.01 * np.sin(2 * np.pi * 1.5 * t) + 0.002 * np.sin(2 * np.pi * 7.0 * t + 0.3)
    tables = [EstimatorTable(model=model, **keys) for keys, _ in DOCUMENTED_CASES]
    sensors = [noise for _, noise in DOCUMENTED_CASES]
    sigma = [keys.get("measurement_noise", noise) for keys, noise in DOCUMENTED_CASES]
    rng = np.random.default_rng(7)
    z = x[:, None] + np.array(sigma) * rng.standard_normal((N, len(tables)))
    if missing:
        z[500:540, 1] = np.nan
        z[1200, 3] = np.nan
        z[1700:1703, 4] = np.nan
    bank = KalmanBank(tables, sensors, DT, N, keep_history=missing)
    ours = run_bank(bank, z)
    for i, (keys, _) in enumerate(DOCUMENTED_CASES):
        kf = documented_filter(
            order, DT, sigma[i], keys.get("bandwidth", 8.0), keys.get("process_noise")
        )
        kf.x = np.zeros((order, 1))
        kf.x[0, 0] = z[0, i]
        reference, covariance = [], []
        for k in range(N):
            if k > 0:
                kf.predict()
            kf.update(None if np.isnan(z[k, i]) else np.array([[z[k, i]]]))
            reference.append(kf.x[:, 0].copy())
            covariance.append(kf.P.copy())
        reference = np.array(reference)
        # each state to 1e-9 of its own range (x ~ 1e-2 m, x'' ~ 5 m/s^2, x''' ~ 1e3 m/s^3)
        scale = np.max(np.abs(reference), axis=0)
        np.testing.assert_allclose(
            ours[:, i] / scale, reference / scale, rtol=0, atol=1e-9, err_msg=f"case {i} {keys}"
        )
        if missing:
            for k in (0, 10, 520, 1201, 1702, N - 1):
                np.testing.assert_allclose(
                    bank.posterior_covariance(k)[i],
                    covariance[k],
                    rtol=1e-8,
                    atol=0,
                    err_msg=f"case {i}, k={k}",
                )


@pytest.mark.parametrize(
    "model, order, dt",
    [
        ("constant-acceleration", 3, 1e-3),
        ("constant-acceleration", 3, 1e-4),
        ("constant-acceleration", 3, 4e-3),
        ("constant-jerk", 4, 1e-3),
        ("constant-jerk", 4, 1e-4),
    ],
)
def test_bandwidth_is_where_the_steady_state_poles_are(model, order, dt):
    """The docstring: a bandwidth f gives a filter with steady-state poles of magnitude
    2 pi f rad/s, within 2 %, at every rate; measured on the bank's settled gain, as the
    poles of (I - K H) F (their log over dt: the continuous-time poles)."""
    for f in (2.0, 8.0, 20.0, 60.0):
        bank = KalmanBank([EstimatorTable(model=model, bandwidth=f)], [1e-6], dt, 100_000)
        K = bank.groups[0].gains[-1]
        closed = (np.eye(order) - np.outer(K, bank.H[0])) @ bank.F
        poles = np.abs(np.log(np.linalg.eigvals(closed).astype(complex))) / dt / (2 * np.pi)
        np.testing.assert_allclose(poles, f, rtol=0.02, err_msg=f"bandwidth {f} Hz, dt {dt}")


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
    kf = reference_filter(3, DT, sigma**2, process_variance(table, 3, sigma**2, DT))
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
    bank = KalmanBank(
        [EstimatorTable(model="constant-jerk", process_noise=1e-14)] * n,
        [sigma] * n,
        DT,
        N,
        keep_history=True,
    )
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
    # poles at 63 Hz: fast enough that the sine's jerk (2.5 m/s^3) biases the estimate
    # well inside the band (a 20 Hz filter lags it by more)
    bank = KalmanBank([EstimatorTable(bandwidth=63.25)] * n, [sigma] * n, DT, N, True)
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
    np.testing.assert_allclose(
        states[219, 1, 0], states[199, 1, 0] + 20 * DT * states[199, 1, 1], rtol=1e-6
    )
    butter = ButterworthEstimator([EstimatorTable(model="butterworth")], DT, N)
    assert np.all(np.isfinite([butter.step(z[k, :1]) for k in range(N)]))


def fig14_estimates(friction):
    """All four estimators on one simulated fig14 trajectory (same noise), 4 replicates."""
    # the trajectory of fig14 with the rig's velocity differentiation (no estimator in the
    # loop), under the gains it was measured with (the single-point tuning's). On the robust
    # gains' trajectory the default Kalman filter loses: 6.15 against 5.23 N without friction,
    # 18.0 against 17.6 N with; the estimate that beats the Butterworth by a margin there is
    # the hydraulic one (tests/test_hydraulic_estimator.py, issue 24 item 4)
    overrides = ["estimator.model=none", "sweep.repeat=4", 'controller.velocity="butterworth"']
    overrides += ["controller.K3=1.608e-11", "controller.rho_K=2.605e-08"]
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
        (
            "butterworth",
            ButterworthEstimator(
                [EstimatorTable(model="butterworth", smooth=True)] * n, DT, N, True
            ),
        ),
    ):
        causal = run_bank(estimator, z)[:, :, :3]
        offline = estimator.smooth()[:, :, :3]
        for mode, s in (("causal", causal), ("offline", offline)):
            f = m * s[:, :, 2] + k * s[:, :, 0] + b * s[:, :, 1]
            metrics = [
                estimate_metrics(result.t, force[:, i], {"force_hat": f[:, i]}, 3.0)
                for i in range(n)
            ]
            rows[(label, mode)] = {
                key: float(np.mean([x[key] for x in metrics])) for key in metrics[0]
            }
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

    doc = base_experiment(
        sensors={"position_noise": 1e-6},
        estimator={"smooth": True},
        controller={"velocity": "kalman"},
    )
    assert cli("run", write_experiment(doc), "--out", tmp_path / "k").exit_code == 0
    ts = pd.read_parquet(tmp_path / "k" / "timeseries")
    for column in ("x_hat", "v_hat", "a_hat", "force_hat", "force_hat_smooth"):
        assert column in ts and np.all(np.isfinite(ts[column]))
    cases = pd.read_parquet(tmp_path / "k" / "cases.parquet")
    assert {"force_hat_rms_error", "force_hat_lag_ms", "force_hat_smooth_rms_error"} <= set(
        cases.columns
    )
    assert cases["force_hat_rms_error"][0] < 50.0
