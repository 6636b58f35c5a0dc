"""Friction models in the plant's compiled loop: stiction, steady sliding, LuGre, dissipation.

The test rig is the plant itself, decoupled: a = 0 and lam = 0 with the
valve shut hold the load pressure, so the mass feels a constant force
A p_load (plus the damper b, and no spring). The friction force is read from
the recorded ``friction`` column; the configured curves are the independent
reference (each model's closed-form steady-state law).
"""

import numpy as np
import pytest

from ehcli.config import load_experiment
from ehcli.engine.loop import simulate_batch
from ehcli.testing.friction_rig import friction_law, run_rig, steady_friction

MODELS = {
    "coulomb": {"Fc": 131.0},
    "coulomb-viscous": {"Fc": 131.0, "viscous": 300.0},
    "karnopp-stribeck": {},
    "exp-stribeck": {"Fs": 200.0, "Fc": 131.0, "v_s": 0.03, "sigma": 300.0},
    "lugre": {"Fs": 200.0, "Fc": 131.0, "v_s": 0.03, "sigma2": 300.0},
}


def rig(model, forces, **kwargs):
    params = kwargs.pop("params", MODELS[model])
    return run_rig(model, params, forces, **kwargs)


def test_karnopp_sticks_below_breakaway_and_slips_above():
    result = rig("karnopp-stribeck", [0.9 * 200.0, 1.1 * 200.0])
    x, v = result.columns["x"], result.columns["v"]
    assert np.abs(x[:, 0]).max() < 1e-9, "10% below Fs the mass must stay stuck"
    moving = np.nonzero(np.abs(v[:, 1]) > 1e-3)[0]
    assert moving.size and result.t[moving[0]] <= 0.010, "10% above Fs it breaks away in 10 ms"
    assert np.all(x[-100:, 1] > 1e-3)


@pytest.mark.parametrize("model", list(MODELS))
def test_steady_sliding_friction_equals_configured_curve(model):
    # 10 velocities of both signs, held by a stiff damper (friction_rig.steady_friction)
    velocities = np.array([-0.3, -0.1, -0.05, -0.02, -0.01, 0.01, 0.02, 0.05, 0.1, 0.3])
    v_end, friction = steady_friction(model, MODELS[model], velocities)
    np.testing.assert_allclose(v_end, velocities, rtol=1e-3)
    np.testing.assert_allclose(friction, friction_law(model, MODELS[model])(v_end), rtol=0.01)


def test_lugre_presliding_is_a_spring_of_stiffness_sigma0():
    sigma0 = 1.0e6
    forces = np.array([0.5, 1.0, 2.0])  # well below Fc = 131 N
    result = rig("lugre", forces, duration=0.5, params={"sigma0": sigma0, "sigma1": 5.0e3})
    x_end = result.columns["x"][-1]
    np.testing.assert_allclose(x_end, forces / sigma0, rtol=0.02)
    assert np.abs(result.columns["v"][-1]).max() < 1e-6, "presliding settles"


def open_loop_position(write_experiment, model, params, *columns):
    """Open loop under a 2 V, 3 Hz sine command through ``model``; the columns asked for."""
    doc = {
        "experiment": {"name": "open", "duration": 1.0},
        "plant": {"x0": "zero"},
        "friction": {"model": model, **params},
        "controller": {"model": "open-loop", "kind": "sine", "amplitude": 2.0, "frequency": 3.0},
    }
    name = f"{model}-{abs(hash(tuple(sorted(params.items()))))}.toml"
    result = simulate_batch(load_experiment(write_experiment(doc, name)).cases)
    return [result.columns[c][:, 0] for c in columns]


def test_friction_never_does_positive_work(write_experiment):
    # cumulative work of friction on the mass, -int F v dt, must never be positive
    # (LuGre: passive from z(0) = 0)
    for model, params in MODELS.items():
        friction, v = open_loop_position(write_experiment, model, params, "friction", "v")
        work = np.cumsum(-friction * v) * 1e-3
        assert np.abs(v).max() > 0.01, f"{model}: the mass must move"
        assert work.max() <= 1e-9, f"{model}: friction did positive work {work.max():.3g} J"


def test_narrow_exp_stribeck_matches_coulomb_viscous(write_experiment):
    # as v_s -> 0 the exponential Stribeck law tends to Coulomb plus viscous friction;
    # what remains is the breakaway force during stick (Fs against Fc). Stated tolerance:
    # the trajectories agree within 1e-3 of the stroke for the paper's Fs = 200 N, and
    # the gap shrinks with v_s and with Fs - Fc.
    (reference,) = open_loop_position(
        write_experiment, "coulomb-viscous", {"Fc": 131.0, "viscous": 300.0}, "x"
    )
    stroke = np.ptp(reference)
    assert stroke > 1e-3

    def gap(Fs, v_s):
        (x,) = open_loop_position(
            write_experiment,
            "exp-stribeck",
            {"Fs": Fs, "Fc": 131.0, "v_s": v_s, "sigma": 300.0},
            "x",
        )
        return np.abs(x - reference).max() / stroke

    assert gap(200.0, 1e-4) < 1e-3
    assert gap(200.0, 1e-4) < gap(200.0, 1e-2)
    assert gap(140.0, 1e-4) < 0.2 * gap(200.0, 1e-4)
