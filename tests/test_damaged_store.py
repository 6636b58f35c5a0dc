"""Every reader refuses a damaged store in one line naming the file (issue 26 item 5).

A torn or empty time-series part gave plot, export and identify an
``ArrowInvalid`` traceback; a foreign or empty cases.parquet a ``KeyError``
in compare and plot; a stray ``case-abc.parquet`` a ``ValueError`` in plot;
a bad experiment.toml a pydantic traceback in identify; and one broken run
made ``ehcli runs`` print nan for it without naming its file. Now each is
``error: <file>: damaged: ...``, exit 2, nothing written (tools/fuzz.py's
``store-*`` family tries many more).
"""

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest

import ehcli
from ehcli.errors import UserError
from tests.conftest import base_experiment

PART = "timeseries/case-000000.parquet"


@pytest.fixture(scope="module")
def sound_run(tmp_path_factory):
    """A small stored run: two cases of a K3 sweep, both time series kept."""
    from click.testing import CliRunner

    from ehcli.cli import main

    folder = tmp_path_factory.mktemp("sound")
    doc = base_experiment(
        experiment={"duration": 0.2},
        output={"timeseries": "all"},
        sweep={"grid": {"controller.K3": [2e-11, 3e-11]}},
    )
    (folder / "exp.toml").write_text(__import__("tomli_w").dumps(doc))
    result = CliRunner().invoke(
        main, ["run", str(folder / "exp.toml"), "--out", str(folder / "x")], catch_exceptions=False
    )
    assert result.exit_code == 0, result.output
    return folder / "x"


@pytest.fixture
def run(sound_run, tmp_path):
    """A copy of the sound run, to damage: ``tmp_path/run``."""
    return Path(shutil.copytree(sound_run, tmp_path / "run"))


def _refused(result, named: str) -> str:
    """The one line on stderr, which names ``named``; exit 2."""
    lines = result.stderr.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert named in lines[0], lines[0]
    return lines[0]


READERS = {
    "plot": ["plot", "run", "--kind", "timeseries", "-o", "out.png"],
    "export": ["export", "run", "-o", "out.parquet"],
    "identify": ["identify", "friction", "run", "-o", "out.png"],
    "report": ["report", "run", "-o", "out.html"],
}


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("damage", ["empty", "torn"])
def test_a_torn_or_empty_part_is_one_line_in_every_reader(run, cli, tmp_path, reader, damage):
    part = run / PART
    part.write_bytes(b"" if damage == "empty" else part.read_bytes()[:3000])
    line = _refused(cli(*READERS[reader]), f"run/{PART}")
    assert ("empty (0 bytes)" if damage == "empty" else "not a readable Parquet file") in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # nothing written


@pytest.mark.parametrize("reader", ["compare", "plot", "runs"])
@pytest.mark.parametrize("damage", ["foreign", "no rows", "empty file"])
def test_a_foreign_or_empty_cases_table_is_one_line(run, cli, reader, damage):
    cases = run / "cases.parquet"
    if damage == "foreign":
        pd.DataFrame({"a": [1.0]}).to_parquet(cases)
    elif damage == "no rows":
        pd.read_parquet(cases).iloc[:0].to_parquet(cases)
    else:
        cases.write_bytes(b"")
    args = [reader, "run", *(["-o", "out.png"] if reader == "plot" else [])]
    line = _refused(cli(*args), "run/cases.parquet")
    expected = {"foreign": "no column 'case'", "no rows": "holds no case", "empty file": "empty"}
    assert expected[damage] in line


def test_a_stray_part_is_named_in_plot(run, cli):
    shutil.copy(run / PART, run / "timeseries" / "case-abc.parquet")
    line = _refused(cli("plot", "run", "--kind", "timeseries"), "run/timeseries/case-abc.parquet")
    assert "move it out of run/timeseries" in line
    assert not (run / "plot.png").exists()


def test_a_bad_experiment_toml_is_named_with_its_key_in_identify(run, cli):
    with open(run / "experiment.toml", "a") as file:
        file.write("\n[plant]\nm = 'heavy'\n")
    line = _refused(cli("identify", "friction", "run"), "run/experiment.toml")
    assert "[plant] m" in line


def test_runs_lists_the_healthy_runs_and_names_the_broken_ones(sound_run, cli, tmp_path):
    root = tmp_path / "results"
    for name in ("good", "listed", "texty"):
        shutil.copytree(sound_run, root / name)
    (root / "listed" / "run.json").write_text("[1, 2]")
    cases = pd.read_parquet(root / "texty" / "cases.parquet")
    cases.astype({"rms_error": str}).to_parquet(root / "texty" / "cases.parquet")
    result = cli("runs", "results")
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error: ")]
    assert len(errors) == 2, result.output
    assert errors[0].startswith("error: results/listed/run.json: damaged: a JSON list, not an")
    assert errors[1].startswith("error: results/texty/cases.parquet: damaged: column 'rms_error'")
    assert errors[1].endswith(
        "where the store writes numbers; rerun the command that made the folder to rebuild it"
    )
    assert "results/good\n    2 case(s), 0 failed" in result.output  # counts, not 2.0 or nan
    listed = json.loads(cli("runs", "results", "--format", "json").stdout)
    assert [(r["run"], r["cases"], r["damaged"] is None) for r in listed] == [
        ("results/good", 2, True),
        ("results/listed", None, False),
        ("results/texty", None, False),
    ]


def test_runs_names_a_folder_where_run_json_belongs(run, cli):
    (run / "run.json").unlink()
    (run / "run.json").mkdir()
    _refused(cli("runs", "run"), "run/run.json: damaged: a folder, not a file")


def test_the_python_api_refuses_a_damaged_store_in_one_line(run):
    (run / PART).write_bytes(b"PAR1 torn")
    opened = ehcli.open(run)  # cases.parquet is sound
    with pytest.raises(UserError, match=r"case-000000\.parquet: damaged: not a readable"):
        opened.timeseries()
    (run / "cases.parquet").write_bytes(b"")
    with pytest.raises(UserError, match=r"cases\.parquet: damaged: empty") as raised:
        ehcli.open(run)
    assert "\n" not in str(raised.value)


def test_runs_names_a_torn_tuning_beside_a_sound_run(sound_run, cli, tmp_path):
    shutil.copytree(sound_run, tmp_path / "results" / "run")
    tuning = tmp_path / "results" / "tuning"
    tuning.mkdir()
    (tuning / "tune.json").write_text(json.dumps({"started_at": "2026-01-01T00:00:00"}))
    (tuning / "trials.parquet").write_bytes(b"PAR1 and no more")
    result = cli("runs", "results")
    assert result.exit_code == 2
    assert result.stderr.startswith("error: results/tuning/trials.parquet: damaged: not a readable")
    assert "results/run\n    2 case(s)" in result.stdout
