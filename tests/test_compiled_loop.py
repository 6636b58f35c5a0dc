"""The compiled loop against the numpy loop: the same numbers, bit for bit.

The second method is the Python loop over samples calling the controller's
numpy ``step`` (``simulate_batch(..., compiled=False)``), itself checked
against solve_ivp, filterpy and the paper elsewhere. The built-in
controllers' numpy ``step`` runs the same per-case kernel as the compiled
loop (ehcli_builtin.force_law), so what is compared is the two drivers: the
sensors, the estimators, the inputs, the friction's estimate (the model's
numpy ``estimate`` in one, its compiled one in the other). Every recorded
column must be equal (NaN where NaN), for each controller with a compiled
step and the settings its kernel branches on; and the conformance check
compares each kernel with its numpy step on nominal inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO, base_experiment

from ehcli.api import check_compiled_step, check_friction_model
from ehcli.config import load_experiment
from ehcli.engine.loop import loop_of, simulate_batch
from ehcli.plugin.registry import load_plugin
from ehcli.run.planning import plan_batches

NOISY = {"position_noise": 1.0e-6, "pressure_noise": 2.0e4, "spool_noise": 1.0e-7}


def _assert_same(cases):
    compiled = simulate_batch(cases, None, True, compiled=True)
    reference = simulate_batch(cases, None, True, compiled=False)
    assert reference.loop == "numpy" and reference.loop_reason == "the numpy loop was asked for"
    assert list(compiled.columns) == list(reference.columns)
    for name, values in reference.columns.items():
        np.testing.assert_array_equal(compiled.columns[name], values, err_msg=name)
    np.testing.assert_array_equal(compiled.diverged_at, reference.diverged_at)
    return compiled


def _cases(write_experiment, replace_controller=None, **tables):
    """Cases of a 0.6 s experiment; ``replace_controller`` replaces the whole table."""
    doc = base_experiment(experiment={"duration": 0.6}, **tables)
    if replace_controller is not None:
        doc["controller"] = replace_controller
    return load_experiment(write_experiment(doc)).cases


#: fig10-full's gains (the full controller, switched adaptation on a)
FULL = {
    "model": "alleyne-full",
    "k3": 149.6,
    "k4": 1662.0,
    "coupling": 9.962e-22,
    "gamma_a": 6.642e6,
    "derivative_cutoff": 449.9,
}

CONFIGURATIONS = {
    "c2 butterworth, no estimator": {},
    "c2 kalman, feedforward desired-sign, noise": {
        "estimator": {"model": "constant-acceleration", "bandwidth": 58.0},
        "friction": {"model": "karnopp-stribeck"},
        "sensors": NOISY,
        "controller": {
            "velocity": "kalman",
            "friction_feedforward": True,
            "feedforward_velocity": "desired-sign",
            "feedforward_lead": 0.002,
        },
    },
    "c2 measured feedforward, force loop on the filtered estimate, LuGre": {
        "friction": {"model": "lugre"},
        "controller": {
            "friction_feedforward": True,
            "force_loop_Ki": 5.0,
            "pressure_cutoff": 200.0,
        },
    },
    "c2ff butterworth estimator, desired feedforward, exp-stribeck, quantized": {
        "estimator": {"model": "butterworth", "cutoff": 60.0},
        "friction": {"model": "exp-stribeck"},
        "sensors": {**NOISY, "position_quantum": 1e-6, "pressure_quantum": 1e4},
        "controller": {
            "model": "alleyne-c2ff",
            "friction_feedforward": True,
            "feedforward_velocity": "desired",
            "force_loop_Ki": 2.0,
        },
    },
    "c1 true velocity, constant-jerk kalman, coulomb": {
        "estimator": {"model": "constant-jerk", "bandwidth": 40.0},
        "friction": {"model": "coulomb-viscous"},
        "sensors": NOISY,
        "controller": {"model": "alleyne-c1", "velocity": "true", "friction_feedforward": True},
    },
    "c2 hydraulic estimator, its model 20 % off, karnopp, noise": {
        "estimator": {"model": "hydraulic", "plant": {"c_neg": 8e9, "a": 1.2e10}},
        "friction": {"model": "karnopp-stribeck"},
        "sensors": NOISY,
        "controller": {
            "velocity": "kalman",
            "friction_feedforward": True,
            "feedforward_velocity": "desired-sign",
        },
    },
    # the full backstepping controller (eq. 22): both adaptations, the friction feedforward
    # with its on-line magnitude, the filtered force estimate, the hydraulic estimator
    "full switched-a, kalman, measured feedforward, noise": {
        "estimator": {"model": "constant-acceleration", "bandwidth": 43.0},
        "friction": {"model": "karnopp-stribeck"},
        "sensors": NOISY,
        "controller": {**FULL, "velocity": "kalman", "friction_feedforward": True},
    },
    "full gradient-c, desired-sign feedforward adapted (friction_rate), LuGre": {
        "estimator": {"model": "constant-acceleration", "bandwidth": 48.0},
        "friction": {"model": "lugre"},
        "sensors": NOISY,
        "controller": {
            **FULL,
            "adaptation": "gradient-c",
            "gamma_c": 1.0e5,
            "c0": 6.4e9,
            "velocity": "kalman",
            "friction_feedforward": True,
            "feedforward_velocity": "desired-sign",
            "feedforward_lead": 0.002,
            "friction_rate": 30.0,
            "friction_min_speed": 0.0,
            "friction_holdoff": 0.0,
        },
    },
    "full butterworth velocity, adapted feedforward on the filtered force, force loop": {
        "friction": {"model": "karnopp-stribeck"},
        "controller": {
            **FULL,
            "friction_feedforward": True,
            "feedforward_velocity": "desired",
            "friction_rate": 30.0,
            "friction_min_speed": 0.0,
            "friction_holdoff": 0.0,
            "force_loop_Ki": 2.0,
            "pressure_cutoff": 200.0,
        },
    },
    "full hydraulic estimator, no adaptation, coulomb-viscous, quantized": {
        "estimator": {"model": "hydraulic", "plant": {"c_neg": 8e9, "a": 1.2e10}},
        "friction": {"model": "coulomb-viscous"},
        "sensors": {**NOISY, "position_quantum": 1e-6},
        "controller": {
            **FULL,
            "adaptation": "none",
            "velocity": "kalman",
            "friction_feedforward": True,
        },
    },
}


@pytest.mark.parametrize("name", CONFIGURATIONS)
def test_compiled_loop_equals_the_numpy_loop(name, write_experiment):
    tables = dict(CONFIGURATIONS[name])
    replace = tables.pop("controller") if name.startswith("full") else None  # not C2's keys
    cases = _cases(write_experiment, replace, **tables)
    assert loop_of(cases) == ("compiled", ""), "this configuration should run compiled"
    compiled = _assert_same(cases)
    assert compiled.loop == "compiled" and compiled.loop_reason == ""


def test_pi_compiled_equals_numpy_with_saturation(write_experiment):
    # gains high enough to saturate: the conditional integration's branch is taken
    controller = {"model": "pi", "Kp": 0.05, "Ki": 50.0, "pressure_cutoff": 100.0}
    cases = _cases(write_experiment, replace_controller=controller, sensors=NOISY)
    compiled = _assert_same(cases)
    assert np.any(np.abs(compiled.columns["u"]) >= 10.0), "the command never saturated"


def test_a_threaded_batch_of_varied_cases_equals_the_numpy_loop(write_experiment):
    # 20 cases (>= PARALLEL_MIN_CASES: numba's threads), K3 and the plant varied per case
    doc = base_experiment(
        experiment={"duration": 0.3},
        sensors=NOISY,
        friction={"model": "karnopp-stribeck"},
        estimator={"model": "constant-acceleration", "bandwidth": 58.0},
        controller={"velocity": "kalman", "friction_feedforward": True},
        sweep={
            "grid": {
                "controller.K3": [1.0e-11, 1.5e-11, 2.0e-11, 2.5e-11],
                "plant.a": [1.4e10, 1.45e10, 1.5e10, 1.55e10, 1.6e10],
            }
        },
    )
    experiment = load_experiment(write_experiment(doc))
    (batch,) = plan_batches(experiment.cases)
    assert len(batch) == 20
    _assert_same(batch)


def test_a_threaded_batch_with_the_hydraulic_estimator_equals_the_numpy_loop(write_experiment):
    # the hydraulic filter's scratch is each case's own on numba's threads
    doc = base_experiment(
        experiment={"duration": 0.3},
        sensors=NOISY,
        estimator={"model": "hydraulic", "plant": {"c_neg": 8e9}},
        controller={"velocity": "kalman"},
        sweep={"grid": {"plant.c_neg": [5e9, 6e9, 7e9, 8e9, 9e9]}, "repeat": 4},
    )
    experiment = load_experiment(write_experiment(doc))
    (batch,) = plan_batches(experiment.cases)
    assert len(batch) == 20
    _assert_same(batch)


def test_a_diverging_case_diverges_alike(write_experiment):
    # a 10 us valve lag under one 1 ms RK4 step (as in test_isolation): that case blows
    # up and freezes, its batch-mate does not; the estimator then sees what it froze at
    doc = base_experiment(
        experiment={"duration": 0.6, "substeps": 1},
        estimator={"model": "constant-acceleration", "bandwidth": 58.0},
        controller={"velocity": "kalman"},
        sweep={"grid": {"plant.tau": [3e-3, 1e-5]}},
    )
    compiled = _assert_same(load_experiment(write_experiment(doc)).cases)
    assert np.isnan(compiled.diverged_at[0]) and np.isfinite(compiled.diverged_at[1])


def test_a_subclass_that_does_not_declare_compiled_runs_its_own_step(write_experiment):
    from ehcli_builtin.simplified import AlleyneC2

    calls = []

    class Louder(AlleyneC2):  # changes the law, inherits compiled(): must not run compiled
        def step(self, t, meas, ref):
            calls.append(t)
            return 2.0 * super().step(t, meas, ref)

    cases = _cases(write_experiment)
    for case in cases:
        case.controller_cls = Louder
    result = simulate_batch(cases)
    assert len(calls) == 600, "the subclass's own step ran at every sample"
    plain = simulate_batch(_cases(write_experiment))
    assert not np.array_equal(result.columns["u"], plain.columns["u"])


@pytest.mark.parametrize(
    "estimator",
    [
        {"model": "constant-acceleration", "bandwidth": 58.0, "smooth": True},
        {"model": "constant-jerk", "bandwidth": 40.0, "smooth": True},
        {"model": "butterworth", "cutoff": 60.0, "smooth": True},
    ],
)
def test_a_smoothing_estimator_runs_compiled_and_smooths_alike(estimator, write_experiment):
    # the compiled loop fills the estimator's history; its smoother (numpy) runs after
    cases = _cases(write_experiment, estimator=estimator, sensors=NOISY)
    assert loop_of(cases) == ("compiled", "")
    compiled = _assert_same(cases)
    assert np.all(np.isfinite(compiled.columns["force_hat_smooth"]))


def test_a_diverging_case_smooths_alike(write_experiment):
    doc = base_experiment(
        experiment={"duration": 0.6, "substeps": 1},
        estimator={"model": "constant-acceleration", "bandwidth": 58.0, "smooth": True},
        controller={"velocity": "kalman"},
        sweep={"grid": {"plant.tau": [3e-3, 1e-5]}},
    )
    _assert_same(load_experiment(write_experiment(doc)).cases)


def test_a_controller_without_a_compiled_step_says_so(write_experiment):
    from ehcli_builtin.simplified import AlleyneC2

    class Plain(AlleyneC2):  # inherits compiled() without declaring it
        pass

    cases = _cases(write_experiment)
    for case in cases:
        case.controller_cls = Plain
    assert loop_of(cases) == ("numpy", "controller 'alleyne-c2' has no compiled step")


def test_the_full_controllers_paper_files_run_compiled():
    for name in ("fig08-full-10hz", "fig09-full-square", "fig10-full"):
        cases = load_experiment(REPO / f"experiments/paper/{name}.toml").cases
        assert loop_of(cases) == ("compiled", ""), name


def test_fig14_runs_compiled_and_equals_the_numpy_loop():
    experiment = load_experiment(
        REPO / "experiments/paper/fig14-c2.toml", ["experiment.duration=3.0", "metrics.start=1.0"]
    )
    _assert_same(experiment.cases)


@pytest.mark.parametrize(
    "model, params",
    [
        ("alleyne-c2", {"velocity": "kalman", "friction_feedforward": True}),
        ("alleyne-c2ff", {"friction_feedforward": True, "feedforward_velocity": "desired-sign"}),
        ("alleyne-c1", {"force_loop_Ki": 3.0}),
        ("alleyne-full", {"velocity": "kalman", "friction_feedforward": True}),
        ("alleyne-full", {"adaptation": "gradient-c", "gamma_c": 1e5, "force_loop_Ki": 2.0}),
        ("pi", {"pressure_cutoff": 70.0}),
    ],
)
def test_conformance_of_the_builtin_compiled_steps(model, params):
    plugin = load_plugin("controller", model, "test")
    friction = load_plugin("friction", "karnopp-stribeck", "test")
    check_compiled_step(plugin, params, friction)


def test_a_compiled_step_that_differs_is_caught():
    from ehcli_builtin.force_law import PARAMS

    plugin = load_plugin("controller", "alleyne-c2", "test")

    class Off(plugin):  # type: ignore[misc, valid-type]
        def compiled(self):
            step = super().compiled()
            step.params[:, PARAMS.at.K3] *= 1.0 + 1e-9  # K3, by a part in 10^9
            return step

    with pytest.raises(AssertionError, match="command differs"):
        check_compiled_step(Off, {"velocity": "kalman"})


@pytest.mark.parametrize("model", ["karnopp-stribeck", "exp-stribeck", "lugre", "coulomb", "none"])
def test_friction_estimate_kernels_equal_estimate(model):
    check_friction_model(load_plugin("friction", model, "test"))
