"""Sweeps at scale: grid, zip and random cases; the same numbers on every executor;
resume after a kill; what the store keeps."""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pandas as pd
import pytest

from ehcli.config import load_experiment
from tests.conftest import EHCLI, base_experiment, cases_of


def sweep_doc(n=12, duration=0.4):
    return base_experiment(
        experiment={"duration": duration},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        friction={"model": "karnopp-stribeck"},
        sweep={
            "grid": {"controller.rho_K": [0.0, 5e-8]},
            "random": {
                "n": n // 2,
                "seed": 11,
                "plant.a": {"dist": "normal", "mean": 1.513e10, "relative": 0.05},
                "plant.c_neg": {"dist": "uniform", "mean": 7e9, "spread": 1e9},
                "controller.K3": {"dist": "lognormal", "mean": 2e-11, "relative": 0.2},
            },
        },
    )


def test_grid_zip_and_random_combine(write_experiment):
    doc = sweep_doc()
    doc["sweep"]["zip"] = {"controller.Ka_pos0": [6e-4, 5e-4], "controller.Ka_neg0": [4.5e-4, 4e-4]}
    experiment = load_experiment(write_experiment(doc))
    assert len(experiment.cases) == 2 * 2 * 6
    values = pd.DataFrame([c.values for c in experiment.cases])
    # zip advances together, grid and random multiply
    assert set(zip(values["controller.Ka_pos0"], values["controller.Ka_neg0"], strict=True)) == {
        (6e-4, 4.5e-4),
        (5e-4, 4e-4),
    }
    draws = values["plant.a"].unique()
    assert draws.size == 6 and abs(draws.mean() / 1.513e10 - 1) < 0.05
    assert values["plant.c_neg"].between(6e9, 8e9).all()
    assert (values["controller.K3"] > 0).all()
    again = load_experiment(write_experiment(doc, "again.toml"))
    assert [c.values for c in again.cases] == [c.values for c in experiment.cases]


def run_cases(cli, path, out, *args):
    result = cli("run", path, "--out", out, *args)
    assert result.exit_code == 0, result.output + result.stderr
    return cases_of(out)


def test_same_cases_whatever_batch_size_jobs_or_executor(write_experiment, cli, tmp_path):
    pytest.importorskip("dask.distributed")
    path = write_experiment(sweep_doc())
    reference = run_cases(cli, path, tmp_path / "one", "--batch-size", 64)
    for args in (
        ["--batch-size", 1],
        ["--batch-size", 7],
        ["--jobs", 2, "--batch-size", 4],
        ["--executor", "dask", "--jobs", 2, "--batch-size", 5],
    ):
        other = run_cases(cli, path, tmp_path / f"run{len(args)}{args[-1]}", *args)
        pd.testing.assert_frame_equal(reference, other, check_exact=True)
    assert np.isfinite(reference["rms_error"]).all() and len(reference) == 12


def test_a_sweep_planned_window_by_window_gives_the_same_store(
    write_experiment, cli, tmp_path, monkeypatch
):
    # issue 16 item 5: a sweep larger than PLAN_WINDOW is planned as it runs, a window
    # of cases at a time, with a few batches in flight per worker: the same cases
    # whatever the executor, and no more cases held than the window's
    from ehcli.run import executors, planning

    path = write_experiment(sweep_doc())
    reference = run_cases(cli, path, tmp_path / "whole", "--batch-size", 4)
    monkeypatch.setattr(planning, "PLAN_WINDOW", 5)
    monkeypatch.setattr(executors, "IN_FLIGHT", 1)
    built = []
    real = planning.batch_jobs

    def counted(experiment, todo, *args, **kwargs):
        built.append(len(todo))
        return real(experiment, todo, *args, **kwargs)

    monkeypatch.setattr(planning, "batch_jobs", counted)
    for args in (["--batch-size", 4], ["--jobs", 2, "--batch-size", 2]):
        other = run_cases(cli, path, tmp_path / f"windows{len(args)}", *args)
        pd.testing.assert_frame_equal(reference, other, check_exact=True)
        assert max(built) <= 5 and sum(built) == 12, built
        built.clear()


def test_a_large_sweep_builds_each_case_once_and_notes_come_at_its_end(
    write_experiment, cli, tmp_path, monkeypatch
):
    # a sweep too large to hold (here: beyond 5 cases) is built as it runs: its cases
    # once each (they were built three times: for the notes, for the progress count
    # of stored cases, and to run), its analysis notes printed after the cases
    from ehcli.config import experiment as experiment_module
    from ehcli.run import planning

    monkeypatch.setattr(experiment_module, "VALIDATE_EVERY_CASE", 5)
    monkeypatch.setattr(planning, "PLAN_WINDOW", 5)
    builds = []
    real = experiment_module.CaseSequence._build

    def counted(self, index):
        builds.append(index)
        return real(self, index)

    monkeypatch.setattr(experiment_module.CaseSequence, "_build", counted)
    doc = sweep_doc()
    doc["controller"] = {"model": "alleyne-c2", "velocity": "true"}  # analysis only: a note
    result = cli("run", write_experiment(doc), "--out", tmp_path / "large", "--batch-size", 4)
    assert result.exit_code == 0, result.output
    probed = set(builds[: builds.index(0, 1)])  # what loading built: the sweep's probes
    assert sorted(set(builds)) == list(range(12))
    others = [i for i in range(12) if i not in probed]
    assert others and all(builds.count(i) == 1 for i in others), builds
    lines = result.output.splitlines()
    note = next(i for i, line in enumerate(lines) if line.startswith("note: analysis only"))
    assert lines[note].startswith("note: analysis only: case(s) 0, 1, 2"), lines[note]
    last_case = max(i for i, line in enumerate(lines) if line.startswith("case "))
    assert last_case < note < next(i for i, line in enumerate(lines) if line.startswith("results"))
    info = json.loads((tmp_path / "large" / "run.json").read_text())
    assert info["notes"] == [lines[note].removeprefix("note: ")]


def test_resume_after_sigkill_equals_an_uninterrupted_run(write_experiment, cli, tmp_path):
    path = write_experiment(sweep_doc(n=24, duration=1.0))
    args = ["--batch-size", "4", "--set", 'output.timeseries="first 10"']
    proc = subprocess.Popen(
        [*EHCLI, "run", str(path), "--out", str(tmp_path / "run"), *args],
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rows = tmp_path / ".run.partial" / "rows"
    kill_after = int(np.random.default_rng().integers(1, 5))  # a random batch of the 6
    deadline = time.time() + 120
    while time.time() < deadline and len(list(rows.glob("*.parquet"))) < kill_after:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    committed = len(list(rows.glob("*.parquet")))
    assert kill_after <= committed <= 6, ("the kill must land mid-way", kill_after, committed)
    assert not (tmp_path / "run").exists()
    # the dead run's lock file stays (the kernel dropped its flock): the resume takes it over
    holder = json.loads((tmp_path / ".run.partial" / "lock").read_text())
    assert holder["pid"] == proc.pid
    resumed = cli("run", path, "--out", tmp_path / "run", *args, "--resume")
    assert resumed.exit_code == 0, resumed.output
    assert f"from run pid {proc.pid} (started " in resumed.stderr
    assert f"resumed: {4 * committed} case(s)" in resumed.output
    whole = run_cases(cli, path, tmp_path / "whole", *args)
    final = cases_of(tmp_path / "run")
    pd.testing.assert_frame_equal(final, whole, check_exact=True)
    assert final["case"].is_unique and len(final) == 24
    parts = sorted(p.name for p in (tmp_path / "run" / "timeseries").iterdir())
    assert parts == [f"case-{i:06d}.parquet" for i in range(10)]
    for name in parts:
        pd.testing.assert_frame_equal(
            pd.read_parquet(tmp_path / "run" / "timeseries" / name),
            pd.read_parquet(tmp_path / "whole" / "timeseries" / name),
        )
    assert not (tmp_path / ".run.partial").exists()
    assert not (tmp_path / "run" / "lock").exists()


def test_resume_refuses_a_partial_run_of_another_experiment(write_experiment, cli, tmp_path):
    (tmp_path / ".r.partial").mkdir()
    (tmp_path / ".r.partial" / "meta.json").write_text('{"config_hash": "other"}')
    result = cli("run", write_experiment(sweep_doc(n=2)), "--out", tmp_path / "r", "--resume")
    assert result.exit_code == 2 and "different experiment" in result.stderr


@pytest.mark.parametrize(
    "choice, every, expected",
    [
        ('"none"', 1, []),
        ('"first 2"', 1, [0, 1]),
        ("[1, 3]", 1, [1, 3]),
        ('"all"', 10, [0, 1, 2, 3]),
        ('"auto"', 1, [0, 1, 2, 3]),
    ],
)
def test_output_keeps_the_time_series_asked_for(
    write_experiment, cli, tmp_path, choice, every, expected
):
    path = write_experiment(sweep_doc(n=4, duration=0.2))
    out = tmp_path / "o"
    run_cases(
        cli, path, out, "--set", f"output.timeseries={choice}", "--set", f"output.every={every}"
    )
    stored = sorted(int(p.stem.split("-")[1]) for p in (out / "timeseries").glob("*.parquet"))
    assert stored == expected
    if stored:
        frame = pd.read_parquet(out / "timeseries" / f"case-{stored[0]:06d}.parquet")
        assert len(frame) == 200 // every
        assert np.allclose(np.diff(frame["t"]), every * 1e-3)


def test_progress_lines_when_not_a_terminal(write_experiment, tmp_path):
    path = write_experiment(sweep_doc(n=30, duration=0.1))
    proc = subprocess.run(
        [*EHCLI, "run", str(path), "--batch-size", "8"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    progress = [line for line in proc.stderr.splitlines() if line.startswith("progress:")]
    assert progress and progress[-1].startswith("progress: 30/30 cases")
    assert "status: ok 30" in proc.stdout


def test_metrics_only_batches_give_the_same_metrics(write_experiment, cli, tmp_path):
    # a batch storing no time series records only what the metrics need
    path = write_experiment(sweep_doc(n=4, duration=0.3))
    full = run_cases(cli, path, tmp_path / "all", "--set", 'output.timeseries="all"')
    lean = run_cases(cli, path, tmp_path / "none", "--set", 'output.timeseries="none"')
    pd.testing.assert_frame_equal(
        full.drop(columns="output.timeseries"),
        lean.drop(columns="output.timeseries"),
        check_exact=True,
    )


def _monte_carlo(n, repeat=1):
    doc = sweep_doc(n=2 * n, duration=0.2)
    del doc["sweep"]["grid"]
    doc["sweep"]["repeat"] = repeat
    return doc


def test_a_monte_carlo_keeps_its_first_cases_when_it_grows(write_experiment):
    # issue 27 item 5: between n = 3000 and n = 5000 the first 3000 cases' draws differed
    # (one stream drew every key's n values in turn); draw i depends on the seed and i alone
    small = load_experiment(write_experiment(_monte_carlo(100), "n100.toml"))
    large = load_experiment(write_experiment(_monte_carlo(1000), "n1000.toml"))
    assert len(small.cases) == 100 and len(large.cases) == 1000
    first = [c.values for c in large.cases[:100]]
    assert [c.values for c in small.cases] == first
    # and past a block of draws (ehcli.config.sweeps.DRAW_BLOCK = 1024)
    bigger = _monte_carlo(1500)
    again = load_experiment(write_experiment(bigger, "n1500.toml")).config.sweep
    assert [again.point(i)[0] for i in range(1000)] == [c.values for c in large.cases]
    # a key added to the file leaves the others' draws alone
    extra = _monte_carlo(100)
    extra["sweep"]["random"]["controller.rho_K"] = {"dist": "uniform", "mean": 5e-8, "spread": 1e-8}
    widened = load_experiment(write_experiment(extra, "extra.toml"))
    for case, before in zip(widened.cases, small.cases, strict=True):
        assert {k: case.values[k] for k in before.values} == before.values
    # replicates repeat a draw: case i's draw is draw i // repeat
    replicated = load_experiment(write_experiment(_monte_carlo(50, repeat=2), "rep.toml"))
    assert [c.values["plant.a"] for c in replicated.cases[::2]] == [
        c.values["plant.a"] for c in small.cases[:50]
    ]


def test_monte_carlo_draws_follow_their_distributions():
    # checked against scipy.stats' distributions (independent of numpy's samplers)
    from scipy import stats

    from ehcli.config.sweeps import Distribution, draw_column

    n = 5000
    normal = draw_column(Distribution(dist="normal", mean=2.0, spread=0.5), 3, "plant.a", n)
    assert stats.kstest(normal, stats.norm(2.0, 0.5).cdf).pvalue > 1e-3
    uniform = draw_column(Distribution(dist="uniform", mean=7e9, spread=1e9), 3, "plant.c", n)
    assert stats.kstest(uniform, stats.uniform(6e9, 2e9).cdf).pvalue > 1e-3
    lognormal = draw_column(Distribution(dist="lognormal", mean=2e-11, relative=0.2), 3, "k", n)
    assert stats.kstest(lognormal, stats.lognorm(0.2, scale=2e-11).cdf).pvalue > 1e-3
    # distinct keys and seeds are distinct streams
    other = draw_column(Distribution(dist="normal", mean=2.0, spread=0.5), 3, "plant.b", n)
    assert abs(np.corrcoef(normal, other)[0, 1]) < 0.05
    assert not np.array_equal(
        normal, draw_column(Distribution(dist="normal", mean=2.0, spread=0.5), 4, "plant.a", n)
    )


def test_a_grown_monte_carlo_stores_the_same_first_cases(write_experiment, cli, tmp_path):
    # the stored rows too (sensor noise and parameters), in other batches (the same for
    # any jobs and executor: test_same_cases_whatever_batch_size_jobs_or_executor)
    small = run_cases(cli, write_experiment(_monte_carlo(3), "n3.toml"), tmp_path / "n3")
    large = run_cases(
        cli, write_experiment(_monte_carlo(8), "n8.toml"), tmp_path / "n8", "--batch-size", 3
    )
    pd.testing.assert_frame_equal(small, large.head(3), check_exact=True)
