"""The Python API for notebooks (``ehcli.run_file``, ``ehcli.open``) over the CLI's store."""

import json

import matplotlib
import numpy as np
import pandas as pd
import pytest

import ehcli
from ehcli.errors import UserError
from tests.conftest import base_experiment

matplotlib.use("Agg")


def test_run_file_then_open_read_the_same_store_the_cli_writes(write_experiment, cli, tmp_path):
    path = write_experiment(
        base_experiment(
            experiment={"duration": 0.4}, sweep={"grid": {"controller.K3": [1e-11, 2e-11]}}
        )
    )
    run = ehcli.run_file(
        path, set={"controller.rho_K": 4e-8, "metrics.start": 0.1}, out=tmp_path / "nb"
    )
    assert isinstance(run, ehcli.Run) and run.path.resolve() == (tmp_path / "nb").resolve()
    cases = run.cases
    assert list(cases["case"]) == [0, 1] and list(cases["controller.K3"]) == [1e-11, 2e-11]
    assert run.units["rms_error"] == "N"
    assert run.config["controller"]["rho_K"] == 4e-8  # the override, as run
    assert run.info["n_cases"] == 2
    series = run.timeseries(cases=[1], columns=["force", "force_ref"])
    assert list(series.columns) == ["case", "t", "force", "force_ref"]
    assert set(series["case"]) == {1} and len(series) == 400
    assert run.timeseries_units()["force"] == "N"
    # the CLI reads what the API wrote, and the API what the CLI wrote
    assert (
        cli(
            "run",
            path,
            "--out",
            tmp_path / "cli",
            "--set",
            "controller.rho_K=4e-8",
            "--set",
            "metrics.start=0.1",
        ).exit_code
        == 0
    )
    by_cli = ehcli.open(tmp_path / "cli")
    pd.testing.assert_frame_equal(by_cli.cases.drop(columns="run_id"), cases.drop(columns="run_id"))
    np.testing.assert_array_equal(by_cli.timeseries()["u"], run.timeseries()["u"])
    compared = run.compare(by_cli)
    assert list(compared.frame["run"]) == ["nb", "nb", "cli", "cli"]
    assert compared.units["rms_error"] == "N"
    document = json.loads(cli("compare", run.path, "--format", "json").output)
    assert [r["rms_error"] for r in document["rows"]] == list(cases["rms_error"])
    figure = run.plot(by_cli, cases=[0], window=(0.1, 0.3))
    assert len(figure.axes) >= 3


def test_open_refuses_a_folder_that_is_no_run(tmp_path):
    with pytest.raises(UserError, match="not an ehcli run"):
        ehcli.open(tmp_path)


def test_run_file_says_which_key_is_wrong(write_experiment, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    with pytest.raises(UserError, match="K3"):
        ehcli.run_file(path, set={"controller.K3": -1.0}, out=tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
