"""C2 (eq. 26) tracks the paper's 1 Hz sine without friction.

Checked against the paper's reported behaviour (Fig. 14: C2 tracks, with some
phase lag), with the tuned gains of experiments/paper/fig14-c2.toml.
"""

import numpy as np

from ehcli.analysis.metrics import tracking_metrics
from ehcli.config import load_experiment
from ehcli.engine.loop import simulate_batch
from tests.conftest import REPO


def test_c2_tracks_1hz_sine_without_friction():
    experiment = load_experiment(
        REPO / "experiments/paper/fig14-c2.toml", ["friction.model=none", "experiment.duration=6.0"]
    )
    result = simulate_batch(experiment.cases)
    case = experiment.cases[0].config
    m = tracking_metrics(
        result.t,
        result.columns["force"][:, 0],
        result.columns["force_ref"][:, 0],
        result.columns["u"][:, 0],
        10.0,
        case.metrics.start,
        case.reference,
    )
    print(f"\nC2 without friction: {m}")
    # unstable or untuned loops give errors of thousands of newtons and lags of tens of degrees
    assert m["rms_error"] < 0.15 * 131.0
    assert abs(m["phase_lag_deg"]) < 10.0
    assert 0.85 < m["gain_ratio"] < 1.2
    assert m["saturation_fraction"] == 0.0


def test_adaptation_moves_towards_true_cancelling_gains():
    # true gains a / (c sqrt(Ps -+ P_L)) at P_L = 1000 N / A: 7.0e-4 s and 5.1e-4 s;
    # both start 15% low and must end closer to their true values
    experiment = load_experiment(
        REPO / "experiments/paper/fig14-c2.toml", ["friction.model=none", "experiment.duration=8.0"]
    )
    result = simulate_batch(experiment.cases)
    p_load = 1000.0 / 3.2673e-4
    true_pos = 1.513e10 / (8.0e9 * np.sqrt(1.0344e7 - p_load))
    true_neg = 1.513e10 / (8.0e9 * np.sqrt(1.0344e7 + p_load))
    final_pos = result.columns["ctrl.Ka_pos"][-1, 0]
    final_neg = result.columns["ctrl.Ka_neg"][-1, 0]
    assert abs(final_pos - true_pos) < abs(6.0e-4 - true_pos)
    assert abs(final_neg - true_neg) < abs(4.5e-4 - true_neg)
