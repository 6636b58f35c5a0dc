"""The store: column names, units, run.json, experiment.toml as run, atomic replacement."""

import json
import tomllib

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from tests.conftest import METRICS, base_experiment

TIMESERIES = ["case", "t", "x", "v", "p_load", "x_spool", "u", "force", "force_ref"]


@pytest.fixture
def stored_run(write_experiment, cli, tmp_path):
    doc = base_experiment(
        experiment={"duration": 0.5}, sweep={"grid": {"controller.K3": [1e-11, 2e-11]}}
    )
    path = write_experiment(doc)
    result = cli("run", path, "--set", "plant.c_neg=7e9")
    assert result.exit_code == 0, result.output
    return tmp_path / "results" / "t", result


def test_layout_and_columns(stored_run):
    run_dir, result = stored_run
    assert "results/t" in result.output
    assert sorted(p.name for p in run_dir.iterdir()) == [
        "cases.parquet",
        "experiment.toml",
        "run.json",
        "timeseries",
        "units.parquet",
    ]
    assert sorted(p.name for p in (run_dir / "timeseries").iterdir()) == [
        "case-000000.parquet",
        "case-000001.parquet",
    ]
    ts = pq.read_table(run_dir / "timeseries" / "case-000001.parquet")
    assert ts.column_names[: len(TIMESERIES)] == TIMESERIES
    assert {"ctrl.Ka_pos", "ctrl.Ka_neg", "x_hat", "v_hat", "a_hat", "force_hat"} <= set(
        ts.column_names
    )
    assert set(ts.column("case").to_pylist()) == {1}
    assert ts.schema.field("p_load").metadata[b"unit"] == b"Pa"
    assert json.loads(ts.schema.metadata[b"ehcli.units"])["force"] == "N"
    cases = pq.read_table(run_dir / "cases.parquet")
    assert cases.column_names == [
        "run_id",
        "case",
        "status",
        "error",
        "plant.c_neg",
        "controller.K3",
        *METRICS,
        "force_hat_rms_error",
        "force_hat_lag_ms",
    ]
    assert cases.column("controller.K3").to_pylist() == [1e-11, 2e-11]
    assert cases.column("plant.c_neg").to_pylist() == [7e9, 7e9]
    assert cases.column("status").to_pylist() == ["ok", "ok"]
    assert cases.schema.field("rms_error").metadata[b"unit"] == b"N"
    # every parameter column has its unit, from the tables' and the plugin's declarations
    assert cases.schema.field("plant.c_neg").metadata[b"unit"] == b"Pa^0.5/(m s)"
    assert cases.schema.field("controller.K3").metadata[b"unit"] == b"m/Pa"
    # the run's id on every row, as in run.json; error a text column though no case failed
    info = json.loads((run_dir / "run.json").read_text())
    assert set(cases.column("run_id").to_pylist()) == {info["run_id"]}
    assert (
        info["run_id"].startswith("t-20") and cases.schema.field("error").type == pa.large_string()
    )


def test_run_json_and_experiment_as_run(stored_run):
    run_dir, _ = stored_run
    info = json.loads((run_dir / "run.json").read_text())
    assert info["seed"] == 3 and info["n_cases"] == 2
    assert {"ehcli", "numpy", "numba", "python"} <= set(info["versions"])
    assert info["plugins"]["controller:alleyne-c2"]["distribution"] == "ehcli-builtin"
    assert len(info["config_hash"]) == 64
    assert "wall_seconds" in info["timings"]
    as_run = tomllib.loads((run_dir / "experiment.toml").read_text())
    assert as_run["plant"]["c_neg"] == 7e9
    assert as_run["sweep"]["grid"]["controller.K3"] == [1e-11, 2e-11]


def test_failed_run_leaves_previous_results_intact(stored_run, write_experiment, cli, monkeypatch):
    run_dir, _ = stored_run
    before = (run_dir / "cases.parquet").read_bytes()

    def explode(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("ehcli.run.batch.simulate_batch", explode)
    path = write_experiment(base_experiment(experiment={"duration": 0.5}))
    result = cli("run", path)
    assert result.exit_code == 130
    assert "interrupted after 0 of 1 cases" in result.stderr and "--resume" in result.stderr
    assert (run_dir / "cases.parquet").read_bytes() == before
    # what the interrupted run did is kept aside, for --resume, not over the old results
    assert [p.name for p in run_dir.parent.iterdir() if p.name.startswith(".")] == [".t.partial"]


def test_controller_failure_is_a_failed_case_and_exit_1(
    write_experiment, cli, monkeypatch, tmp_path
):
    from ehcli_builtin.simplified import AlleyneC2

    def broken_step(self, t, meas, ref):
        raise RuntimeError("gain table missing")

    monkeypatch.setattr(AlleyneC2, "step", broken_step)
    monkeypatch.setattr(AlleyneC2, "compiled", lambda self: None)  # the numpy step runs
    result = cli("run", write_experiment(base_experiment(experiment={"duration": 0.1})))
    assert result.exit_code == 1
    cases = pq.read_table(tmp_path / "results" / "t" / "cases.parquet").to_pylist()
    assert cases[0]["status"] == "failed"
    assert "gain table missing" in cases[0]["error"] and "t=0 s" in cases[0]["error"]
