"""Physical checks of the plant: equilibria, leakage decay (analytic), the pressure bound."""

import numpy as np
import pytest

from ehcli.config import load_experiment
from ehcli.engine.loop import simulate_batch
from tests.conftest import base_experiment


def run(write_experiment, doc):
    experiment = load_experiment(write_experiment(doc))
    return experiment, simulate_batch(experiment.cases)


def open_loop(duration, plant, amplitude=0.0, frequency=0.0, friction="none"):
    return {
        "experiment": {"name": "phys", "duration": duration},
        "plant": plant,
        "friction": {"model": friction},
        "controller": {
            "model": "open-loop",
            "kind": "sine" if amplitude else "constant",
            "amplitude": amplitude,
            "frequency": frequency,
        },
    }


def test_closed_valve_settles_where_spring_balances_pressure(write_experiment):
    # u = 0, no friction, released from a deflected spring: the mass rings down
    # (hydraulic mode damped by b and the leakage) and then k x = A p_load
    _, result = run(write_experiment, open_loop(2.0, {"x0": [0.01, 0.0, 0.0, 0.0]}))
    x, p = result.columns["x"][:, 0], result.columns["p_load"][:, 0]
    k, A = 16010.0, 3.2673e-4
    late = slice(1500, None)
    assert np.all(np.abs(p[late]) > 1e5), "pressure must still be well away from zero"
    imbalance = np.abs(k * x[late] - A * p[late]) / np.abs(A * p[late])
    assert imbalance.max() < 1e-3


def test_closed_valve_pressure_decays_at_leakage_rate(write_experiment):
    # a = 0 decouples the pressure from the piston: x3' = -lam x3, so p = p0 exp(-lam t)
    p0, lam = 2.0e6, 3.0
    _, result = run(
        write_experiment, open_loop(1.0, {"x0": [0.0, 0.0, p0, 0.0], "a": 0.0, "lam": lam})
    )
    t, p = result.t, result.columns["p_load"][:, 0]
    np.testing.assert_allclose(p, p0 * np.exp(-lam * t), rtol=1e-10)


@pytest.mark.parametrize("frequency", [15.0, 2.0])
def test_load_pressure_stays_below_supply(write_experiment, frequency):
    # full-stroke sinusoidal command (+-10 V, the whole spool travel): the
    # orifice term sqrt(Ps - sgn(x4) x3) throttles the flow as |p_load| nears Ps.
    # (Out of scope: violent full-stroke steps, where the load's inertia can
    # compress the oil beyond Ps, as the model has no relief valve.)
    _, result = run(
        write_experiment, open_loop(1.0, {"x0": "zero"}, amplitude=10.0, frequency=frequency)
    )
    p = np.abs(result.columns["p_load"][:, 0])
    assert p.max() > 0.4 * 1.0344e7, "the test must push the pressure towards Ps"
    assert p.max() < 1.0344e7


def test_default_initial_state_is_equilibrium_with_reference(write_experiment):
    # at rest, A p_load = k x = F_d(0), and the spool just makes up the leakage
    doc = base_experiment()
    doc["controller"] = {"model": "open-loop"}
    _, result = run(write_experiment, doc)
    c = result.columns
    assert c["v"][0, 0] == 0.0
    np.testing.assert_allclose([c["force"][0, 0], 16010.0 * c["x"][0, 0]], 1000.0, rtol=1e-12)
    x3, x4 = c["p_load"][0, 0], c["x_spool"][0, 0]
    np.testing.assert_allclose(1.0 * x3, 8.0e9 * np.sqrt(1.0344e7 - x3) * x4, rtol=1e-12)


def test_beta_scale_is_the_bulk_modulus_on_every_constant_that_lumps_it(
    cli, write_experiment, tmp_path
):
    """`plant.beta_scale = 0.8` runs the same numbers as a, lam, c_pos and c_neg set to 0.8
    of the preset by hand: the three constants of eq. 3 are each proportional to beta_e."""
    import pandas as pd

    from tests.conftest import base_experiment

    by_hand = {"a": 0.8 * 1.513e10, "lam": 0.8 * 1.0, "c_pos": 0.8 * 8e9, "c_neg": 0.8 * 8e9}
    scaled = write_experiment(base_experiment(plant={"beta_scale": 0.8}), "scaled.toml")
    manual = write_experiment(base_experiment(plant=by_hand), "manual.toml")
    assert cli("run", scaled, "--out", "results/scaled").exit_code == 0
    assert cli("run", manual, "--out", "results/manual").exit_code == 0
    a = pd.read_parquet(tmp_path / "results" / "scaled" / "timeseries")
    b = pd.read_parquet(tmp_path / "results" / "manual" / "timeseries")
    pd.testing.assert_frame_equal(
        a[["force", "p_load", "x_spool"]], b[["force", "p_load", "x_spool"]]
    )
    nominal = write_experiment(base_experiment(), "nominal.toml")
    assert cli("run", nominal, "--out", "results/nominal").exit_code == 0
    c = pd.read_parquet(tmp_path / "results" / "nominal" / "timeseries")
    assert not c["p_load"].equals(a["p_load"])
