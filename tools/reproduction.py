"""The paper's claims (docs/model.md section 8), checked by simulation.

Each ``claim_*`` function runs experiments from ``experiments/paper`` (with
overrides), averages over independent noise replicates where a single
realisation of stick-slip hunting would decide the answer, and returns the
figures with a ``holds`` flag. The tests assert them; ``make paper`` writes
them into docs/paper/RESULTS.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ehcli.config import load_experiment
from ehcli.config.tables import EstimatorTable
from ehcli.engine.estimator import ButterworthEstimator
from ehcli.engine.loop import simulate_batch
from ehcli.plugin.plant_params import PRESETS
from ehcli.run.batch import case_rows

__all__ = [
    "BUTTERWORTH_CUTOFFS",
    "REPLICATES",
    "butterworth_force_errors",
    "claim_force_estimate",
    "claim_adaptation_recovers_from_30_percent",
    "claim_c2_lags_c1",
    "claim_friction_compensation",
    "claim_full_tracks_10hz",
    "claim_full_tracks_c1_close",
    "claim_order_full_c1_c2",
    "claim_settled",
    "claim_pi_worse_than_c1",
    "claim_switched_adaptation",
    "simulate_file",
]

#: Noise replicates averaged per configuration (one batch: nearly free).
REPLICATES = 8
_A_TRUE = 1.513e10


def simulate_file(path: Path, overrides=(), replicates: int = REPLICATES) -> dict:
    """Run an experiment file ``replicates`` times (independent noise) as one batch.

    Returns the mean of each metric over the replicates (``<metric>``), its
    sample standard deviation (``<metric>_sd``), the values
    (``<metric>_all``), the final value of every ``ctrl.*`` signal (mean over
    replicates), and the batch result itself (``result``).
    """
    experiment = load_experiment(path, [*overrides, f"sweep.repeat={replicates}"])
    result = simulate_batch(experiment.cases)
    rows = [
        {k: v for k, v in row.items() if k not in ("case", "status", "error")}
        for row in case_rows(experiment.cases, result, None, [])
    ]
    out = {"result": result, "cases": experiment.cases}
    for name in rows[0]:
        values = np.array([row[name] for row in rows])
        out[name] = float(np.mean(values))
        out[f"{name}_sd"] = float(np.std(values, ddof=1)) if values.size > 1 else np.nan
        out[f"{name}_all"] = values
    for name, values in result.columns.items():
        if name.startswith("ctrl."):
            out[f"final {name[5:]}"] = float(np.mean(values[-1]))
    return out


def _window_rms(result, t0, t1):
    window = (result.t >= t0) & (result.t < t1)
    error = result.columns["force_ref"][window] - result.columns["force"][window]
    return float(np.mean(np.sqrt(np.mean(error**2, axis=0))))


def claim_full_tracks_c1_close(folder: Path, friction: bool = True) -> dict:
    """The full controller tracks the 1 Hz sine; C1's rms_error is within 1.5x of it."""
    extra = () if friction else ("friction.model=none",)
    full = simulate_file(folder / "fig10-full.toml", extra)
    c1 = simulate_file(folder / "fig12-c1.toml", extra)
    tracks = (
        full["rms_error"] < 0.35 * 131.0
        and abs(full["phase_lag_deg"]) < 10.0
        and 0.8 < full["gain_ratio"] < 1.2
    )
    ratio = c1["rms_error"] / full["rms_error"]
    return {
        "full_rms": full["rms_error"],
        "full_lag": full["phase_lag_deg"],
        "full_gain": full["gain_ratio"],
        "c1_rms": c1["rms_error"],
        "ratio": ratio,
        "holds": bool(tracks and ratio <= 1.5),
    }


def claim_c2_lags_c1(folder: Path, friction: bool = True) -> dict:
    """C2's phase lag at 1 Hz exceeds C1's, with the rig's measurement chain."""
    extra = () if friction else ("friction.model=none",)
    c1 = simulate_file(folder / "fig12-c1.toml", extra)
    c2 = simulate_file(folder / "fig14-c2.toml", extra)
    return {
        "c1_lag": c1["phase_lag_deg"],
        "c2_lag": c2["phase_lag_deg"],
        "c1_lags": c1["phase_lag_deg_all"],
        "c2_lags": c2["phase_lag_deg_all"],
        "holds": bool(c2["phase_lag_deg"] > c1["phase_lag_deg"]),
    }


def claim_switched_adaptation(folder: Path) -> dict:
    """â+ and â- agree within 3% for a symmetric valve, differ by > 10% at c_neg = 0.75 c_pos."""
    figures = {}
    for label, c_neg in (("symmetric", 8.0e9), ("asymmetric", 6.0e9)):
        run = simulate_file(folder / "fig10-full.toml", (f"plant.c_neg={c_neg}",))
        pos, neg = run["final a_hat_pos"], run["final a_hat_neg"]
        figures[label] = {
            "a_hat_pos": pos,
            "a_hat_neg": neg,
            "gap": abs(pos - neg) / (0.5 * (pos + neg)),
        }
    holds = figures["symmetric"]["gap"] < 0.03 and figures["asymmetric"]["gap"] > 0.10
    return {**figures, "holds": bool(holds)}


def claim_adaptation_recovers_from_30_percent(folder: Path) -> dict:
    """From â 30% low, the force error in the last second is below the first second's."""
    a0 = 0.7 * _A_TRUE
    run = simulate_file(
        folder / "fig10-full.toml", (f"controller.a_pos0={a0}", f"controller.a_neg0={a0}")
    )
    start = 2.0  # the sine starts, as the paper's controller is switched on
    first = _window_rms(run["result"], start, start + 1.0)
    last = _window_rms(run["result"], run["result"].t[-1] - 1.0 + 1e-9, np.inf)
    return {
        "first_second_rms": first,
        "last_second_rms": last,
        "final_a_hat_pos": run["final a_hat_pos"],
        "final_a_hat_neg": run["final a_hat_neg"],
        "holds": bool(last < first),
    }


def claim_order_full_c1_c2(folder: Path, friction: bool = True) -> dict:
    """At 1 Hz the full controller tracks best, then C1, then C2 (the paper's order)."""
    extra = () if friction else ("friction.model=none",)
    runs = {
        name: simulate_file(folder / f"{file}.toml", extra)
        for name, file in (("full", "fig10-full"), ("c1", "fig12-c1"), ("c2", "fig14-c2"))
    }
    rms = {name: run["rms_error"] for name, run in runs.items()}
    sd = {name: run["rms_error_sd"] for name, run in runs.items()}
    return {"rms": rms, "sd": sd, "holds": bool(rms["full"] < rms["c1"] < rms["c2"])}


def claim_full_tracks_10hz(folder: Path, friction: bool = False) -> dict:
    """Fig. 8: the full controller (gradient adaptation on c) tracks the 10 Hz sine."""
    extra = () if friction else ("friction.model=none",)
    run = simulate_file(folder / "fig08-full-10hz.toml", extra)
    return {
        "rms": run["rms_error"],
        "rms_sd": run["rms_error_sd"],
        "gain": run["gain_ratio"],
        "gain_sd": run["gain_ratio_sd"],
        "lag": run["phase_lag_deg"],
        "holds": bool(run["gain_ratio"] >= 0.85),
    }


def claim_settled(folder: Path, file: str, bound: float) -> dict:
    """A square or step reference is held on its flat parts: settled_rms_error <= bound."""
    run = simulate_file(folder / f"{file}.toml")
    return {
        "settled": run["settled_rms_error"],
        "settled_sd": run["settled_rms_error_sd"],
        "rms": run["rms_error"],
        "bound": bound,
        "holds": bool(run["settled_rms_error"] <= bound),
    }


#: PI gains tried, V/N and V/(N s): the best rms_error wins.
PI_GRID = {
    "controller.Kp": [0.0, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2],
    "controller.Ki": [0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0],
}


def claim_pi_worse_than_c1(folder: Path, friction: bool = True) -> dict:
    """The linear PI baseline, at its best gains (a grid, or the file's, tuned by CMA-ES),
    tracks worse than C1."""
    extra = () if friction else ("friction.model=none",)
    grid = "{" + ", ".join(f'"{k}" = {v}' for k, v in PI_GRID.items()) + "}"
    experiment = load_experiment(folder / "pi-baseline.toml", [*extra, f"sweep.grid={grid}"])
    result = simulate_batch(experiment.cases)
    best = None
    for case, m in zip(
        experiment.cases, case_rows(experiment.cases, result, None, []), strict=True
    ):
        if np.isfinite(m["rms_error"]) and (best is None or m["rms_error"] < best[0]):
            best = (m["rms_error"], case.controller_params.Kp, case.controller_params.Ki)
    tuned = simulate_file(folder / "pi-baseline.toml", extra)
    if tuned["rms_error"] < best[0]:
        params = tuned["cases"][0].controller_params
        best = (tuned["rms_error"], params.Kp, params.Ki)
    c1 = simulate_file(folder / "fig12-c1.toml", extra)
    return {
        "pi_rms": best[0],
        "pi_Kp": best[1],
        "pi_Ki": best[2],
        "c1_rms": c1["rms_error"],
        "holds": bool(best[0] > c1["rms_error"]),
    }


def claim_friction_compensation(folder: Path, force_loop_Ki: float = 5.0) -> dict:
    """Under Karnopp friction, feedforward lowers rms_error; the outer force loop further."""
    runs = {
        "no compensation": ("controller.friction_feedforward=false",),
        "feedforward": (),
        "feedforward + force loop": (f"controller.force_loop_Ki={force_loop_Ki}",),
    }
    rms = {
        label: simulate_file(folder / "fig10-full.toml", extra)["rms_error"]
        for label, extra in runs.items()
    }
    return {
        **rms,
        "force_loop_Ki": force_loop_Ki,
        "feedforward_helps": bool(rms["feedforward"] < rms["no compensation"]),
        "force_loop_helps": bool(rms["feedforward + force loop"] < rms["feedforward"]),
    }


#: The Butterworth cut-offs searched [Hz] (2nd order, the paper's way: ButterworthEstimator).
BUTTERWORTH_CUTOFFS = np.arange(30.0, 101.0, 10.0)


def _rms_from(result, start, estimate):
    window = result.t >= start
    error = estimate[window] - result.columns["force"][window]
    return np.sqrt(np.mean(error**2, axis=0))


def butterworth_force_errors(result, start: float) -> np.ndarray:
    """Mean rms force error [N] over the replicates of the paper's Butterworth estimate
    at each of :data:`BUTTERWORTH_CUTOFFS`, from the same run's position readings
    (causal, as it would run in the loop)."""
    z = result.columns["meas.x"]
    n = z.shape[1]
    tiled = np.tile(z, (1, BUTTERWORTH_CUTOFFS.size))  # every cut-off beside every replicate
    tables = [
        EstimatorTable(model="butterworth", cutoff=c) for c in BUTTERWORTH_CUTOFFS for _ in range(n)
    ]
    estimator = ButterworthEstimator(tables, 1e-3, z.shape[0])
    s = np.array([estimator.step(tiled[k]) for k in range(z.shape[0])])
    m, k, b = (PRESETS["alleyne2000"][key] for key in ("m", "k", "b"))
    force = m * s[:, :, 2] + k * s[:, :, 0] + b * s[:, :, 1]  # (samples, cut-offs x n)
    window = result.t >= start
    error = force[window] - np.tile(result.columns["force"][window], (1, BUTTERWORTH_CUTOFFS.size))
    return np.sqrt(np.mean(error**2, axis=0)).reshape(BUTTERWORTH_CUTOFFS.size, n).mean(axis=1)


def claim_force_estimate(folder: Path, overrides=(), replicates: int = 4) -> dict:
    """Issue 24 item 4 on fig14: the in-loop hydraulic estimate's rms force error against
    the paper's Butterworth differentiation at its best cut-off (30-100 Hz) on the same
    run's readings; holds at a ratio of 0.85 or less."""
    experiment = load_experiment(
        folder / "fig14-c2.toml",
        ["estimator.model=hydraulic", f"sweep.repeat={replicates}", *overrides],
    )
    result = simulate_batch(experiment.cases)
    start = experiment.cases[0].config.metrics.start
    ours = float(_rms_from(result, start, result.columns["force_hat"]).mean())
    butterworth = butterworth_force_errors(result, start)
    best = int(np.argmin(butterworth))
    return {
        "hydraulic": ours,
        "butterworth": float(butterworth[best]),
        "butterworth_cutoff": float(BUTTERWORTH_CUTOFFS[best]),
        "butterworth_all": butterworth,
        "ratio": ours / float(butterworth[best]),
        "holds": bool(ours <= 0.85 * butterworth[best]),
    }
