"""A store that says everything (issue 27 item 4): every parameter column's unit, `error`
always text, each row's own plugin parameters in compare, blank cells for missing values,
a run id on every row. Read back with polars and DuckDB, not our own reader."""

import json

import duckdb
import pandas as pd
import polars as pl
import pyarrow.parquet as pq
import pytest

from tests.conftest import base_experiment


def _c2_pi_sweep(write_experiment, cli, tmp_path):
    """A sweep over C2 and PI, each with a gain of its own swept, and the plant's a."""
    doc = base_experiment(
        experiment={"duration": 0.3},
        sweep={
            "grid": {
                "controller.model": ["alleyne-c2", "pi"],
                "controller.alleyne-c2.K3": [1e-11, 2e-11],
                "controller.pi.Kp": [1e-4, 2e-4],
                "plant.a": [1.5e10],
            }
        },
    )
    c2 = {k: v for k, v in doc["controller"].items() if k not in ("model", "K3")}
    doc["controller"] = {"model": "alleyne-c2", "alleyne-c2": c2, "pi": {"Ki": 0.05}}
    result = cli("run", write_experiment(doc, "mixed.toml"), "--out", tmp_path / "mixed")
    assert result.exit_code == 0, result.output
    return tmp_path / "mixed"


def test_every_parameter_column_has_its_unit_in_units_parquet(write_experiment, cli, tmp_path):
    run = _c2_pi_sweep(write_experiment, cli, tmp_path)
    units = duckdb.sql(
        f"""select "column", unit from '{run}/units.parquet' where file = 'cases'"""
    ).df()
    as_dict = dict(zip(units["column"], units["unit"], strict=True))
    cases = pq.read_schema(run / "cases.parquet")
    assert set(as_dict) == set(cases.names), "a row for every column"
    # what ehcli plugins show and the plant's table declare
    assert as_dict["plant.a"] == "Pa/m"
    assert as_dict["controller.alleyne-c2.K3"] == "m/Pa"
    assert as_dict["controller.pi.Kp"] == "V/N"
    assert as_dict["controller.model"] == ""
    # the field metadata says the same
    assert cases.field("controller.pi.Kp").metadata[b"unit"] == b"V/N"


def test_compare_shows_each_rows_own_plugin_parameters_with_units(write_experiment, cli, tmp_path):
    run = _c2_pi_sweep(write_experiment, cli, tmp_path)
    document = json.loads(cli("compare", run, "--format", "json").output)
    rows = {
        (r["controller.model"], r["controller.alleyne-c2.K3"], r["controller.pi.Kp"]): r
        for r in document["rows"]
    }
    c2 = rows["alleyne-c2", 2e-11, 1e-4]
    pi = rows["pi", 1e-11, 2e-4]
    # C2's rows have C2's gains (the swept K3 among them), PI's rows PI's
    assert c2["controller.K3"] == 2e-11 and c2["controller.rho_K"] == 5e-8
    assert c2["controller.Kp"] is None and c2["controller.Ki"] is None
    assert pi["controller.Kp"] == 2e-4 and pi["controller.Ki"] == 0.05
    assert pi["controller.K3"] is None and pi["controller.rho_K"] is None
    units = document["units"]
    assert set(units) == set(document["columns"])
    assert units["controller.K3"] == "m/Pa" and units["controller.Kp"] == "V/N"
    assert units["controller.Ki"] == "V/(N s)" and units["controller.velocity_cutoff"] == "Hz"
    assert units["rms_error"] == "N" and "plant.a" not in units  # one value: not shown
    # the text table: a missing value is blank, never "nan"
    table = cli("compare", run).output
    assert "nan" not in table.lower() and "None" not in table


def _failing_run(write_experiment, cli, tmp_path, monkeypatch, out, fail):
    from ehcli.run import batch

    real = batch.simulate_batch

    def second_fails(cases, *args, **kwargs):
        if fail and any(c.index == 1 for c in cases):
            raise RuntimeError("a plugin raised")
        return real(cases, *args, **kwargs)

    monkeypatch.setattr(batch, "simulate_batch", second_fails)
    doc = base_experiment(
        experiment={"duration": 0.2},
        sweep={"grid": {"controller.K3": [1e-11, 2e-11, 3e-11]}, "batch_size": 1},
    )
    result = cli("run", write_experiment(doc, f"{out}.toml"), "--out", tmp_path / out)
    assert result.exit_code == (1 if fail else 0), result.output
    monkeypatch.setattr(batch, "simulate_batch", real)
    return tmp_path / out


def test_polars_and_duckdb_scan_a_run_with_a_failure_beside_one_without(
    write_experiment, cli, tmp_path, monkeypatch
):
    # issue 27: error was typed Null when no case failed, and polars refused the two
    # together (SchemaError: String != Null)
    clean = _failing_run(write_experiment, cli, tmp_path, monkeypatch, "clean", fail=False)
    failed = _failing_run(write_experiment, cli, tmp_path, monkeypatch, "failed", fail=True)
    files = [str(clean / "cases.parquet"), str(failed / "cases.parquet")]
    both = pl.scan_parquet(files).collect()
    assert both.height == 6 and both.schema["error"] == pl.String
    assert (
        both.filter(pl.col("status") == "failed")["error"]
        .to_list()[0]
        .startswith("simulation failed")
    )
    assert both["error"].null_count() == 5
    # each row says which run it is of: the id run.json has
    ids = {json.loads((run / "run.json").read_text())["run_id"] for run in (clean, failed)}
    assert set(both["run_id"].unique().to_list()) == ids and len(ids) == 2
    by_duckdb = duckdb.sql(
        f'select run_id, "case", status, error from read_parquet({files!r}) order by run_id'
    ).df()
    assert len(by_duckdb) == 6 and (by_duckdb["status"] == "failed").sum() == 1
    assert pd.read_parquet(clean / "cases.parquet")["error"].isna().all()


@pytest.mark.parametrize("fmt", ["table", "markdown"])
def test_text_tables_of_a_run_with_a_failure_have_no_nan(
    write_experiment, cli, tmp_path, monkeypatch, fmt
):
    failed = _failing_run(write_experiment, cli, tmp_path, monkeypatch, "f", fail=True)
    text = cli("compare", failed, "--format", fmt).output
    assert "nan" not in text.lower()
    listed = cli("runs", tmp_path).output
    assert "nan" not in listed.lower()


def test_runs_of_a_run_with_no_ok_case_says_so_not_nan(
    write_experiment, cli, tmp_path, monkeypatch
):
    from ehcli.run import batch

    def raises(*args, **kwargs):
        raise RuntimeError("a plugin raised")

    monkeypatch.setattr(batch, "simulate_batch", raises)
    doc = base_experiment(experiment={"duration": 0.2})
    assert cli("run", write_experiment(doc), "--out", tmp_path / "bad").exit_code == 1
    listed = cli("runs", tmp_path / "bad").output
    assert "1 failed" in listed and "mean rms_error none (no ok case)" in listed
    assert "nan" not in listed.lower()
    text = cli("compare", tmp_path / "bad").output
    assert "nan" not in text.lower() and "failed" in text  # main's status column
