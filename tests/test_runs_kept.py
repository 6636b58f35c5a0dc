"""Runs are never lost (issue 15 item 4): a rerun keeps the run it replaces,
``--out`` onto a folder that is not a run is refused, ``ehcli runs`` lists them."""

import json
import subprocess

import pandas as pd

from tests.conftest import EHCLI, base_experiment


def test_a_rerun_keeps_the_previous_run_and_runs_lists_both(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    first_run = cli("run", path, "--plot")  # results/t, with its plot
    assert first_run.exit_code == 0 and "previous run" not in first_run.output
    first = pd.read_parquet(tmp_path / "results" / "t" / "cases.parquet")
    # the rerun as a shell runs it, so that run.json records its command line
    rerun = subprocess.run(
        [*EHCLI, "run", str(path), "--set", "controller.K3=3e-11"],
        cwd=tmp_path,
        capture_output=True,
    )
    assert rerun.returncode == 0, rerun.stderr
    (kept,) = (tmp_path / "results" / "t.history").iterdir()
    # the rerun says where the run it replaced went
    assert f"previous run: kept in {kept.relative_to(tmp_path)}/" in rerun.stdout.decode()
    # the earlier run whole, plot and all; the newest where the name says
    assert (kept / "plot.png").stat().st_size > 10_000
    pd.testing.assert_frame_equal(pd.read_parquet(kept / "cases.parquet"), first)
    newest = pd.read_parquet(tmp_path / "results" / "t" / "cases.parquet")
    assert newest["rms_error"][0] != first["rms_error"][0]
    assert not (tmp_path / "results" / "t" / "plot.png").exists()
    listed = json.loads(cli("runs", "--format", "json").output)
    assert [r["latest"] for r in listed] == [True, False]
    assert listed[0]["run"].endswith("results/t") and listed[1]["run"] == str(
        kept.relative_to(tmp_path)
    )
    assert "--set controller.K3=3e-11" in listed[0]["command"]
    assert listed[0]["cases"] == 1 and listed[0]["rms_error_mean"] == newest["rms_error"][0]
    table = cli("runs").output
    assert "(kept)" in table and "mean rms_error" in table
    assert (
        listed[0]["run_id"] == json.loads((tmp_path / "results/t/run.json").read_text())["run_id"]
    )
    # issue 27: `ehcli runs results/t` said "no runs": it is that run and its history
    other = write_experiment(base_experiment(experiment={"name": "u", "duration": 0.2}), "u.toml")
    assert cli("run", other).exit_code == 0  # a run of another name, not listed below
    for given in ("results/t", "results/t/", "results/t.history"):
        one = json.loads(cli("runs", given, "--format", "json").output)
        assert [(r["run"], r["latest"]) for r in one] == [
            ("results/t", True),
            (str(kept.relative_to(tmp_path)), False),
        ], given
    shown = cli("runs", "results/t").output
    assert "results/t\n" in shown and "(kept)" in shown and "results/u" not in shown


def test_out_onto_a_folder_that_is_not_a_run_is_refused_and_kept(write_experiment, cli, tmp_path):
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "thesis.tex").write_text("\\section{Results}")
    result = cli("run", write_experiment(base_experiment()), "--out", mine)
    assert result.exit_code == 2 and "is not an ehcli run" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert [p.name for p in mine.iterdir()] == ["thesis.tex"]
