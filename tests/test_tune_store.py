"""A tuning never loses or worsens anything (issue 23 items 4-7): its folder is a store like
a run's (lock, refusal of a foreign --out, history), --apply writes only a better file and
writes it safely, a full disk or a signal keeps what finished, and a resume or a budget
extension ends where an uninterrupted tuning does."""

import json
import os
import resource
import shlex
import signal
import stat
import subprocess

import pandas as pd
import pytest

from ehcli.store import RunWriter, TuneWriter
from tests.conftest import EHCLI, base_experiment
from tests.test_tune import interrupt_generation, tune_doc


def _frames_equal(a, b):
    pd.testing.assert_frame_equal(pd.read_parquet(a), pd.read_parquet(b))


def test_out_onto_a_run_or_a_users_folder_is_refused_and_both_stay(write_experiment, cli, tmp_path):
    assert cli("run", write_experiment(base_experiment(), "run.toml")).exit_code == 0
    run = tmp_path / "results" / "t"
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    tuning = write_experiment(tune_doc(budget=8, population=4))
    refused = cli("tune", tuning, "--out", run)
    assert refused.exit_code == 2 and "holds an ehcli run, not a tuning" in refused.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    mine = tmp_path / "thesis"
    mine.mkdir()
    (mine / "chapter.tex").write_text("results")
    refused = cli("tune", tuning, "--out", mine)
    assert refused.exit_code == 2 and "is not an ehcli tuning (no tune.json)" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1
    assert [p.name for p in mine.iterdir()] == ["chapter.tex"]
    assert not (tmp_path / ".thesis.partial").exists()
    # and a run onto a tuning
    assert cli("tune", tuning, "--out", "results/tuned").exit_code == 0
    refused = cli("run", write_experiment(base_experiment(), "run.toml"), "--out", "results/tuned")
    assert refused.exit_code == 2 and "holds an ehcli tuning, not a run" in refused.stderr
    assert (tmp_path / "results" / "tuned" / "tune.json").is_file()


def test_a_live_tuning_or_run_refuses_a_second_writer_at_once(write_experiment, cli, tmp_path):
    """The same lock as a run's: while one process writes the folder, a run and a tuning
    into it are refused in one line, and its staging folder is left untouched."""
    tuning = write_experiment(tune_doc(budget=8, population=4))
    out = tmp_path / "results" / "busy"
    live = TuneWriter(out, "someone else's", resume=False)  # as a live tuning holds it
    try:
        (live.staging / "trials.parquet").write_bytes(b"theirs")
        for args in (("tune", tuning), ("run", write_experiment(base_experiment(), "r.toml"))):
            refused = cli(*args, "--out", out)
            assert refused.exit_code == 2, refused.output
            assert "another " in refused.stderr and "is writing it" in refused.stderr
            assert (live.staging / "trials.parquet").read_bytes() == b"theirs"
    finally:
        live.close()
    running = RunWriter(tmp_path / "results" / "r", "a run's")
    try:
        refused = cli("tune", tuning, "--out", "results/r")
        assert refused.exit_code == 2 and "is writing it" in refused.stderr
        assert (running.staging / "rows").is_dir()  # the run's staging kept
    finally:
        running.close()


def test_a_rerun_keeps_the_tuning_it_replaces_and_runs_lists_tunings(
    write_experiment, cli, tmp_path
):
    path = write_experiment(tune_doc(budget=8, population=4))
    assert cli("tune", path).exit_code == 0
    first = tmp_path / "results" / "t-tune" / "trials.parquet"
    kept_bytes = first.read_bytes()
    assert cli("tune", path, "--set", "tune.seed=5").exit_code == 0
    (kept,) = (tmp_path / "results" / "t-tune.history").iterdir()
    assert (kept / "trials.parquet").read_bytes() == kept_bytes
    assert (kept / "best.toml").is_file() and (kept / "tune.json").is_file()
    assert first.read_bytes() != kept_bytes
    assert cli("run", write_experiment(base_experiment(), "run.toml")).exit_code == 0
    listed = json.loads(cli("runs", "--format", "json").output)
    kinds = {(r["kind"], r["latest"]) for r in listed}
    assert kinds == {("tuning", True), ("tuning", False), ("run", True)}
    newest = next(r for r in listed if r["kind"] == "tuning" and r["latest"])
    assert newest["cases"] == 9  # 8 evaluations and the file's values
    trials = pd.read_parquet(first)
    assert newest["best"] == pytest.approx(trials.loc[trials["status"] == "ok", "objective"].min())
    table = cli("runs").output
    assert "tuning: 9 evaluation(s)" in table and "best objective" in table


def test_resume_with_nothing_stored_says_so_and_writes_nothing(write_experiment, cli, tmp_path):
    result = cli("tune", write_experiment(tune_doc(budget=8, population=4)), "--resume")
    assert result.exit_code == 2
    assert "--resume: nothing of this tuning is stored at results/t-tune" in result.stderr
    assert not (tmp_path / "results").exists() or not any((tmp_path / "results").iterdir())


def test_the_file_values_are_evaluated_first_on_the_same_replicates(
    write_experiment, cli, tmp_path
):
    """Trial 0 is the file's own gains; `ehcli run` of the file with the same replicates
    gives the same mean to rounding (common random numbers), and the result says the
    improvement over it."""
    path = write_experiment(tune_doc(budget=16))
    result = cli("tune", path)
    assert result.exit_code == 0, result.output
    trials = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    start = trials.iloc[0]
    assert start["role"] == "file" and start["evaluation"] == 0
    assert start["controller.K3"] == 2.0e-11 and start["controller.rho_K"] == 5.0e-8
    run = cli("run", path, "--set", "sweep.repeat=2", "--out", "results/file")
    assert run.exit_code == 0, run.output
    cases = pd.read_parquet(tmp_path / "results" / "file" / "cases.parquet")
    assert cases["rms_error"].mean() == pytest.approx(start["objective"], rel=1e-12)
    best = trials.loc[trials["objective"].idxmin()]
    change = 100 * (best["objective"] - start["objective"]) / start["objective"]
    assert f"against the file's values' {start['objective']:.4g} N" in result.output
    assert f"({change:+.1f} %)" in result.output


def test_apply_writes_nothing_when_the_best_does_not_beat_the_file(write_experiment, cli, tmp_path):
    """Bounds that hold only worse gains than the file's (outside them): no candidate
    beats it, so --apply leaves the file byte for byte; --force writes the search's best."""
    keys = {"controller.K3": {"low": 2e-12, "high": 4e-12, "scale": "log"}}
    path = write_experiment(tune_doc(keys=keys, budget=8, population=4))
    before = path.read_bytes()
    result = cli("tune", path, "--apply")
    assert result.exit_code == 0, result.output
    assert "not applied: no candidate beat the file's own values" in result.output
    assert path.read_bytes() == before
    forced = cli("tune", path, "--apply", "--force")
    assert forced.exit_code == 0 and "applied (--force): " in forced.output
    import tomllib

    written = tomllib.loads(path.read_text())["controller"]["K3"]
    assert 2e-12 <= written <= 4e-12


def test_apply_writes_nothing_when_the_best_is_worse_on_validation(
    write_experiment, cli, tmp_path, monkeypatch
):
    from ehcli.tune.validation import ValidationResult

    doc = tune_doc(budget=8, population=4)
    doc["tune"]["validation"] = {"grid": {"reference.frequency": [0.7, 1.3]}, "replicates": 1}
    path = write_experiment(doc)
    before = path.read_bytes()
    monkeypatch.setattr(ValidationResult, "best_is_worse", lambda self, direction: True)
    result = cli("tune", path, "--apply")
    assert result.exit_code == 0, result.output
    assert "WARNING: the best is WORSE than the file's own values" in result.stderr
    assert "not applied: the best is worse than the file's own values on the held-out" in (
        result.output
    )
    assert path.read_bytes() == before


def test_validation_is_held_out_printed_side_by_side_and_stored(write_experiment, cli, tmp_path):
    doc = tune_doc(budget=8, population=4)
    doc["tune"]["validation"] = {
        "random": {
            "n": 3,
            "seed": 4,
            "reference.frequency": {"dist": "uniform", "mean": 1.2, "spread": 0.5},
        },
        "replicates": 2,
    }
    path = write_experiment(doc)
    result = cli("tune", path)
    assert result.exit_code == 0, result.output
    folder = tmp_path / "results" / "t-tune"
    table = pd.read_parquet(folder / "validation.parquet")
    assert sorted(table["scenario"].unique()) == ["v0", "v1", "v2"]
    assert set(table["candidate"]) == {"file", "best"}
    info = json.loads((folder / "tune.json").read_text())
    assert set(info["validation"]["objective"]) == {"file", "best"}
    # held out: the search never ran those frequencies
    trials = pd.read_parquet(folder / "trials.parquet")
    assert not any(c.startswith("v0.") for c in trials.columns)
    # the file's values on v1, re-run by `ehcli run` on validation's noise (streams 2, 3)
    v1 = table[(table["candidate"] == "file") & (table["scenario"] == "v1")].iloc[0]
    frequency = float(v1["reference.frequency"])
    rerun = cli(
        "run",
        path,
        "--set",
        f"reference.frequency={frequency!r}",
        "--set",
        "sweep.repeat=4",
        "--out",
        "results/v1",
    )
    assert rerun.exit_code == 0, rerun.output
    cases = pd.read_parquet(tmp_path / "results" / "v1" / "cases.parquet")
    assert cases["rms_error"].iloc[2:].mean() == pytest.approx(v1["objective"], rel=1e-12)
    line = next(x for x in result.output.splitlines() if x.strip().startswith("v1"))
    assert f"{v1['objective']:.4g}" in line


def _apply_tuning(cli, path):
    return cli("tune", path, "--apply", "--set", "tune.budget=8", "--set", "tune.population=4")


def test_apply_keeps_the_mode_and_writes_through_a_symlink(write_experiment, cli, tmp_path):
    real = write_experiment(tune_doc(), "real.toml")
    real.chmod(0o640)
    link = tmp_path / "exp.toml"
    link.symlink_to(real.name)
    before = real.read_text()
    result = _apply_tuning(cli, link)
    assert result.exit_code == 0, result.output
    assert "applied: " in result.output
    assert link.is_symlink() and os.readlink(link) == "real.toml"
    assert real.read_text() != before and "K3" in real.read_text()
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    assert [p.name for p in tmp_path.glob(".*.tmp")] == []


@pytest.mark.parametrize("what", ["file", "folder"])
def test_apply_refuses_a_read_only_file_or_folder_in_one_line(
    write_experiment, cli, tmp_path, what
):
    folder = tmp_path / "exps"
    folder.mkdir()
    path = folder / "exp.toml"
    path.write_text(write_experiment(tune_doc()).read_text())
    before = path.read_bytes()
    (path if what == "file" else folder).chmod(0o444 if what == "file" else 0o555)
    try:
        result = _apply_tuning(cli, path)
    finally:
        folder.chmod(0o755)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.stderr
    assert "read-only" in lines[0] and "best.toml" in lines[0]
    assert path.read_bytes() == before
    if what == "file":
        assert stat.S_IMODE(path.stat().st_mode) == 0o444
    assert (tmp_path / "results" / "t-tune" / "best.toml").is_file()  # the tuning is kept


def test_apply_refuses_a_file_edited_during_the_tuning(
    write_experiment, cli, tmp_path, monkeypatch
):
    """best.toml is built from the text tuned; a file changed since is not overwritten."""
    from ehcli.tune import search

    path = write_experiment(tune_doc())
    real = search.tune

    def edited_meanwhile(*args, **kwargs):
        path.write_text(path.read_text() + "\n# the user's note\n")
        return real(*args, **kwargs)

    monkeypatch.setattr(search, "tune", edited_meanwhile)
    monkeypatch.setattr("ehcli.tune.cli.tune", edited_meanwhile)
    result = _apply_tuning(cli, path)
    assert result.exit_code == 2
    assert "changed since the tuning read it; not written" in result.stderr
    assert path.read_text().endswith("# the user's note\n")
    best = (tmp_path / "results" / "t-tune" / "best.toml").read_text()
    assert "the user's note" not in best


def _subprocess_tune(cwd, *args, limit=None):
    def preexec():
        if limit is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [*EHCLI, "tune", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        preexec_fn=preexec,
    )


def test_a_full_disk_is_one_line_and_resume_finishes_it(write_experiment, cli, tmp_path):
    """RLIMIT_FSIZE stops trials.parquet from growing past 17 kB after two generations:
    exit 1, one line, the staging kept; --resume then ends where an uninterrupted tuning
    does."""
    path = write_experiment(tune_doc(budget=32))
    assert cli("tune", path, "--out", "results/whole").exit_code == 0
    full = _subprocess_tune(tmp_path, path, "--out", "results/full", limit=17_000)
    assert full.returncode == 1, full.stdout + full.stderr
    lines = full.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in full.stderr
    assert "File too large" in lines[0] and "Resume with: " in lines[0]
    assert (tmp_path / "results" / ".full.partial" / "trials.parquet").is_file()
    command = shlex.split(lines[0].split("Resume with: ")[1])
    assert command[-1] == "--resume" and "--out" in command
    resumed = cli(*command[1:])
    assert resumed.exit_code == 0, resumed.output
    _frames_equal(
        tmp_path / "results" / "whole" / "trials.parquet",
        tmp_path / "results" / "full" / "trials.parquet",
    )


def test_a_larger_budget_resumes_the_finished_tuning_as_an_uninterrupted_one(
    write_experiment, cli, tmp_path
):
    path = write_experiment(tune_doc(budget=16, tolerance=0.0))
    assert cli("tune", path, "--out", "results/grown").exit_code == 0
    grown = cli("tune", path, "--out", "results/grown", "--set", "tune.budget=40", "--resume")
    assert grown.exit_code == 0, grown.output
    assert "resumed: 2 generation(s) of results/grown already stored" in grown.output
    assert cli("tune", path, "--out", "results/whole", "--set", "tune.budget=40").exit_code == 0
    _frames_equal(
        tmp_path / "results" / "whole" / "trials.parquet",
        tmp_path / "results" / "grown" / "trials.parquet",
    )
    kept = list((tmp_path / "results" / "grown.history").iterdir())
    assert len(pd.read_parquet(kept[0] / "trials.parquet")) == 17  # the 16-budget tuning


def test_the_interrupt_hint_repeats_every_option_and_resumes(
    write_experiment, cli, tmp_path, monkeypatch
):
    path = write_experiment(tune_doc(budget=12, population=4))
    # first, as it ends uninterrupted (before --apply below changes the file)
    assert cli("tune", path, "--out", "results/whole", "--set", "tune.seed=7").exit_code == 0
    options = ("--out", "results/mine", "--set", "tune.seed=7", "--jobs", "2", "--apply")
    restore = interrupt_generation(monkeypatch, 2)
    first = cli("tune", path, *options)
    assert first.exit_code == 130
    hint = first.stderr.strip().splitlines()[-1]
    command = shlex.split(hint.split("Resume with: ")[1])
    for option in ("--out", "results/mine", "--set", "tune.seed=7", "--jobs", "2", "--apply"):
        assert option in command, hint
    restore()
    resumed = cli(*command[1:])
    assert resumed.exit_code == 0, resumed.output
    assert "resumed: 1 generation(s)" in resumed.output
    _frames_equal(
        tmp_path / "results" / "whole" / "trials.parquet",
        tmp_path / "results" / "mine" / "trials.parquet",
    )


def _running_tuning(tmp_path, path, out: str, generation: int, *more: str) -> subprocess.Popen:
    """A long `ehcli tune` process, returned once it has printed generation ``generation``
    (each generation is stored before its line)."""
    process = subprocess.Popen(
        [*EHCLI, "tune", str(path), "--out", out, *more],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert process.stdout is not None
    for line in process.stdout:
        if line.startswith(f"generation {generation:>3}"):
            break
    return process


def test_sigterm_keeps_the_finished_generations_with_a_resume_hint(write_experiment, tmp_path):
    """On 2 processes: the forked workers die of the signal quietly (no handler of the
    parent's left in them), the parent says what is kept and how to resume."""
    path = write_experiment(tune_doc(budget=400, population=4, tolerance=0.0))
    process = _running_tuning(tmp_path, path, "results/term", 1, "--jobs", "2")
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate()
    assert process.returncode == 143, stderr
    assert "terminated (SIGTERM); the finished generations are kept. Resume with: " in stderr
    assert "--jobs 2" in stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    stored = pd.read_parquet(tmp_path / "results" / ".term.partial" / "trials.parquet")
    assert stored["generation"].nunique() >= 2


def test_one_replicate_prints_no_nan_and_a_small_budget_says_what_it_runs(
    write_experiment, cli, tmp_path
):
    result = cli("tune", write_experiment(tune_doc(budget=3, population=4, replicates=1)))
    assert result.exit_code == 0, result.output
    assert "nan" not in result.output
    assert "budget 3 is below one population (4): running one generation of 4" in result.output
    assert "stopped: budget: 4 evaluations of at most 3" in result.output


def test_a_converged_search_stops_before_its_budget(write_experiment, cli, tmp_path):
    """With no noise the objective of a point is exact: once the best stops improving by
    5e-3 of itself for 5 generations, the search ends, and says why."""
    path = write_experiment(tune_doc(noise=False, budget=2000, patience=5, replicates=1))
    result = cli("tune", path)
    assert result.exit_code == 0, result.output
    assert "stopped: converged: the best improved by at most 0.005" in result.output
    trials = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    assert len(trials) < 2000
    info = json.loads((tmp_path / "results" / "t-tune" / "tune.json").read_text())
    assert info["stop"].startswith("converged")
    best = trials.loc[trials["status"] == "ok"].groupby("generation")["fitness"].min().cummin()
    last = best.iloc[-1]
    assert best.iloc[-6] - last <= 5e-3 * abs(best.iloc[-6])


def test_a_search_whose_candidates_repeat_stops_on_cma_es_own_criteria(
    write_experiment, cli, tmp_path
):
    """No tolerance of ours: a one-key, noise-free search stops when its candidates round
    to the same values (the issue's 600-evaluation budget spent on 2 distinct points)."""
    keys = {"controller.K3": {"low": 5e-12, "high": 4.5e-11, "scale": "log"}}
    doc = tune_doc(noise=False, budget=3000, tolerance=0.0, replicates=1, digits=3, keys=keys)
    result = cli("tune", write_experiment(doc))
    assert result.exit_code == 0, result.output
    assert "stopped: converged: CMA-ES's tol" in result.output
    trials = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    assert len(trials) < 300
    last = trials[trials["generation"] == trials["generation"].max()]
    assert last["controller.K3"].nunique() <= 2


def test_the_convergence_figure_has_a_log_axis_and_marks_the_file_values(tmp_path):
    from ehcli.tune.output import convergence_figure

    trials = pd.DataFrame(
        {
            "evaluation": [0, 1, 2, 3],
            "role": ["file", "search", "search", "search"],
            "objective": [9.6, 30.0, 8.0, float("nan")],
            "status": ["ok", "ok", "ok", "unstable"],
        }
    )
    figure = convergence_figure(trials, "rms_error", "minimize", "t")
    (ax,) = figure.axes
    assert ax.get_yscale() == "log"
    labels = [line.get_label() for line in ax.get_lines()]
    assert "the file's values (9.6)" in labels
    marked = next(line for line in ax.get_lines() if line.get_label().startswith("the file"))
    assert list(marked.get_xdata()) == [0] and list(marked.get_ydata()) == [9.6]
    assert any("penalized" in label for label in labels)


def test_two_tunings_as_two_processes_the_second_is_refused_at_once(write_experiment, tmp_path):
    """Two tunings as two processes: the second, started while the first runs, is
    refused at once and the first finishes untouched."""
    path = write_experiment(tune_doc(budget=400, population=4, tolerance=0.0))
    first = _running_tuning(tmp_path, path, "results/two", 0)
    second = _subprocess_tune(tmp_path, path, "--out", "results/two")
    first.send_signal(signal.SIGINT)
    first.communicate()
    assert second.returncode == 2, second.stderr
    assert "is writing it" in second.stderr and len(second.stderr.strip().splitlines()) == 1
    assert first.returncode == 130
    assert (tmp_path / "results" / ".two.partial" / "trials.parquet").is_file()
