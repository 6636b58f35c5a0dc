"""Same file and seed -> identical Parquet contents; another seed -> other noise."""

import pyarrow.parquet as pq

from tests.conftest import base_experiment


def tables(run_dir):
    ts = pq.read_table(run_dir / "timeseries")
    # each run has an id of its own (run_id): the rest is the same to the byte
    return pq.read_table(run_dir / "cases.parquet").drop_columns("run_id"), ts


def test_same_seed_same_contents_other_seed_other_noise(write_experiment, cli, tmp_path):
    doc = base_experiment(
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4, "spool_noise": 1e-7},
        friction={"model": "karnopp-stribeck"},
    )
    path = write_experiment(doc)
    for out in ("a", "b"):
        assert cli("run", path, "--out", tmp_path / out).exit_code == 0
    assert cli("run", path, "--out", tmp_path / "c", "--set", "experiment.seed=4").exit_code == 0
    cases_a, ts_a = tables(tmp_path / "a")
    cases_b, ts_b = tables(tmp_path / "b")
    assert cases_a.equals(cases_b)
    assert ts_a.equals(ts_b)
    _, ts_c = tables(tmp_path / "c")
    assert ts_c.column("meas.p_load") != ts_a.column("meas.p_load")
    assert ts_c.column("t").equals(ts_a.column("t"))
