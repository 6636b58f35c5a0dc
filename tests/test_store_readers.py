"""The store as data tools read it: pandas, DuckDB and polars, without options.

Issue 15 item 1: a sweep over controllers wrote time-series parts with
different ``ctrl.*`` columns; ``pd.read_parquet(folder)`` dropped columns,
DuckDB's glob failed with "schema mismatch", polars raised SchemaError.
"""

import duckdb
import numpy as np
import pandas as pd
import polars as pl

from tests.conftest import base_experiment


def _mixed_sweep(write_experiment, cli, tmp_path):
    doc = base_experiment(
        experiment={"duration": 0.3},
        sweep={"grid": {"controller.model": ["alleyne-c2", "pi"]}},
        output={"timeseries": "all"},
    )
    # the C2 keys go in [controller.alleyne-c2], PI's in [controller.pi]
    c2 = {k: v for k, v in doc["controller"].items() if k != "model"}
    doc["controller"] = {"model": "alleyne-c2", "alleyne-c2": c2, "pi": {"Kp": 1e-3, "Ki": 0.2}}
    result = cli("run", write_experiment(doc, "mixed.toml"), "--out", tmp_path / "mixed")
    assert result.exit_code == 0, result.output
    return tmp_path / "mixed"


def test_a_mixed_controller_sweep_reads_with_pandas_duckdb_and_polars(
    write_experiment, cli, tmp_path
):
    run = _mixed_sweep(write_experiment, cli, tmp_path)
    parts = sorted((run / "timeseries").glob("*.parquet"))
    assert len(parts) == 2
    by_pandas = pd.read_parquet(run / "timeseries")
    by_duckdb = duckdb.sql(f"select * from '{run}/timeseries/*.parquet'").df()
    by_polars = pl.scan_parquet(f"{run}/timeseries/*.parquet").collect()
    for frame_columns in (list(by_pandas.columns), list(by_duckdb.columns), by_polars.columns):
        # every part has every column: C2's adapted gains and PI's error alike
        assert "ctrl.Ka_pos" in frame_columns and "ctrl.error" in frame_columns
    assert len(by_pandas) == len(by_duckdb) == by_polars.height == 600
    c2 = by_pandas[by_pandas["case"] == 0]
    pi = by_pandas[by_pandas["case"] == 1]
    assert c2["ctrl.error"].isna().all() and np.isfinite(c2["ctrl.Ka_pos"]).all()
    assert pi["ctrl.Ka_pos"].isna().all() and np.isfinite(pi["ctrl.error"]).all()


def test_units_are_a_table_duckdb_users_can_join(write_experiment, cli, tmp_path):
    run = _mixed_sweep(write_experiment, cli, tmp_path)
    units = duckdb.sql(f"select * from '{run}/units.parquet'").df()
    assert set(units.columns) >= {"file", "column", "unit"}
    as_dict = {(r.file, r.column): r.unit for r in units.itertuples()}
    assert as_dict["cases", "rms_error"] == "N"
    assert as_dict["timeseries", "force"] == "N"
    assert as_dict["timeseries", "ctrl.Ka_pos"] == "s"
    assert as_dict["timeseries", "p_load"] == "Pa"


def test_reading_a_run_imports_no_numba(write_experiment, cli, tmp_path):
    # a reader needs the plugins' declarations (units, parameters), not their smoke step:
    # a built-in's step runs its compiled kernel, which loads numba (a second and 150 MB,
    # and a reader under a 1 GB address-space limit failed)
    import subprocess
    import sys
    import textwrap

    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    assert cli("run", path, "--out", "r").exit_code == 0
    readers = [["plot", "r", "-o", "p.png"], ["compare", "r"], ["export", "r", "-o", "e.parquet"]]
    code = textwrap.dedent(
        f"""
        import sys
        from ehcli.cli import main
        for args in {readers!r}:
            try:
                main(args)
            except SystemExit as exit:
                assert not exit.code, args
        print("numba" in sys.modules)
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout
