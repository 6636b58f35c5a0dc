"""The compiled plant against scipy's solve_ivp (Radau, rtol 1e-9): a second method.

Open loop with the 15 Hz command of the paper's Fig. 7, no friction. The
reference integrates each 1 ms hold period separately, so the zero-order hold's
jumps in u fall on its step boundaries.
"""

import numpy as np
import pytest
import tomli_w
from scipy.integrate import solve_ivp

from ehcli.config import load_experiment, resolved_plant
from ehcli.engine.loop import simulate_batch

DURATION = 0.3  # s: 4.5 periods of the command, several spool sign changes


# The plant's equations written out again in plain Python, independent of the
# compiled loop (docs/model.md eq. 3), for solve_ivp.
def rhs_reference(t, y, u, plant_row, friction=lambda v, f_other: 0.0):
    """Plain-Python right-hand side for one case, for cross-checks with solve_ivp.

    Parameters
    ----------
    t : float
        Time [s] (unused: the plant is time-invariant).
    y : sequence of 4 floats
        ``[x, v, p_load, x_spool]``.
    u : float
        Valve command [V] (saturated here).
    plant_row : dict
        Parameter values by name.
    friction : callable
        ``friction(v, f_other) -> F_f`` [N]; no stick mode.
    """
    p = plant_row
    x1, x2, x3, x4 = y
    u = min(max(u, -p["u_max"]), p["u_max"])
    f_other = -p["k"] * x1 - p["b"] * x2 + p["A"] * x3
    drop = max(p["Ps"] - np.sign(x4) * x3, p["eps"])
    c = p["c_pos"] if x4 >= 0 else p["c_neg"]
    return [
        x2,
        (f_other - friction(x2, f_other)) / p["m"],
        -p["a"] * x2 - p["lam"] * x3 + c * np.sqrt(drop) * x4,
        (-x4 + p["K"] * u) / p["tau"],
    ]


def open_loop_doc(substeps):
    return {
        "experiment": {"name": "ol", "duration": DURATION, "substeps": substeps},
        "plant": {"x0": "zero"},
        "friction": {"model": "none"},
        "controller": {"model": "open-loop", "kind": "sine", "amplitude": 1.0, "frequency": 15.0},
    }


def simulate(write_experiment, substeps):
    experiment = load_experiment(write_experiment(open_loop_doc(substeps), f"s{substeps}.toml"))
    result = simulate_batch(experiment.cases)
    return experiment, result


@pytest.fixture(scope="module")
def reference_solution(tmp_path_factory):
    path = tmp_path_factory.mktemp("ivp") / "e.toml"
    path.write_text(tomli_w.dumps(open_loop_doc(10)))
    experiment = load_experiment(path)
    plant = resolved_plant(experiment.cases[0].config.plant)
    result = simulate_batch(experiment.cases)
    u = result.columns["u"][:, 0]
    dt = 1.0 / experiment.config.experiment.sample_rate
    y = np.zeros(4)
    p_load = [y[2]]
    for k in range(u.size - 1):
        sol = solve_ivp(
            rhs_reference,
            (k * dt, (k + 1) * dt),
            y,
            method="Radau",
            rtol=1e-9,
            atol=[1e-12, 1e-10, 1e-3, 1e-13],
            args=(u[k], plant),
        )
        y = sol.y[:, -1]
        p_load.append(y[2])
    return np.array(p_load)


def relative_error(p_load, reference):
    return np.max(np.abs(p_load - reference)) / np.ptp(reference)


def test_default_substeps_match_solve_ivp(write_experiment, reference_solution):
    _, result = simulate(write_experiment, 10)
    error = relative_error(result.columns["p_load"][:, 0], reference_solution)
    assert error < 1e-4, f"max p_load error {error:.2e} of its range"


def test_error_falls_with_substeps(write_experiment, reference_solution):
    errors = {}
    for substeps in (1, 2, 5, 10, 20):
        _, result = simulate(write_experiment, substeps)
        errors[substeps] = relative_error(result.columns["p_load"][:, 0], reference_solution)
    print("\nsubsteps  max|p_load error|/range  observed order")
    previous = None
    for substeps, error in errors.items():
        order = ""
        if previous is not None:
            order = f"{np.log(previous[1] / error) / np.log(substeps / previous[0]):.2f}"
        print(f"{substeps:>8}  {error:.3e}  {order}")
        previous = (substeps, error)
    values = list(errors.values())
    assert all(later < earlier for earlier, later in zip(values, values[1:], strict=False))
    # at least second order overall, from 1 to 10 substeps (fourth where x4 keeps its sign)
    assert errors[1] / errors[10] > 10**2
