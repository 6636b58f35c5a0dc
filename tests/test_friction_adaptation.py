"""Friction that need not be known exactly: the adapted magnitude of the feedforward.

``friction_rate`` > 0 (every controller with friction feedforward) scales the
friction model's estimate by θ̂, adapted on-line from the friction the
measurements show, ``A P_L − F̂``
(:class:`ehcli.api.FrictionMagnitudeEstimate`, docs/model.md section 3).

The law is checked against its closed form (the exact exponential of
``θ̂' = λ (θ − θ̂)`` over the samples where the mass slides, counted from the
velocity alone) and against its Lyapunov function; the closed loop against
the targets of issue 24 on the shipped paper files, with the plant's friction
25 % above and below what the feedforward assumes (as tools/robustness.py's
rows); the compiled step against the numpy loop (one kernel, two drivers); the conformance
suite with the option on.
"""

from __future__ import annotations

import dataclasses
import tomllib

import numpy as np
import pytest
from conftest import REPO, base_experiment

import ehcli
from ehcli.api import FrictionMagnitudeEstimate, check_compiled_step, check_controller
from ehcli.config import load_experiment
from ehcli.engine.loop import runs_compiled, simulate_batch
from ehcli.plugin.registry import load_plugin

PAPER = REPO / "experiments" / "paper"
DT = 1e-3


def _karnopp_shape(v: np.ndarray) -> np.ndarray:
    """Table 1's Karnopp-Stribeck slip friction [N] at v [m/s] (docs/model.md section 2)."""
    speed = np.abs(v)
    return np.sign(v) * np.where(speed <= 0.1, np.maximum(131.0, 200.0 - 1144.0 * speed), 131.0)


def _estimate(initial, rate=5.0, min_speed=5e-3, holdoff=0.03, lower=0.5, upper=2.0, n=1):
    return FrictionMagnitudeEstimate(initial, rate, min_speed, holdoff, lower, upper, DT, n)


def _sliding_samples(v: np.ndarray, min_speed: float, holdoff: float) -> np.ndarray:
    """Where the mass has slid one way at |v| >= min_speed for ``holdoff`` s, by runs."""
    moving = np.abs(v) >= min_speed
    direction = np.where(moving, np.sign(v), 0.0)
    sliding = np.zeros(len(v), dtype=bool)
    start = 0
    for j in range(len(v)):
        if not moving[j] or (j > 0 and direction[j] != direction[j - 1]):
            start = j  # a run starts here (or none runs)
        sliding[j] = moving[j] and (j - start) * DT >= holdoff - 1e-12
    return sliding


def test_the_magnitude_converges_as_the_closed_form_of_its_law():
    """Noise-free ``y = θ φ(v)``: θ̂ = θ − (θ − θ̂0) exp(−λ T), T the time the mass slid
    (past each hold-off), counted from the velocity alone."""
    t = np.arange(0.0, 3.0, DT)
    v = 0.05 * np.sin(2 * np.pi * t)  # the paper's 1 Hz motion: 51 mm/s peaks
    true, initial, rate, holdoff = 1.25, 0.8, 2.0, 0.03
    estimate = _estimate(initial, rate=rate, holdoff=holdoff)
    history = []
    for vk in v:
        shape = _karnopp_shape(np.array([vk]))
        estimate.update(true * shape, shape, np.array([vk]), np.array([vk]))
        history.append(estimate.scale[0])
    slid = np.cumsum(_sliding_samples(v, 5e-3, holdoff)) * DT
    expected = true - (true - initial) * np.exp(-rate * slid)
    np.testing.assert_allclose(history, expected, rtol=0, atol=1e-12)
    assert abs(history[-1] - true) < 0.01, "converged to the true magnitude"


def test_the_lyapunov_function_never_grows_and_the_bounds_hold():
    """V = (θ − θ̂)^2 / 2 is non-increasing at every sample without observation error, with
    the ratio clipped and θ̂ projected; a true magnitude beyond the bounds ends at the bound."""
    rng = np.random.default_rng(4)
    v = rng.uniform(-0.08, 0.08, 4000)
    v_ff = np.where(rng.random(4000) < 0.1, -v, v)  # the reference turned, the mass not yet
    shape = _karnopp_shape(v)
    for true, initial in [(1.9, 0.5), (0.6, 1.8), (1.0, 1.0)]:
        estimate = _estimate(initial, rate=50.0, holdoff=0.0)
        values = [estimate.scale[0]]
        for k in range(len(v)):
            estimate.update(
                true * shape[k : k + 1], shape[k : k + 1], v[k : k + 1], v_ff[k : k + 1]
            )
            values.append(estimate.scale[0])
        V = 0.5 * (true - np.array(values)) ** 2
        assert np.all(np.diff(V) <= 1e-15), f"V grew (θ = {true})"
        assert V[-1] < 1e-6
    beyond = _estimate(1.0, rate=50.0, holdoff=0.0, upper=1.5)
    for k in range(500):
        beyond.update(3.0 * shape[k : k + 1], shape[k : k + 1], v[k : k + 1], v[k : k + 1])
        assert 0.5 <= beyond.scale[0] <= 1.5
    assert beyond.scale[0] == pytest.approx(1.5, abs=1e-6)  # approached from below


def test_a_zero_mean_observation_error_leaves_a_small_error():
    """y = θ φ + n, n white (8 N, the size of A P_L − F̂'s error in fig10) with spikes of
    ±150 N at 1 % of the samples: θ̂ within 1 % of θ (the ball |θ̃| <= |n / φ| averaged)."""
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 8.0, DT)
    v = 0.05 * np.sin(2 * np.pi * t)
    shape = _karnopp_shape(v)
    noise = 8.0 * rng.standard_normal(len(t))
    noise += np.where(rng.random(len(t)) < 0.01, rng.choice([-150.0, 150.0], len(t)), 0.0)
    estimate = _estimate(0.8)
    late = []
    for k in range(len(t)):
        observed = 1.0 * shape[k : k + 1] + noise[k : k + 1]
        estimate.update(observed, shape[k : k + 1], v[k : k + 1], v[k : k + 1])
        if t[k] > 4.0:
            late.append(estimate.scale[0])
    assert abs(np.mean(late) - 1.0) < 0.01
    assert np.std(late) < 0.01


@pytest.mark.parametrize(
    "v, v_ff, steps, why",
    [
        (0.004, 0.004, 200, "below friction_min_speed: the mass may stick"),
        (0.05, -0.05, 200, "the reference has turned and the mass not yet"),
        (0.05, 0.05, 29, "within the hold-off after the start of sliding"),
    ],
)
def test_the_magnitude_is_frozen_where_the_model_does_not_hold(v, v_ff, steps, why):
    estimate = _estimate(1.0, rate=100.0, holdoff=0.03)
    for _ in range(steps):
        shape = _karnopp_shape(np.array([v]))
        estimate.update(0.5 * shape, shape, np.array([v]), np.array([v_ff]))
    assert estimate.scale[0] == 1.0, why


# --- the closed loop: the targets of issue 24 on the shipped files -------------------

#: file, controller key overrides, bound [N] with the friction 25 % off the model
TARGETS = {
    "full": ("fig10-full.toml", {}, 8.0),
    # C1's shipped rho_K (1.06e-6) runs away at the first reversal when the plant's friction
    # is 25 % above the feedforward's, before any estimate can learn (the friction shows
    # only once the mass slides): with the exact feedforward and the adapted one alike.
    # At most 6e-7 holds.
    "c1": ("fig12-c1.toml", {"rho_K": 6.0e-7}, 10.0),
    "c2": ("fig14-c2.toml", {}, 15.0),
}
#: The rows: the plant's friction (every coefficient of Table 1's law) times the factor,
#: while the feedforward keeps assuming the file's (feedforward_scale over the factor),
#: as tools/robustness.py's friction rows.
FACTORS = (1.25, 1.0, 0.75)
TABLE_1 = {"Fs": 200.0, "Fc": 131.0, "sigma_s": 1144.0}


def _friction_rows(name, cli):
    file, overrides, _ = TARGETS[name]
    shipped = tomllib.loads((PAPER / file).read_text(encoding="utf-8"))
    assert shipped["friction"] == {"model": "karnopp-stribeck"}, "Table 1's friction"
    controller = shipped["controller"]
    # at most the override: a retuned file below it runs as shipped
    keys = [f"controller.{k}={min(v, controller.get(k, v))}" for k, v in overrides.items()]
    scale = controller.get("feedforward_scale", 1.0)
    rows = {f"friction.{k}": [f * v for f in FACTORS] for k, v in TABLE_1.items()}
    rows["controller.feedforward_scale"] = [scale / f for f in FACTORS]
    zipped = ", ".join(f'"{k}" = {values}' for k, values in rows.items())
    sets = [
        *keys,
        "sweep.repeat=4",
        f"sweep.zip={{{zipped}}}",
        'sweep.grid={"controller.friction_rate" = [0.0, 5.0]}',
        'output.timeseries="none"',
    ]
    result = cli("run", PAPER / file, *(f"--set={item}" for item in sets), "--out", name)
    assert result.exit_code == 0, result.output
    cases = ehcli.open(name).cases
    cases["factor"] = cases["friction.Fs"] / TABLE_1["Fs"]
    return cases


@pytest.mark.parametrize("name", list(TARGETS))
def test_friction_25_percent_off_the_model_is_tracked_with_the_adapted_magnitude(name, cli):
    """Issue 24, done when: friction ±25 % from the feedforward's model at 1 Hz, with the
    on-line estimate, full <= 8 N, C1 <= 10 N, C2 <= 15 N (mean of 4 noise replicates), no
    case unstable; the paper's exact-knowledge feedforward misses it (30-45 N, or runs
    away), and the estimate costs the nominal case at most 5 % + 0.2 N (medians)."""
    cases = _friction_rows(name, cli)
    bound = TARGETS[name][2]
    rms = cases.groupby([cases.factor.round(3), "controller.friction_rate"])
    means = rms.rms_error.mean()
    print(name, means.round(2).to_dict())
    adapted = cases[cases["controller.friction_rate"] > 0.0]
    assert (adapted.status == "ok").all(), adapted[["status", "error"]]
    for factor in (1.25, 0.75):
        assert means[(factor, 5.0)] <= bound, f"friction x {factor}"
        exact = cases[(cases.factor.round(3) == factor) & (cases["controller.friction_rate"] == 0)]
        assert exact.rms_error.mean() > 2 * bound or (exact.status != "ok").any()
    # nominal: the medians, as the full controller's measured-velocity feedforward hunts at
    # a stick in about one replicate of 20 with either magnitude (+2-6 N that replicate)
    medians = rms.rms_error.median()
    assert medians[(1.0, 5.0)] <= 1.05 * medians[(1.0, 0.0)] + 0.2


def test_the_adapted_magnitude_is_recorded_and_converges_to_the_plant_s(tmp_path):
    """C2, feedforward 20 % low: ctrl.friction_scale (unit "", its own panel) ends within
    1 % of the plant's true magnitude 1; ctrl.friction_hat and friction_observed in N."""
    run = ehcli.run_file(
        PAPER / "fig14-c2.toml",
        set={
            "controller.feedforward_scale": 0.8,
            "controller.friction_rate": 5.0,
            "experiment.duration": 6.0,
        },
        out=tmp_path / "c2",
    )
    series = run.timeseries(columns=["ctrl.friction_scale", "ctrl.friction_hat"])
    late = series[series.t > 4.0]["ctrl.friction_scale"]
    assert abs(late.mean() - 1.0) < 0.01
    assert series["ctrl.friction_scale"].iloc[0] == pytest.approx(0.8, abs=1e-3)
    units = run.timeseries_units()
    assert units["ctrl.friction_scale"] == ""
    assert units["ctrl.friction_hat"] == units["ctrl.friction_observed"] == "N"


# --- the compiled step, the conformance suite, bad input ------------------------------

ADAPTIVE = {"friction_feedforward": True, "friction_rate": 5.0}

COMPILED = {
    "c2 kalman, desired-sign, 20 % low, fast": {
        "estimator": {"model": "constant-acceleration", "bandwidth": 184.0},
        "friction": {"model": "karnopp-stribeck"},
        "sensors": {"position_noise": 1e-6, "pressure_noise": 2e4, "spool_noise": 1e-7},
        "controller": {
            **ADAPTIVE,
            "velocity": "kalman",
            "feedforward_velocity": "desired-sign",
            "feedforward_scale": 0.8,
            "friction_rate": 50.0,
            "friction_holdoff": 0.01,
            "friction_margin": 1.01,
        },
    },
    "c1 filtered force estimate, measured, the projection's ceiling": {
        "estimator": {"model": "none"},
        "friction": {"model": "coulomb", "Fc": 60.0},  # below the sine's 131 N: it slides
        "controller": {
            **ADAPTIVE,
            "model": "alleyne-c1",
            "feedforward_scale": 0.6,
            "friction_scale_max": 0.7,
            "friction_rate": 100.0,
        },
    },
    "c2 the paper's feedforward, a margin on it": {
        "friction": {"model": "karnopp-stribeck"},
        "controller": {
            "friction_feedforward": True,
            "feedforward_scale": 0.9,
            "friction_margin": 1.1,
        },
    },
    "c2ff desired, lugre, force loop": {
        "friction": {"model": "lugre"},
        "controller": {
            **ADAPTIVE,
            "model": "alleyne-c2ff",
            "feedforward_velocity": "desired",
            "feedforward_scale": 1.3,
            "force_loop_Ki": 3.0,
            "friction_rate": 30.0,
        },
    },
}


@pytest.mark.parametrize("name", COMPILED)
def test_the_compiled_step_adapts_as_the_numpy_step(name, write_experiment):
    """The same numbers bit for bit (tests/test_compiled_loop.py's check), and, adapted,
    the magnitude moved, so the update's branch ran."""
    tables = COMPILED[name]
    doc = base_experiment(experiment={"duration": 0.8}, **tables)
    cases = load_experiment(write_experiment(doc)).cases
    assert runs_compiled(cases)
    compiled = simulate_batch(cases, None, True, compiled=True)
    reference = simulate_batch(cases, None, True, compiled=False)
    assert list(compiled.columns) == list(reference.columns)
    for column, values in reference.columns.items():
        np.testing.assert_array_equal(compiled.columns[column], values, err_msg=column)
    if tables["controller"].get("friction_rate", 0.0) == 0.0:
        assert "ctrl.friction_scale" not in compiled.columns  # recorded when adapted only
        return
    scale = compiled.columns["ctrl.friction_scale"]
    start = tables["controller"]["feedforward_scale"]
    assert np.nanmax(np.abs(scale - start)) > 0.05, "the magnitude never adapted"
    if "friction_scale_max" in tables["controller"]:
        ceiling = tables["controller"]["friction_scale_max"]
        assert np.nanmax(scale) <= ceiling
        assert np.nanmax(scale) == pytest.approx(ceiling, abs=1e-9)  # held at it


SLIDING_ALWAYS = {**ADAPTIVE, "friction_min_speed": 0.0, "friction_holdoff": 0.0}


@pytest.mark.parametrize("model", ["alleyne-full", "alleyne-c1", "alleyne-c2", "alleyne-c2ff"])
def test_every_builtin_conforms_with_the_adapted_magnitude(model, cli):
    """The conformance suite, as ``ehcli plugins check`` runs it, with the option on; with
    Karnopp friction (the nominal inputs move at 3 mm/s: no speed gate, no hold-off, so
    the magnitude adapts) the compiled step equals the numpy step."""
    params = [f"--param={k}={str(v).lower()}" for k, v in SLIDING_ALWAYS.items()]
    result = cli("plugins", "check", model, *params)
    assert result.exit_code == 0, result.output
    assert result.output.startswith("pass")
    plugin = load_plugin("controller", model, "test")
    friction = load_plugin("friction", "karnopp-stribeck", "test")
    check_controller(plugin, SLIDING_ALWAYS, friction)
    check_compiled_step(plugin, SLIDING_ALWAYS, friction)


@pytest.mark.parametrize(
    "controller, words",
    [
        ({"feedforward_scale": 2.5}, "feedforward_scale (2.5)"),
        ({"friction_scale_min": 1.5, "friction_scale_max": 1.2}, "friction_scale_min (1.5)"),
        ({"friction_rate": -1.0}, "friction_rate"),
    ],
)
def test_bad_adaptation_keys_are_one_line_and_exit_2(controller, words, cli, write_experiment):
    doc = base_experiment(controller={**ADAPTIVE, **controller})
    doc["friction"] = {"model": "karnopp-stribeck"}
    result = cli("validate", write_experiment(doc))
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "controller" in lines[0], result.output


def test_the_feedforward_is_margin_times_magnitude_times_the_model():
    """x3d = (F_d + κ θ̂ F̂_f(v)) / A with the paper's measured velocity (eq. 23), computed
    here from the friction model's estimate directly."""
    from ehcli.api import nominal_inputs, stack_params

    plugin = load_plugin("controller", "alleyne-c2", "test")
    friction_cls = load_plugin("friction", "karnopp-stribeck", "test")
    plant, sequence = nominal_inputs(1)
    friction = friction_cls(stack_params([friction_cls.Params()]), 1)
    t, meas, ref = sequence[40]
    v = np.array([0.03])
    for margin in (1.0, 1.25):
        keys = {
            "velocity": "true",  # the velocity given, v
            "friction_feedforward": True,
            "feedforward_scale": 0.8,
            "friction_margin": margin,
        }
        params = stack_params([plugin.Params.model_validate(keys)])
        controller = plugin(params, plant, friction, 1, DT)
        controller.step(t, dataclasses.replace(meas, v_true=v), ref)
        x3d = controller.signals()["x3d"]
        expected = (ref.F_d + margin * 0.8 * _karnopp_shape(v)) / plant.A
        np.testing.assert_allclose(x3d, expected, rtol=1e-14)
