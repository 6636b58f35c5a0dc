"""The hydraulic estimator ([estimator] model = "hydraulic", docs/model.md section 6).

Checked against an extended Kalman filter written out here from the documented
equations (scipy's solve_ivp for the state's prediction, scipy's expm for the
transition, filterpy's KalmanFilter for the covariance and the update); the
item of issue 24 (the in-loop force estimate against the best Butterworth
differentiation on fig14); the flow gains it finds; a replay of an exported
run giving the same estimates; and what `ehcli validate` refuses.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import reproduction as claims
import tomli_w
from conftest import REPO, base_experiment

from ehcli.config import load_experiment
from ehcli.config.tables import EstimatorTable, SensorsTable
from ehcli.engine.hydraulic_estimator import HydraulicEstimator
from ehcli.engine.loop import simulate_batch
from ehcli.plugin.plant_params import PRESETS, PlantParams

FIG14 = REPO / "experiments/paper/fig14-c2.toml"
NOISY = {"position_noise": 1.0e-6, "pressure_noise": 2.0e4, "spool_noise": 1.0e-7}


# --- an independent EKF on the documented model ------------------------------------


def documented_rhs(s, u, p, vf):
    """The 9 states' derivatives, from the module docstring and docs/model.md section 6
    (x, v, P_L, x_spool, d, theta+, theta-, F_c, sigma; only the first four move)."""
    x, v, pl, xs, d, tp, tn, fc, sigma = s
    u = np.clip(u, -p["u_max"], p["u_max"])
    if xs >= 0:
        drop, c = (p["Ps"] - pl if xs > 0 else p["Ps"]), tp * p["c_pos"]
    else:
        drop, c = p["Ps"] + pl, tn * p["c_neg"]
    drop = max(drop, p["eps"])
    friction = d + fc * np.tanh(v / vf) + sigma * v
    return np.array(
        [
            v,
            (-p["k"] * x - p["b"] * v + p["A"] * pl - friction) / p["m"],
            -p["a"] * v - p["lam"] * pl + c * np.sqrt(drop) * xs,
            (-xs + p["K"] * u) / p["tau"],
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ]
    )


def documented_jacobian(s, p, vf):
    """d(s')/ds of :func:`documented_rhs`, written out by hand."""
    x, v, pl, xs, d, tp, tn, fc, sigma = s
    J = np.zeros((9, 9))
    th = np.tanh(v / vf)
    J[0, 1] = 1.0
    J[1, :] = (
        np.array(
            [
                -p["k"],
                -p["b"] - fc * (1 - th**2) / vf - sigma,
                p["A"],
                0.0,
                -1.0,
                0.0,
                0.0,
                -th,
                -v,
            ]
        )
        / p["m"]
    )
    positive = xs >= 0
    drop = p["Ps"] - pl if positive else p["Ps"] + pl
    theta, c0 = (tp, p["c_pos"]) if positive else (tn, p["c_neg"])
    root = np.sqrt(max(drop, p["eps"]))
    J[2, 1] = -p["a"]
    J[2, 2] = -p["lam"] - (theta * c0 * abs(xs) / (2 * root) if drop > p["eps"] else 0.0)
    J[2, 3] = theta * c0 * root
    J[2, 5 if positive else 6] = c0 * root * xs
    J[3, 3] = -1.0 / p["tau"]
    return J


def reference_estimates(z, u, table, sensors, dt):
    """The documented EKF with filterpy: z (N, 3) readings, u (N,) commands (u[k] held
    over the period after sample k). Returns x, v, a, friction (N, 4)."""
    from filterpy.kalman import KalmanFilter
    from scipy.integrate import solve_ivp
    from scipy.linalg import expm

    p = PRESETS["alleyne2000"]
    vf = table.friction_velocity
    R = np.array([sensors.position_noise, sensors.pressure_noise, sensors.spool_noise]) ** 2
    qc = np.zeros(9)
    qc[2], qc[4] = table.flow_noise**2, table.force_noise**2
    qc[5] = qc[6] = table.flow_gain_noise**2
    qc[7], qc[8] = table.friction_noise**2, table.viscous_noise**2
    Qc = np.diag(qc)
    kf = KalmanFilter(dim_x=9, dim_z=3)
    H = np.zeros((3, 9))
    H[0, 0] = H[1, 2] = H[2, 3] = 1.0
    # the first sample: the state from the readings; spreads 0.1 m/s, 100 N, 0.5, 100 N,
    # 1000 N s/m on what no sensor reads
    kf.x = np.array([z[0, 0], 0.0, z[0, 1], z[0, 2], 0.0, 1.0, 1.0, 0.0, 0.0])[:, None]
    kf.P = np.diag([R[0], 0.1**2, R[1], R[2], 100.0**2, 0.5**2, 0.5**2, 100.0**2, 1000.0**2])
    out = []
    for k in range(z.shape[0]):
        if k > 0:
            s0 = kf.x[:, 0].copy()
            Phi = expm(documented_jacobian(s0, p, vf) * dt)
            kf.F = Phi
            kf.Q = 0.5 * dt * (Phi @ Qc @ Phi.T + Qc)
            kf.predict()  # P = F P F' + Q (its x = F x is replaced below)
            held = u[k - 1]
            flow = solve_ivp(
                lambda t, s, held=held: documented_rhs(s, held, p, vf),
                (0.0, dt),
                s0,
                method="DOP853",
                rtol=1e-11,
                atol=np.abs(s0) * 1e-13 + 1e-18,
            )
            kf.x = flow.y[:, -1:].copy()
            seen = ~np.isnan(z[k])
            if seen.any():
                kf.update(z[k, seen][:, None], R=np.diag(R[seen]), H=H[seen])
        s = kf.x[:, 0]
        friction = s[4] + s[7] * np.tanh(s[1] / vf) + s[8] * s[1]
        a = (p["A"] * s[2] - p["k"] * s[0] - p["b"] * s[1] - friction) / p["m"]
        out.append([s[0], s[1], a, friction])
    return np.array(out)


@pytest.mark.parametrize("friction", ["none", "karnopp-stribeck"])
def test_the_filter_equals_a_written_out_ekf(friction):
    """The compiled filter against the documented EKF run by scipy and filterpy, on a
    simulated C2 run (noise on; with Karnopp friction through a velocity reversal), with
    missing pressure and spool readings on some samples. The compiled filter's RK4 and
    4th-order transition are taken fine enough (40 substeps) that what is left is the
    reference's own integration tolerance."""
    doc = base_experiment(
        experiment={"duration": 0.7, "substeps": 40},
        sensors=NOISY,
        friction={"model": friction},
        metrics={"start": 0.0},
        # with the friction fed forward the piston sticks at 0.45 s and slips back at 0.63 s
        controller={"friction_feedforward": True, "feedforward_velocity": "desired-sign"},
    )
    cases = load_experiment_doc(doc)
    result = simulate_batch(cases)
    first, last = 430, 700  # the sine's first reversal of the velocity
    z = np.column_stack(
        [result.columns[f"meas.{name}"][:last, 0] for name in ("x", "p_load", "x_spool")]
    )
    z[first + 20 : first + 30, 1] = np.nan  # a pressure missing
    z[first + 200 :, 2] = np.nan  # the spool no longer read
    u = result.columns["u"][:last, 0]
    table, sensors = EstimatorTable(model="hydraulic"), SensorsTable(**NOISY)
    plant = PlantParams.from_cases([PRESETS["alleyne2000"]])
    ours = HydraulicEstimator([table], [sensors], plant, 1e-3, 40)
    # both filters start at sample `first`, from the same readings
    estimates = np.array(
        [
            ours.step(z[k, :1], z[k, 1:2], z[k, 2:], u[k - 1 : k] if k > first else np.zeros(1))[
                0, :4
            ].copy()
            for k in range(first, last)
        ]
    )
    reference = reference_estimates(z[first:], np.r_[u[first:]], table, sensors, 1e-3)
    velocity = result.columns["v"][first:last, 0]
    assert velocity.max() > 0 > velocity.min(), "the window holds a reversal"
    scales = {"x": 1e-10, "v": 1e-7, "a": 1e-4, "friction": 2e-3}  # m, m/s, m/s^2, N
    for j, (name, tolerance) in enumerate(scales.items()):
        np.testing.assert_allclose(
            estimates[:, j], reference[:, j], rtol=0, atol=tolerance, err_msg=name
        )


def load_experiment_doc(doc):
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "exp.toml"
        path.write_text(tomli_w.dumps(doc))
        return load_experiment(path).cases


# --- issue 24, item 4: against the paper's Butterworth differentiation ------------

#: (overrides, the Butterworth's best cut-off on that run [Hz]), found by the search
#: above at 5 Hz steps from 30 to 100 Hz (docs/model.md section 6 gives the numbers)
ITEM_4 = {
    "no friction": (["friction.model=none"], 70.0),
    "no friction, the plant 10-20 % off the model": (
        [
            "friction.model=none",
            "plant.a=1.2104e10",
            "plant.c_neg=6.4e9",
            "plant.Ps=9.31e6",
            "estimator.plant.a=1.513e10",
            "estimator.plant.c_neg=8e9",
            "estimator.plant.Ps=1.0344e7",
        ],
        70.0,
    ),
    "karnopp friction": ([], 40.0),
}


@pytest.mark.parametrize("name", list(ITEM_4))
def test_the_force_estimate_beats_the_best_butterworth_on_fig14(name):
    """Issue 24, item 4: on fig14 (4 replicates, metrics from 5 s), the in-loop hydraulic
    estimate's rms error is at most 0.85 of the paper's Butterworth differentiation at its
    best cut-off within 30-100 Hz, the Butterworth run on the same run's position readings.
    Measured: 1.16 against 2.93 N (0.40) without friction; 1.09 against 2.79 N with the
    plant's bulk modulus and c_neg 20 % and its supply pressure 10 % below the model's;
    3.18 against 10.0 N with Karnopp friction, which it does not take for force."""
    overrides, best_cutoff = ITEM_4[name]
    out = claims.claim_force_estimate(REPO / "experiments" / "paper", overrides)
    print(out)
    assert out["butterworth_cutoff"] == best_cutoff, out["butterworth_all"]
    assert out["ratio"] <= 0.85 and out["holds"]


def test_the_filter_finds_the_valves_flow_gains():
    """Told c_neg = 8e9 while the valve's is 6e9 (and c_pos right), the filter's flow gains
    end within 2 % of the valve's: the paper's switched adaptation, in the estimator."""
    experiment = load_experiment(
        FIG14,
        [
            "estimator.model=hydraulic",
            "friction.model=none",
            "plant.c_neg=6e9",
            "estimator.plant.c_neg=8e9",
        ],
    )
    result = simulate_batch(experiment.cases)
    assert result.columns["c_neg_hat"][-1, 0] == pytest.approx(6e9, rel=0.02)
    assert result.columns["c_pos_hat"][-1, 0] == pytest.approx(8e9, rel=0.02)
    assert result.columns["c_neg_hat"][0, 0] == 8e9  # it started from the model's


def test_a_replay_of_an_exported_run_gives_the_same_estimates(write_experiment, cli, tmp_path):
    """The recorded command drives the model in a replay: the exported sensors and command
    of a simulated run give its in-loop estimates to the bit."""
    import tomllib

    doc = base_experiment(
        sensors=NOISY,
        estimator={"model": "hydraulic"},
        friction={"model": "karnopp-stribeck"},
        controller={"friction_feedforward": True, "feedforward_velocity": "desired-sign"},
    )
    assert cli("run", write_experiment(doc, "sim.toml"), "--out", tmp_path / "sim").exit_code == 0
    exported = cli("export", tmp_path / "sim", "--case", 0, "-o", tmp_path / "case0.parquet")
    replay = dict(doc, replay=tomllib.loads(exported.output.split("\n", 1)[1])["replay"])
    replay["experiment"] = {**doc["experiment"], "source": "replay"}
    del replay["experiment"]["duration"]
    out = cli("run", write_experiment(replay, "replay.toml"), "--out", tmp_path / "replay")
    assert out.exit_code == 0, out.output
    simulated = pd.read_parquet(tmp_path / "sim" / "timeseries")
    replayed = pd.read_parquet(tmp_path / "replay" / "timeseries")
    for column in ("x_hat", "v_hat", "force_hat", "friction_hat", "c_pos_hat", "c_neg_hat"):
        np.testing.assert_array_equal(replayed[column], simulated[column], err_msg=column)
    assert np.all(np.isfinite(simulated["friction_hat"]))


@pytest.mark.parametrize(
    "change, fragments",
    [
        ({"estimator": {"model": "hydraulic", "smooth": True}}, ["[estimator] smooth"]),
        ({"estimator": {"model": "hydraulic", "plant": {"m": 3.0}}}, ["[estimator] plant.m"]),
        (
            {"estimator": {"model": "hydraulic", "friction_velocity": 0.0}},
            ["[estimator] friction_velocity", "greater than 0"],
        ),
        ({"replay": {"u": None}}, ["[replay] u", "not mapped", "valve command"]),
        ({"replay": {"position": None}}, ["[replay] position", "not mapped"]),
        ({"replay": {"p_load": None}}, ["[replay] p_load", "load pressure"]),
    ],
)
def test_what_cannot_run_is_refused(change, fragments, cli, tmp_path, write_experiment):
    """`ehcli validate`: one line naming the key, exit 2 (the replay as given validates:
    test_a_replay_of_an_exported_run_gives_the_same_estimates runs one)."""
    pd.DataFrame(
        {"t": [0.0, 1e-3, 2e-3], "x": [0.0] * 3, "p": [3e6] * 3, "u": [0.0] * 3}
    ).to_parquet(tmp_path / "rec.parquet")
    doc = base_experiment(estimator={"model": "hydraulic"})
    doc["experiment"] = {**doc["experiment"], "source": "replay"}
    del doc["experiment"]["duration"]
    doc["replay"] = {
        "file": "rec.parquet",
        "time": {"column": "t"},
        "position": {"column": "x"},
        "p_load": {"column": "p"},
        "u": {"column": "u"},
    }
    for table, keys in change.items():
        for key, value in keys.items():
            if value is None:
                del doc[table][key]
            else:
                doc[table][key] = value
    result = cli("validate", write_experiment(doc))
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
