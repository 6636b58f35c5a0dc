"""A plugin that breaks fails its own cases only; a diverging case is frozen, its mates finish."""

import numpy as np
import pandas as pd

from tests.conftest import base_experiment


def test_friction_plugin_failing_at_construction_fails_only_its_batch(
    write_experiment, cli, tmp_path, monkeypatch
):
    from ehcli_builtin.coulomb import Coulomb

    from ehcli.plugin.registry import load_plugin

    def broken(self):
        raise RuntimeError("table of coefficients missing")

    # loaded (and smoke-stepped) first: a plugin that passes its load checks and
    # fails only when a batch builds it
    load_plugin("friction", "coulomb", "test")
    monkeypatch.setattr(Coulomb, "kernel_params", broken)
    doc = base_experiment(
        experiment={"duration": 0.1}, sweep={"grid": {"friction.model": ["none", "coulomb"]}}
    )
    result = cli("run", write_experiment(doc), "--out", tmp_path / "r")
    assert result.exit_code == 1
    cases = pd.read_parquet(tmp_path / "r" / "cases.parquet").set_index("friction.model")
    assert cases.loc["none", "status"] == "ok"
    assert cases.loc["coulomb", "status"] == "failed"
    assert "friction model 'coulomb' failed to start" in cases.loc["coulomb", "error"]
    assert "table of coefficients missing" in cases.loc["coulomb", "error"]


def test_diverging_case_is_frozen_and_its_batch_mates_finish(write_experiment, cli, tmp_path):
    # a valve lag of 10 us under a single 1 ms RK4 step is far outside the integrator's
    # stability region: that case blows up, its batch-mate with the real valve does not
    doc = base_experiment(
        experiment={"duration": 1.0, "substeps": 1}, sweep={"grid": {"plant.tau": [3e-3, 1e-5]}}
    )
    result = cli("run", write_experiment(doc), "--out", tmp_path / "d")
    assert result.exit_code == 0, "a diverged case ran: it is a result, not a failure"
    cases = pd.read_parquet(tmp_path / "d" / "cases.parquet")
    assert list(cases["status"]) == ["ok", "diverged"]
    assert "diverged at t=" in cases["error"][1]
    t_div = float(cases["error"][1].split("t=")[1].split()[0])
    assert 0.0 < t_div < 1.0
    ts = pd.read_parquet(tmp_path / "d" / "timeseries" / "case-000001.parquet")
    after = ts[ts["t"] >= t_div]
    assert len(after) > 1 and (after["p_load"].nunique() == 1), "frozen from then on"
    mate = pd.read_parquet(tmp_path / "d" / "timeseries" / "case-000000.parquet")
    assert np.all(np.isfinite(mate["p_load"])) and cases["rms_error"][0] < 50.0
