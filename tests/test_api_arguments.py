"""Issue 26, item 8: the Python API checks its arguments and raises UserError with one
line naming the argument (a raw TypeError, AttributeError or ArrowInvalid before, or
silent acceptance), before anything is read or run."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

import ehcli
from ehcli.errors import UserError
from tests.conftest import base_experiment


def one_line(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message and len(message) < 400, message
    return message


@pytest.fixture
def experiment(write_experiment):
    return write_experiment(base_experiment(experiment={"duration": 0.2}))


@pytest.fixture
def handed(monkeypatch):
    """run_file's hand-over to the runner, recorded instead of run (no simulation)."""
    from ehcli.run import runner

    given = {}

    def recorded(*args, **kwargs):
        # whatever the runner's signature (its options may become one object)
        values = [*args, *kwargs.values()]
        given["experiment"] = next(v for v in values if hasattr(v, "raw"))
        return SimpleNamespace(run_dir=Path("not-run"))

    monkeypatch.setattr(runner, "run_experiment", recorded)
    return given


# -- run_file ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, fragments",
    [
        (np.float64(2e-11), ["set: give a mapping", "float64"]),
        ("controller.K3=2e-11", ["set: give a mapping", "str ('controller.K3=2e-11')"]),
        (["controller.K3=2e-11"], ["set: give a mapping", "list"]),
        ({1: 2.0}, ["set: a key must be a dotted key", "int (1)"]),
        ({"controller.K3=1": 2.0}, ["'controller.K3=1'", "no '='"]),
        ({"controller.\nK3": 2.0}, ["'controller.\\nK3'", "line break"]),
        ({"controller.K3": None}, ["set: controller.K3: None has no TOML form"]),
        ({"controller.K3": 1j}, ["set: controller.K3: a complex", "no TOML form"]),
        ({"controller.K3": object()}, ["set: controller.K3: a object", "no TOML form"]),
        ({"controller": {"K3": 1.0}}, ["set: controller: give each key of a table on its own"]),
    ],
    ids=[
        "numpy-scalar",
        "string",
        "list",
        "int-key",
        "equals-in-key",
        "newline-in-key",
        "none",
        "complex",
        "object",
        "table",
    ],
)
def test_run_file_refuses_a_bad_set(experiment, tmp_path, handed, overrides, fragments):
    with pytest.raises(UserError) as excinfo:
        ehcli.run_file(experiment, set=overrides, out=tmp_path / "x", progress=False)
    message = one_line(excinfo)
    for fragment in fragments:
        assert fragment in message, message
    assert not handed and not (tmp_path / "x").exists()


def test_run_file_takes_numpy_values_as_their_python_values(experiment, tmp_path, handed):
    # a notebook's values come from numpy (np.linspace, an array's element)
    ehcli.run_file(
        experiment,
        set={
            "controller.K3": np.float64(2e-11),
            "experiment.seed": np.int64(7),
            "sweep.grid.'controller.rho_K'": np.array([4e-8, 5e-8]),
            "controller.pressure_cutoff": np.float32(0.0),
        },
        out=tmp_path / "x",
        progress=False,
    )
    raw = handed["experiment"].raw
    assert raw["controller"]["K3"] == 2e-11 and raw["experiment"]["seed"] == 7
    assert raw["sweep"]["grid"]["controller.rho_K"] == [4e-8, 5e-8]
    assert len(handed["experiment"].cases) == 2


def test_a_numpy_value_out_of_range_is_the_keys_error(experiment, tmp_path, handed):
    with pytest.raises(UserError, match=r"\[controller\] K3"):
        ehcli.run_file(experiment, set={"controller.K3": np.float64(-1.0)}, out=tmp_path / "x")


@pytest.mark.parametrize(
    "options, fragment",
    [
        ({"jobs": 0}, "jobs: at least 1 (got 0)"),
        ({"jobs": -1}, "jobs: at least 1 (got -1)"),
        ({"jobs": 2.5}, "jobs: give a whole number, at least 1, not a float (2.5)"),
        ({"jobs": "2"}, "jobs: give a whole number, at least 1, not a str ('2')"),
        ({"jobs": True}, "jobs: give a whole number, at least 1, not a bool (True)"),
        ({"batch_size": 0}, "batch_size: at least 1 (got 0)"),
        ({"batch_size": 1.0}, "batch_size: give a whole number"),
        ({"executor": "slurm"}, "executor: 'slurm'; choose 'local' or 'dask'"),
        ({"executor": None}, "executor: None; choose 'local' or 'dask'"),
        ({"scheduler": "tcp://h:8786"}, "scheduler goes with executor='dask'"),
        ({"executor": "dask", "scheduler": 8786}, "scheduler: give a Dask scheduler's address"),
        ({"resume": "no"}, "resume: give True or False, not a str ('no')"),
        ({"progress": 0}, "progress: give True or False, not a int (0)"),
        ({"out": 3}, "out: give a path (a str or Path), not a int (3)"),
        ({"out": ""}, "out: '' is no path"),
    ],
)
def test_run_file_refuses_bad_options(experiment, tmp_path, handed, options, fragment):
    with pytest.raises(UserError) as excinfo:
        ehcli.run_file(experiment, **{"out": tmp_path / "x", **options})
    assert fragment in one_line(excinfo)
    assert not handed


@pytest.mark.parametrize(
    "path, fragment",
    [(None, "path: give a path (a str or Path), not a NoneType"), ("a\0b", "is no path")],
)
def test_run_file_and_open_refuse_a_path_that_is_none(path, fragment):
    for call in (ehcli.run_file, ehcli.open):
        with pytest.raises(UserError) as excinfo:
            call(path)
        assert fragment in one_line(excinfo)


def test_run_file_takes_numpy_integers_for_jobs(experiment, tmp_path, handed):
    ehcli.run_file(
        experiment, out=tmp_path / "x", jobs=np.int64(1), batch_size=np.int32(2), progress=False
    )
    assert "experiment" in handed


# -- a stored run's time series ---------------------------------------------------------------


@pytest.fixture
def stored(tmp_path):
    """A run folder as the store lays it out: two cases, each with its time series."""
    folder = tmp_path / "run"
    (folder / "timeseries").mkdir(parents=True)
    pd.DataFrame({"case": [0, 1], "status": ["ok", "ok"]}).to_parquet(folder / "cases.parquet")
    for case in (0, 1):
        t = np.arange(5) / 1000.0
        part = pd.DataFrame({"case": case, "t": t, "force": t * 2, "force_ref": t, "u": -t})
        part.to_parquet(folder / "timeseries" / f"case-{case:06d}.parquet")
    return ehcli.open(folder)


def test_timeseries_reads_what_it_is_asked_for(stored):
    # the forms a notebook gives: a list, a tuple, an array, a Series of ids
    for cases in ([1], (1,), np.array([1]), pd.Series([1])):
        frame = stored.timeseries(cases=cases, columns=("force",))
        assert list(frame.columns) == ["case", "t", "force"] and set(frame["case"]) == {1}
    assert len(stored.timeseries(columns=np.array(["u"]))) == 10


@pytest.mark.parametrize(
    "options, fragments",
    [
        ({"columns": ["nope"]}, ["no time-series column 'nope'", "the columns are case, t, force"]),
        ({"columns": ["forse"]}, ["'forse' (did you mean force?)"]),
        ({"columns": "force"}, ['columns: give a list, e.g. columns=["force"]', "str ('force')"]),
        ({"columns": [1]}, ["columns[0]: give a column's name (a str), not a int (1)"]),
        ({"columns": {"force": 1}}, ["columns: give a list", "dict"]),
        ({"cases": 0}, ["cases: give a list, e.g. cases=[0, 1], not a int (0)"]),
        ({"cases": ["0"]}, ["cases[0]: give a whole number, at least 0, not a str ('0')"]),
        ({"cases": [-1]}, ["cases[0]: at least 0 (got -1)"]),
        ({"cases": [0.0]}, ["cases[0]: give a whole number"]),
        ({"cases": [7]}, ["no time series stored for case 7"]),
    ],
)
def test_timeseries_refuses_bad_arguments_in_one_line(stored, options, fragments):
    with pytest.raises(UserError) as excinfo:
        stored.timeseries(**options)
    message = one_line(excinfo)
    for fragment in fragments:
        assert fragment in message, message


def test_timeseries_units_refuses_a_case_that_is_no_id(stored):
    assert stored.timeseries_units(np.int64(1))["t"] == ""
    with pytest.raises(UserError, match="case: give a whole number"):
        stored.timeseries_units("1")


@pytest.mark.parametrize(
    "options, fragment",
    [
        ({"signals": "force"}, "signals: give a list"),
        ({"cases": 0}, "cases: give a list"),
        ({"signals": [None]}, "signals[0]: give a column's name"),
    ],
)
def test_plot_refuses_a_string_for_a_list(stored, options, fragment):
    with pytest.raises(UserError) as excinfo:
        stored.plot(**options)
    assert fragment in one_line(excinfo)


def test_compare_refuses_a_baseline_that_is_no_run(stored):
    with pytest.raises(UserError, match="baseline: give a path"):
        stored.compare(baseline=3)


def test_the_error_the_api_raises_is_ehcli_user_error(tmp_path):
    # the name for it: ehcli.UserError, the CLI's one-line error class
    import ehcli
    from ehcli.errors import UserError

    assert ehcli.UserError is UserError and "UserError" in ehcli.__all__
    with pytest.raises(ehcli.UserError, match="jobs: at least 1"):
        ehcli.run_file(tmp_path / "x.toml", jobs=0)


@pytest.mark.parametrize("text", ["\u0662.\u0661", "२.१", "2.1\u00b2"])
def test_an_api_version_in_other_digits_is_no_version(text):
    # \d took Arabic-Indic "٢.١" for 2.1
    from ehcli.plugin.versions import parse_api_version

    assert parse_api_version(text) is None
    assert parse_api_version("2.1") == (2, 1)


def test_a_progress_interval_in_other_digits_is_the_default(monkeypatch):
    from ehcli.run import progress

    monkeypatch.setenv(progress.INTERVAL_VARIABLE, "\u0663")  # float() reads it as 3.0
    assert progress._log_interval() == progress.LOG_INTERVAL
    monkeypatch.setenv(progress.INTERVAL_VARIABLE, "3")
    assert progress._log_interval() == 3.0
