"""run.json's provenance (issue 15 item 5): the code's commit and dirty flag, the
experiment's repository, the SHA-256 of replayed data, the optional engines' versions."""

import hashlib
import json
import subprocess

import numpy as np
import pandas as pd
import pytest

from tests.conftest import REPO, base_experiment


def _git(folder, *args):
    return subprocess.run(
        ["git", "-C", str(folder), *args], capture_output=True, text=True, check=True
    ).stdout.strip()


def _info(run):
    return json.loads((run / "run.json").read_text())


def test_the_experiment_repository_commit_and_dirty_flag(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", path.name)
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "exp")
    assert cli("run", path, "--out", tmp_path / "clean").exit_code == 0
    clean = _info(tmp_path / "clean")
    assert clean["experiment_repository"] == {
        "commit": _git(tmp_path, "rev-parse", "HEAD"),
        "dirty": False,
    }
    assert clean["git_commit"] == clean["experiment_repository"]["commit"]
    path.write_text(path.read_text().replace("seed = 3", "seed = 4"))
    assert cli("run", path, "--out", tmp_path / "dirty").exit_code == 0
    assert _info(tmp_path / "dirty")["experiment_repository"]["dirty"] is True


def test_outside_a_repository_there_is_no_commit(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    assert cli("run", path, "--out", tmp_path / "r").exit_code == 0
    inside = (
        subprocess.run(["git", "-C", str(tmp_path), "rev-parse"], capture_output=True).returncode
        == 0
    )
    if inside:
        pytest.skip("the temporary folder is inside a git repository")
    info = _info(tmp_path / "r")
    assert info["experiment_repository"] is None and info["git_commit"] is None


def test_the_code_that_ran_is_this_checkout(write_experiment, cli, tmp_path):
    try:
        head = _git(REPO, "rev-parse", "HEAD")
    except subprocess.CalledProcessError:
        pytest.skip("not a git checkout")
    path = write_experiment(base_experiment(experiment={"duration": 0.2}))
    assert cli("run", path, "--out", tmp_path / "r").exit_code == 0
    info = _info(tmp_path / "r")
    assert info["code"]["commit"] == head and isinstance(info["code"]["dirty"], bool)
    dirty = bool(_git(REPO, "status", "--porcelain", "--untracked-files=no", "--", "ehcli"))
    assert info["code"]["dirty"] is dirty
    # the built-in plugins are an editable install in the same checkout
    assert info["plugins"]["controller:alleyne-c2"]["source"]["commit"] == head


def test_a_replayed_recording_is_hashed(write_experiment, cli, tmp_path):
    t = np.arange(0, 0.5, 1e-3)
    frame = pd.DataFrame({"t": t, "x": 1e-4 * np.sin(2 * np.pi * t), "p": 3e6 + 0 * t})
    frame.to_csv(tmp_path / "rig.csv", index=False)
    doc = base_experiment(experiment={"source": "replay"})
    del doc["experiment"]["duration"]
    doc["replay"] = {
        "file": "rig.csv",
        "time": {"column": "t"},
        "position": {"column": "x"},
        "p_load": {"column": "p"},
    }
    doc["metrics"] = {"start": 0.1}
    result = cli("run", write_experiment(doc, "replay.toml"), "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    expected = hashlib.sha256((tmp_path / "rig.csv").read_bytes()).hexdigest()
    assert _info(tmp_path / "r")["replay"]["sha256"] == expected


def test_run_json_and_the_run_say_which_loop_each_batch_ran(write_experiment, cli, tmp_path):
    # issue 25 item 2: nothing told the user which loop ran, nor why a batch fell back
    path = write_experiment(
        base_experiment(experiment={"duration": 0.2}, sweep={"grid": {"plant.c_neg": [6e9, 7e9]}})
    )
    result = cli("run", path, "--out", "c", "--batch-size", "1")
    assert result.exit_code == 0, result.output
    assert _info(tmp_path / "c")["loops"] == [{"loop": "compiled", "reason": "", "batches": 2}]
    assert "loop: compiled (2 batches)" in result.output
    replay = cli("run", REPO / "experiments/replay/vtnsi-act5.toml", "--out", "r")
    assert replay.exit_code == 0, replay.output
    [loop] = _info(tmp_path / "r")["loops"]
    assert loop["loop"] == "numpy" and loop["reason"].startswith("replay") and loop["batches"] == 1
    assert "loop: numpy for 1 of 1 batch(es) (replay: " in replay.output
