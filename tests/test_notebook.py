"""The Python API for notebooks (``ehcli.run_file``, ``ehcli.open``) over the CLI's store."""

import dataclasses
import io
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


def test_run_file_records_the_command_that_does_the_same_and_shows_progress(
    write_experiment, tmp_path, capsys
):
    # issue 27: the Python API had no jobs/executor/scheduler, showed no progress, and its
    # runs were recorded with the command `ehcli` alone (a kernel's argv)
    # (jobs=2 on real processes: the README's notebook block, run by tests/test_readme.py;
    # here in this process, where spawning workers would cost seconds)
    path = write_experiment(
        base_experiment(experiment={"duration": 0.2}, sweep={"repeat": 3, "batch_size": 1})
    )
    run = ehcli.run_file(path, set={"controller.K3": 3e-11}, out=tmp_path / "j")
    info = run.info
    assert info["executor"] == "inline" and info["processes"] == 1
    command = info["ehcli_command"]
    assert command == [
        "ehcli", "run", str(path), "--out", str(tmp_path / "j"), "--set", "controller.K3=3e-11",
    ]  # fmt: skip
    # the command does what the call did (here into another folder)
    from click.testing import CliRunner

    from ehcli.cli import main

    again = CliRunner().invoke(main, [*command[1:3], *command[5:], "--out", tmp_path / "again"])
    assert again.exit_code == 0, again.output
    pd.testing.assert_frame_equal(
        run.cases.drop(columns="run_id"),
        ehcli.open(tmp_path / "again").cases.drop(columns="run_id"),
    )
    # the progress, as the CLI's when not in Jupyter: plain lines on stderr
    assert "progress: 3/3 cases in" in capsys.readouterr().err
    quiet = ehcli.run_file(path, out=tmp_path / "q", progress=False)
    assert capsys.readouterr().err == ""
    assert quiet.info["ehcli_command"][-2:] == ["--out", str(tmp_path / "q")]


def test_run_file_in_jupyter_draws_tqdms_notebook_bar(
    write_experiment, tmp_path, monkeypatch, capsys
):
    # in a Jupyter kernel with ipywidgets the bar is tqdm.notebook's widget; here a
    # console tqdm stands in for the widget, recording what it is told
    import tqdm
    import tqdm.notebook

    from ehcli import notebook

    bars = []

    class Widget(tqdm.tqdm):
        def __init__(self, *args, **kwargs):
            kwargs["file"] = io.StringIO()
            super().__init__(*args, **kwargs)
            bars.append(self)

    monkeypatch.setattr(notebook, "_in_jupyter", lambda: True)
    monkeypatch.setattr(tqdm.notebook, "tqdm", Widget)
    path = write_experiment(base_experiment(experiment={"duration": 0.2}, sweep={"repeat": 2}))
    ehcli.run_file(path, out=tmp_path / "nb")
    (bar,) = bars
    assert bar.n == bar.total == 2 * 200  # samples x cases, every one done
    assert bar.desc == "2/2 cases" and bar.leave
    out = capsys.readouterr()
    assert "2/2 cases in" in out.out and "progress:" not in out.err  # under the bar, not stderr


def test_run_file_refuses_bad_options_before_anything_runs(write_experiment, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    with pytest.raises(UserError, match="choose 'local' or 'dask'"):
        ehcli.run_file(path, out=tmp_path / "x", executor="slurm")
    with pytest.raises(UserError, match="scheduler goes with executor='dask'"):
        ehcli.run_file(path, out=tmp_path / "x", scheduler="tcp://host:8786")
    with pytest.raises(UserError, match="at least 1"):
        ehcli.run_file(path, out=tmp_path / "x", jobs=0)
    assert not (tmp_path / "x").exists()


def test_run_file_hands_jobs_executor_scheduler_and_batch_size_to_the_runner(
    write_experiment, tmp_path, monkeypatch
):
    # a Dask run itself is tests/test_dask_cluster.py's: here what run_file hands on
    from ehcli.run import runner

    given = {}
    real = runner.run_experiment

    def recorded(experiment, folder, options, **hooks):
        given.update(options=options, **hooks)
        local = dataclasses.replace(options, jobs=1, executor="local", scheduler=None)
        return real(experiment, folder, local, **hooks)

    monkeypatch.setattr(runner, "run_experiment", recorded)
    path = write_experiment(base_experiment(experiment={"duration": 0.2}, sweep={"repeat": 2}))
    run = ehcli.run_file(
        path,
        out=tmp_path / "d",
        jobs=2,
        executor="dask",
        scheduler="tcp://host:8786",
        batch_size=1,
        progress=False,
    )
    options = given["options"]
    handed = (options.jobs, options.executor, options.scheduler, options.batch_size)
    assert handed == (2, "dask", "tcp://host:8786", 1)
    assert given["command"][-8:] == [
        "--jobs", "2", "--executor", "dask", "--scheduler", "tcp://host:8786",
        "--batch-size", "1",
    ]  # fmt: skip
    assert (run.cases["status"] == "ok").all()


def test_a_real_jupyter_kernel_shows_the_widget(write_experiment, tmp_path):
    # where Jupyter is installed (ipykernel, ipywidgets, nbclient: not ehcli's dependencies),
    # the bar is a widget in the cell's output and the run's command is ehcli run's
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    pytest.importorskip("ipywidgets")
    path = write_experiment(base_experiment(experiment={"duration": 0.2}, sweep={"repeat": 2}))
    notebook = nbformat.v4.new_notebook()
    source = (
        f"import ehcli\nrun = ehcli.run_file({str(path)!r}, out={str(tmp_path / 'j')!r})\n"
        "print(run.info['ehcli_command'][:2])"
    )
    notebook.cells = [nbformat.v4.new_code_cell(source)]
    nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3").execute()
    outputs = notebook.cells[0].outputs
    assert any("application/vnd.jupyter.widget-view+json" in o.get("data", {}) for o in outputs)
    assert any("['ehcli', 'run']" in o.get("text", "") for o in outputs)
