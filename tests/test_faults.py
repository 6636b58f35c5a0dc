"""Faults: one run per folder, one failure path, a raise fails only its own cases,
filesystem errors in one line, metrics of runs that do not track (issue 16)."""

import json
import os
import re
import resource
import shlex
import subprocess
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ehcli.analysis.metrics import tracking_metrics
from ehcli.plugin.waveforms import WaveformParams
from ehcli.store import RunFolder, RunWriter
from tests.conftest import EHCLI, base_experiment, cases_of, interrupt_second_batch

K3_GRID = [1.0e-11, 1.2e-11, 1.4e-11, 1.6e-11, 1.8e-11, 2.0e-11]


def assert_one_line(stderr, *fragments):
    lines = [line for line in stderr.splitlines() if not line.startswith("progress: ")]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def slow_sweep(n=12):
    """n one-case batches of 1 s on the numpy loop (smoothing keeps it out of the
    compiled one): about a quarter of a second each."""
    return base_experiment(
        estimator={"smooth": True},
        sweep={"batch_size": 1, "grid": {"plant.c_neg": [6e9 + 1e8 * i for i in range(n)]}},
    )


# -- one run per output folder ------------------------------------------------------------


def test_second_run_to_a_folder_is_refused_and_the_first_finishes_whole(
    write_experiment, cli, tmp_path
):
    path = write_experiment(slow_sweep())
    first = subprocess.Popen(
        [*EHCLI, "run", str(path), "--out", "X"],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    rows = tmp_path / ".X.partial" / "rows"
    while first.poll() is None and not list(rows.glob("*.parquet")):
        time.sleep(0.02)  # until the first run has stored a batch (no clock: a busy CI)
    assert first.poll() is None, "the first run ended before it could be raced"
    second = cli("run", path, "--out", "X")
    # refused at once: the first run is still going when the refusal comes back
    assert first.poll() is None, "the second run waited for the first"
    assert second.exit_code == 2
    assert_one_line(second.stderr, "--out X: another run", f"pid {first.pid}", "started 20")
    assert second.stdout == "", "nothing announced for a run that does not start"
    assert first.wait(timeout=120) == 0, first.stderr.read()
    cases = pd.read_parquet(tmp_path / "X" / "cases.parquet")
    assert list(cases["case"]) == list(range(12)) and (cases["status"] == "ok").all()
    parts = sorted(p.name for p in (tmp_path / "X" / "timeseries").iterdir())
    assert parts == [f"case-{i:06d}.parquet" for i in range(12)]
    for i in range(12):
        assert len(RunFolder(tmp_path / "X").read_case(i)[0]) == 1000
    assert sorted(p.name for p in (tmp_path / "X").iterdir()) == [
        "cases.parquet",
        "experiment.toml",
        "run.json",
        "timeseries",
        "units.parquet",
    ], "the lock file leaves with the run"
    assert not (tmp_path / ".X.partial").exists()


def test_lock_of_a_dead_run_is_taken_over_by_a_rerun(tmp_path):
    staging = tmp_path / ".r.partial"
    staging.mkdir()
    dead = {"pid": 999999, "host": "h", "started_at": "2020-01-01T00:00:00", "command": []}
    (staging / "lock").write_text(json.dumps(dead))  # the JSON stays, the flock went with it
    (staging / "meta.json").write_text(json.dumps({"identity": "x"}))
    writer = RunWriter(tmp_path / "r", "x", resume=False)
    try:
        assert writer.stale == dead
        holder = json.loads((staging / "lock").read_text())
        assert holder["pid"] == os.getpid()
    finally:
        writer.close()
    assert not (staging / "lock").exists(), "a lock file left behind means a dead run"


# -- one failure path ---------------------------------------------------------------------


def test_estimator_that_fails_to_start_is_a_failed_case(
    write_experiment, cli, tmp_path, monkeypatch
):
    def refuse(*args, **kwargs):
        raise ValueError("cutoff 600 Hz at or above Nyquist")

    monkeypatch.setattr("ehcli.engine.loop.build_estimator", refuse)
    result = cli("run", write_experiment(base_experiment(experiment={"duration": 0.1})))
    assert result.exit_code == 1
    cases = pd.read_parquet(tmp_path / "results" / "t" / "cases.parquet")
    assert cases["status"][0] == "failed"
    assert re.fullmatch(
        r"estimator '[\w-]+' failed to start: ValueError: cutoff 600 Hz at or above Nyquist",
        cases["error"][0],
    )
    assert not (tmp_path / "results" / ".t.partial").exists()


def test_any_exception_of_a_batch_is_a_labelled_failed_case(
    write_experiment, cli, tmp_path, monkeypatch
):
    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr("ehcli.run.batch.simulate_batch", singular)
    result = cli("run", write_experiment(base_experiment(experiment={"duration": 0.1})))
    assert result.exit_code == 1 and "Traceback" not in result.stderr
    error = pd.read_parquet(tmp_path / "results" / "t" / "cases.parquet")["error"][0]
    assert re.fullmatch(
        r"simulation failed \(controller 'alleyne-c2', friction 'none', estimator '[\w-]+'\): "
        r"LinAlgError: Singular matrix",
        error,
    )


def test_a_metric_that_raises_fails_its_case_only(write_experiment, cli, tmp_path, monkeypatch):
    from ehcli.run import batch

    real = batch.tracking_metrics

    def broken_for_one(t, force, force_ref, u, *args):
        # the batch's cases together, then (after this raised) one at a time
        if any(abs(reference.amplitude - 100.0) < 1e-9 for reference in args[-2]):
            raise ZeroDivisionError("float division by zero")
        return real(t, force, force_ref, u, *args)

    monkeypatch.setattr(batch, "tracking_metrics", broken_for_one)
    doc = base_experiment(
        experiment={"duration": 0.2}, sweep={"grid": {"reference.amplitude": [131.0, 100.0]}}
    )
    result = cli("run", write_experiment(doc), "--out", tmp_path / "m")
    assert result.exit_code == 1
    cases = pd.read_parquet(tmp_path / "m" / "cases.parquet")
    assert list(cases["status"]) == ["ok", "failed"]
    assert cases["error"][1].startswith("metrics failed (controller 'alleyne-c2'")
    assert RunFolder(tmp_path / "m").stored_cases() == [0], "no part for the failed case"


def unwritable(folder):
    try:
        (folder / "ehcli-test").mkdir()
    except OSError:
        return True
    (folder / "ehcli-test").rmdir()
    return False


@pytest.mark.skipif(not unwritable(Path("/sys")), reason="needs /sys, where no folder can be made")
def test_out_where_nothing_can_be_written_is_one_line_before_the_run(write_experiment, cli):
    result = cli("run", write_experiment(base_experiment()), "--out", "/sys/ehcli-test/r")
    assert result.exit_code == 2 and result.stdout == ""
    assert_one_line(result.stderr, "--out /sys/ehcli-test/r: cannot write there:")


@pytest.mark.parametrize("out", [".", "..", "/"])
def test_out_the_current_folder_or_above_is_refused(write_experiment, cli, tmp_path, out):
    path = write_experiment(base_experiment())
    before = sorted(p.name for p in tmp_path.iterdir())
    result = cli("run", path, "--out", out)
    assert result.exit_code == 2
    assert_one_line(result.stderr, f"--out {out}: is the current folder or one above it")
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "nothing written"


def test_out_a_folder_of_something_else_is_refused(write_experiment, cli, tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    result = cli("run", write_experiment(base_experiment()), "--out", "mine")
    assert result.exit_code == 2
    assert_one_line(result.stderr, "--out mine: exists and is not an ehcli run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exp.toml", "mine"]


@pytest.mark.skipif(not os.path.ismount("/dev/shm"), reason="needs /dev/shm as a mount point")
def test_out_a_mount_point_is_refused(write_experiment, cli):
    result = cli("run", write_experiment(base_experiment()), "--out", "/dev/shm")
    assert result.exit_code == 2
    assert_one_line(result.stderr, "--out /dev/shm: is a mount point")


def test_full_disk_during_a_run_is_one_line_exit_1_and_resumes(write_experiment, cli, tmp_path):
    """Files may not grow past 40 kB (RLIMIT_FSIZE, as a full disk): the rows files of
    the first batches fit, a time series part does not; the staging folder stays."""
    doc = base_experiment(
        experiment={"duration": 0.3},
        output={"timeseries": [3]},
        sweep={"batch_size": 1, "grid": {"controller.K3": K3_GRID}},
    )
    path = write_experiment(doc)

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000))

    full = subprocess.run(
        [*EHCLI, "run", str(path), "--out", "f", "--set", "sensors.position_noise=1e-7"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        preexec_fn=small_files,
        timeout=120,
    )
    assert full.returncode == 1, full.stderr
    line = assert_one_line(full.stderr, "error: --out f: writing ", "File too large")
    again = line.split("Resume with: ")[1]
    assert again == f"ehcli run {path} --out f --set sensors.position_noise=1e-7 --resume"
    staged = tmp_path / ".f.partial"
    assert len(list((staged / "rows").glob("*.parquet"))) == 3, "the batches before it kept"
    resumed = cli(*shlex.split(again)[1:])
    assert resumed.exit_code == 0, resumed.output
    assert "resumed: 3 case(s)" in resumed.output
    whole = cli("run", path, "--out", "w", "--set", "sensors.position_noise=1e-7")
    assert whole.exit_code == 0
    pd.testing.assert_frame_equal(
        cases_of(tmp_path / "f"),
        cases_of(tmp_path / "w"),
        check_exact=True,
    )
    pd.testing.assert_frame_equal(
        RunFolder(tmp_path / "f").read_case(3)[0], RunFolder(tmp_path / "w").read_case(3)[0]
    )


def test_interrupted_run_prints_the_command_that_resumes_it(
    write_experiment, cli, tmp_path, monkeypatch
):

    doc = base_experiment(
        experiment={"duration": 0.2}, sweep={"grid": {"controller.K3": K3_GRID[:4]}}
    )
    path = write_experiment(doc)
    args = ["--out", "out dir", "--set", "plant.c_neg=7e9", "--batch-size", "2"]
    restore = interrupt_second_batch(monkeypatch)
    first = cli("run", path, *args)
    assert first.exit_code == 130
    restore()
    again = re.search(r"Resume with: (.*)$", first.stderr, re.M).group(1)
    assert again == (
        f"ehcli run {path} --out 'out dir' --set plant.c_neg=7e9 --batch-size 2 --resume"
    )
    resumed = cli(*shlex.split(again)[1:])
    assert resumed.exit_code == 0 and "resumed: 2 case(s)" in resumed.output
    assert len(pd.read_parquet(tmp_path / "out dir" / "cases.parquet")) == 4


# -- a raise fails only its own cases -----------------------------------------------------


def raising_for(monkeypatch, bad):
    """C2's numpy step raises in a batch holding a case with K3 in ``bad``."""
    from ehcli_builtin.simplified import AlleyneC2

    real = AlleyneC2.step

    def step(self, t, meas, ref):
        if t > 0.05 and np.isin(self.params.K3, bad).any():
            raise RuntimeError("gain table missing")
        return real(self, t, meas, ref)

    monkeypatch.setattr(AlleyneC2, "step", step)
    monkeypatch.setattr(AlleyneC2, "compiled", lambda self: None)  # the numpy step runs


@pytest.mark.parametrize("bad", [[K3_GRID[4]], [K3_GRID[0], K3_GRID[3]]])
def test_a_raise_fails_only_its_own_cases(write_experiment, cli, tmp_path, monkeypatch, bad):
    doc = base_experiment(
        experiment={"duration": 0.2},
        sensors={"position_noise": 1e-7},
        sweep={"grid": {"controller.K3": K3_GRID}},
    )
    path = write_experiment(doc)
    raising_for(monkeypatch, [])
    assert cli("run", path, "--out", "clean").exit_code == 0
    raising_for(monkeypatch, bad)
    result = cli("run", path, "--out", "raised")
    assert result.exit_code == 1
    clean = cases_of(tmp_path / "clean")
    raised = cases_of(tmp_path / "raised")
    failed = raised["controller.K3"].isin(bad)
    assert (raised.loc[failed, "status"] == "failed").all()
    assert (
        raised.loc[failed, "error"]
        .str.fullmatch(
            r"controller 'alleyne-c2' raised at t=0.05\d* s: RuntimeError: gain table missing"
        )
        .all()
    )
    assert (raised.loc[~failed, "status"] == "ok").all()
    # (the error column is text where a case failed, all null where none did)
    pd.testing.assert_frame_equal(
        raised[~failed].astype({"error": object}),
        clean[~failed].astype({"error": object}),
        check_exact=True,
    )
    for case in raised.loc[~failed, "case"]:
        pd.testing.assert_frame_equal(
            RunFolder(tmp_path / "raised").read_case(case)[0],
            RunFolder(tmp_path / "clean").read_case(case)[0],
            check_exact=True,
        )
    assert set(RunFolder(tmp_path / "raised").stored_cases()) == set(raised.loc[~failed, "case"])


# -- metrics of runs that do not track ----------------------------------------------------


def sine(start=0.2):
    return WaveformParams(kind="sine", offset=1000.0, amplitude=131.0, frequency=1.0, start=start)


def test_sine_that_starts_after_the_end_has_no_gain_or_lag():
    t = np.arange(500) * 1e-3
    flat = np.full(t.size, 1000.0)  # the reference before its sine starts
    metrics = tracking_metrics(t, flat + 0.5 * np.sin(40 * t), flat, 0 * t, 10.0, 0.0, sine(2.0))
    assert np.isnan(metrics["gain_ratio"]) and np.isnan(metrics["phase_lag_deg"])
    assert metrics["rms_error"] == pytest.approx(0.5 / np.sqrt(2), rel=0.05)


def test_sine_that_starts_after_the_end_runs_ok(write_experiment, cli, tmp_path):
    doc = base_experiment(experiment={"duration": 0.3}, reference={"start": 2.0})
    result = cli("run", write_experiment(doc), "--out", "late")
    assert result.exit_code == 0, result.output
    row = pd.read_parquet(tmp_path / "late" / "cases.parquet").iloc[0]
    assert row["status"] == "ok" and np.isnan(row["gain_ratio"]) and np.isnan(row["phase_lag_deg"])


def test_still_actuator_has_gain_zero_and_no_phase():
    t = np.arange(2000) * 1e-3
    reference = 1000.0 + 131.0 * np.sin(2 * np.pi * t)
    metrics = tracking_metrics(t, np.full(t.size, 1000.0), reference, 0 * t, 10.0, 0.0, sine(0.0))
    assert metrics["gain_ratio"] == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(metrics["phase_lag_deg"])


def test_diverged_case_has_nan_metrics(write_experiment, cli, tmp_path):
    doc = base_experiment(
        experiment={"duration": 0.5, "substeps": 1}, sweep={"grid": {"plant.tau": [3e-3, 1e-5]}}
    )
    assert cli("run", write_experiment(doc), "--out", "d").exit_code == 0
    cases = pd.read_parquet(tmp_path / "d" / "cases.parquet")
    assert list(cases["status"]) == ["ok", "diverged"]
    assert cases["error"][1].endswith("frozen from then on, metrics NaN")
    metrics = cases.columns[cases.columns.get_loc("plant.tau") + 1 :]
    assert cases.loc[1, metrics].isna().all(), cases.loc[1, metrics]
    assert cases.loc[0, metrics].notna().all()
