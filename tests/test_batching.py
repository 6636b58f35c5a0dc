"""Arrays of cases: a batch gives, case by case, exactly what separate runs give."""

import numpy as np
import pandas as pd
import pytest

from ehcli.config import load_experiment
from ehcli.run.planning import plan_batches
from ehcli.store import RunFolder
from tests.conftest import REPO, base_experiment


def read_timeseries(run, case):
    return RunFolder(run).read_case(case)[0]


K3_VALUES = [1.0e-11, 1.5e-11, 2.0e-11]


def test_grid_batch_equals_single_runs(write_experiment, cli, tmp_path):
    # no sensor noise: the single runs are case 0 of their own sweep, and must
    # still equal cases 0, 1, 2 of the batch
    grid = base_experiment(sweep={"grid": {"controller.K3": K3_VALUES}})
    path = write_experiment(grid)
    assert len(plan_batches(load_experiment(path).cases)) == 1, "the grid must be one batch"
    assert cli("run", path, "--out", tmp_path / "batch").exit_code == 0
    single = write_experiment(base_experiment(), "single.toml")
    for case, k3 in enumerate(K3_VALUES):
        out = tmp_path / f"single{case}"
        assert cli("run", single, "--out", out, "--set", f"controller.K3={k3}").exit_code == 0
        alone = read_timeseries(out, 0).drop(columns="case")
        batched = read_timeseries(tmp_path / "batch", case).drop(columns="case")
        pd.testing.assert_frame_equal(alone, batched, check_exact=True)


def test_noisy_case_is_the_same_in_any_batch(write_experiment, cli, tmp_path):
    noisy = base_experiment(
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        sweep={"grid": {"controller.K3": K3_VALUES}},
    )
    path = write_experiment(noisy)
    assert cli("run", path, "--out", tmp_path / "one-batch").exit_code == 0
    assert cli("run", path, "--out", tmp_path / "singles", "--batch-size", 1).exit_code == 0
    for case in range(3):
        a = read_timeseries(tmp_path / "one-batch", case)
        b = read_timeseries(tmp_path / "singles", case)
        pd.testing.assert_frame_equal(a, b, check_exact=True)
    # and the cases did get different noise
    first, second = (read_timeseries(tmp_path / "singles", c)["meas.p_load"] for c in (0, 1))
    assert not np.array_equal(
        first - read_timeseries(tmp_path / "singles", 0)["p_load"],
        second - read_timeseries(tmp_path / "singles", 1)["p_load"],
    )


def test_cases_with_different_plugins_go_to_different_batches(write_experiment):
    doc = base_experiment(
        sweep={"grid": {"friction.model": ["none", "karnopp-stribeck"], "controller.K3": K3_VALUES}}
    )
    batches = plan_batches(load_experiment(write_experiment(doc)).cases)
    assert sorted(len(b) for b in batches) == [3, 3]
    for batch in batches:
        assert len({case.config.friction.model for case in batch}) == 1


def test_friction_model_sweep_uses_each_models_subtable():
    experiment = load_experiment(REPO / "experiments/friction/compare-models.toml")
    batches = plan_batches(experiment.cases)
    assert len(batches) == 6 and all(len(b) == 1 for b in batches)
    by_model = {c.config.friction.model: c.friction_params for c in experiment.cases}
    assert by_model["lugre"].sigma2 == 300.0 and by_model["lugre"].sigma0 == 1.0e6
    assert by_model["coulomb-viscous"].viscous == 300.0
    assert by_model["exp-stribeck"].v_s == 0.03


@pytest.mark.parametrize("friction", ["none", "karnopp-stribeck", "lugre"])
def test_threaded_batch_equals_serial_single_runs(write_experiment, cli, tmp_path, friction):
    # 20 cases run on numba's threads (batches of 16 or more) against 20 serial singles;
    # with stick-slip friction (the kernel's output and the stick mode) and with a
    # friction state (LuGre's z), each written per case by the threads
    k3 = [1.0e-11 + i * 5.0e-13 for i in range(20)]
    doc = base_experiment(
        experiment={"duration": 0.6},
        friction={"model": friction},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        sweep={"grid": {"controller.K3": k3}},
    )
    path = write_experiment(doc)
    assert cli("run", path, "--out", tmp_path / "threads").exit_code == 0
    assert cli("run", path, "--out", tmp_path / "serial", "--batch-size", 1).exit_code == 0
    for case in (0, 7, 19):
        pd.testing.assert_frame_equal(
            read_timeseries(tmp_path / "threads", case),
            read_timeseries(tmp_path / "serial", case),
            check_exact=True,
        )


def test_jobs_split_one_batch_so_every_process_works(write_experiment, cli, tmp_path):
    """--jobs 2 on a sweep that fits one batch: two processes, the same store."""
    from ehcli.run.planning import split_for_jobs

    doc = base_experiment(
        experiment={"duration": 0.3}, sweep={"grid": {"controller.K3": K3_VALUES}}
    )
    path = write_experiment(doc)
    assert cli("run", path, "--out", tmp_path / "one").exit_code == 0
    assert cli("run", path, "--out", tmp_path / "two", "--jobs", 2).exit_code == 0
    one, two = (RunFolder(tmp_path / name) for name in ("one", "two"))
    assert one.info()["executor"] == "inline" and one.info()["processes"] == 1
    info = two.info()
    assert (info["executor"], info["processes"], info["timings"]["batches"]) == ("processes", 2, 2)
    assert info["threads_per_process"] >= 1
    pd.testing.assert_frame_equal(
        one.read_cases()[0].drop(columns="run_id"),
        two.read_cases()[0].drop(columns="run_id"),
        check_exact=True,
    )
    for case in range(3):
        pd.testing.assert_frame_equal(
            read_timeseries(tmp_path / "one", case), read_timeseries(tmp_path / "two", case)
        )
    cases = load_experiment(path).cases
    assert [len(b) for b in split_for_jobs([cases], 2)] == [2, 1]
    assert [len(b) for b in split_for_jobs([cases[:1]], 4)] == [1]
    assert [len(b) for b in split_for_jobs([cases], 8)] == [1, 1, 1]
