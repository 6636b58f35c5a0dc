"""Recorded-data replay: round trip, bad data, and the real vtnsi recordings."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from tests.conftest import REPO, cases_of

DATA = REPO / "data" / "vtnsi-rotary-actuator"
VTNSI = sorted(DATA.glob("vtnsi_Act_*.txt"))


def fig14(duration=3.0):
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc["experiment"]["duration"] = duration
    doc["metrics"]["start"] = 1.0
    return doc


def rig_replay():
    """fig14 replaying rig.csv: time in ms, position in um, p1 and p2 in bar."""
    doc = fig14(duration=2.0)
    doc["experiment"]["source"] = "replay"
    doc["replay"] = {
        "file": "rig.csv",
        "time": {"column": "time_ms", "scale": 1e-3},
        "position": {"column": "x_um", "scale": 1e-6},
        "p1": {"column": "p1_bar", "scale": 1e5},
        "p2": {"column": "p2_bar", "scale": 1e5},
    }
    return doc


def test_round_trip_replay_reproduces_the_simulated_commands(write_experiment, cli, tmp_path):
    sim = write_experiment(fig14(), "sim.toml")
    assert cli("run", sim, "--out", tmp_path / "sim").exit_code == 0
    exported = tmp_path / "case0.parquet"
    result = cli("export", tmp_path / "sim", "--case", 0, "-o", exported)
    assert result.exit_code == 0 and "[replay]" in result.output
    replay = fig14()
    replay["experiment"]["source"] = "replay"
    del replay["experiment"]["duration"]
    replay["replay"] = tomllib.loads(result.output.split("\n", 1)[1])["replay"]
    path = write_experiment(replay, "replay.toml")
    out = cli("run", path, "--out", tmp_path / "replay")
    assert out.exit_code == 0, out.output
    simulated = pd.read_parquet(tmp_path / "sim" / "timeseries")
    replayed = pd.read_parquet(tmp_path / "replay" / "timeseries")
    assert len(replayed) == len(simulated)
    # the controller cannot tell replay from simulation: the same commands, to rounding
    np.testing.assert_allclose(replayed["u"], simulated["u"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(replayed["u_recorded"], simulated["u"], rtol=0, atol=0)
    np.testing.assert_array_equal(replayed["force_hat"], simulated["force_hat"])
    cases = pd.read_parquet(tmp_path / "replay" / "cases.parquet")
    assert cases["u_rms_difference"][0] < 1e-12
    # other gains on the recording: the same metrics to the bit, u_rms_difference
    # included, whether the cases run together or one a batch
    replay["sweep"] = {"grid": {"controller.K3": [2e-11, 3e-11, 4e-11]}}
    swept = write_experiment(replay, "swept.toml")
    for out, size in (("together", 3), ("alone", 1)):
        result = cli("run", swept, "--out", tmp_path / out, "--batch-size", size)
        assert result.exit_code == 0, result.output
    together, alone = (cases_of(tmp_path / r) for r in ("together", "alone"))
    assert (together["u_rms_difference"][1:] > 1e-3).all()
    pd.testing.assert_frame_equal(together, alone, check_exact=True)
    # the load cell (the exported true force) is what the replay's force metrics use
    sim_cases = pd.read_parquet(tmp_path / "sim" / "cases.parquet")
    assert cases["rms_error"][0] == pytest.approx(sim_cases["rms_error"][0], rel=1e-12)


def test_a_sweep_over_controller_parameters_on_one_recording(write_experiment, cli, tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(0, 2.0, 1e-3)
    frame = pd.DataFrame(
        {
            "time_ms": t * 1e3,
            "x_um": 1e3 * np.sin(2 * np.pi * t),
            "p1_bar": 40 + 5 * np.sin(2 * np.pi * t) + rng.normal(0, 0.1, t.size),
            "p2_bar": np.full(t.size, 10.0),
        }
    )
    frame.loc[500:505, "x_um"] = np.nan
    csv = tmp_path / "rig.csv"
    frame.to_csv(csv, index=False)
    doc = rig_replay()
    doc["sweep"] = {"grid": {"controller.K3": [1e-11, 2e-11]}}
    result = cli("run", write_experiment(doc, "sweep.toml"), "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    assert "missing: position 6" in result.output
    ts = pd.read_parquet(tmp_path / "r" / "timeseries")
    assert np.allclose(
        ts[ts.case == 0]["p_load"].to_numpy()[:3], (frame["p1_bar"][:3] - 10.0) * 1e5
    )
    assert np.all(np.isfinite(ts["x_hat"])), "missing samples are predict-only steps"
    u0, u1 = (ts[ts.case == c]["u"].to_numpy() for c in (0, 1))
    assert not np.allclose(u0, u1)


def test_blank_and_infinite_readings_are_missing_samples_not_nan_commands(
    write_experiment, cli, tmp_path
):
    # issue 16 item 6: one blank pressure cell made u NaN for every later sample, and
    # inf or 1e309 counted as "missing: none" while the estimates went NaN
    t = np.arange(0, 2.0, 1e-3)
    lines = ["time_ms,x_um,p1_bar,p2_bar"]
    for k, tk in enumerate(t):
        p1 = f"{40 + 5 * np.sin(2 * np.pi * tk):.6f}"
        x = f"{1e3 * np.sin(2 * np.pi * tk):.6f}"
        if k == 700:
            p1 = ""  # a blank cell
        if k == 900:
            x = "1e309"  # overflows to inf
        if k == 1100:
            p1 = "inf"
        lines.append(f"{tk * 1e3:.3f},{x},{p1},10.0")
    (tmp_path / "rig.csv").write_text("\n".join(lines) + "\n")
    doc = rig_replay()
    result = cli("run", write_experiment(doc, "gaps.toml"), "--out", tmp_path / "r")
    assert result.exit_code == 0, result.output
    assert "position 1" in result.output and "p_load 2" in result.output, result.output
    ts = pd.read_parquet(tmp_path / "r" / "timeseries")
    assert np.all(np.isfinite(ts["u"])), "a missing reading holds the command"
    assert ts["u"].iloc[700] == ts["u"].iloc[699] and ts["u"].iloc[1100] == ts["u"].iloc[1099]
    assert np.all(np.isfinite(ts["x_hat"])) and np.all(np.isfinite(ts["force_hat"]))
    info = json.loads((tmp_path / "r" / "run.json").read_text())
    assert info["replay"]["missing_samples"] == {"position": 1, "p_load": 2}


BAD = [
    ("no_column.csv", "t,x\n0,1\n0.001,2\n", {"position": {"column": "pos"}}, "no column 'pos'"),
    ("text.csv", "t,x\n0,1\n0.001,abc\n", {}, "non-numeric value 'abc'"),
    ("backwards.csv", "t,x\n0,1\n0.002,2\n0.001,3\n", {}, "time goes backwards at data row 3"),
    ("repeat.csv", "t,x\n0,1\n0.001,2\n0.001,3\n", {}, "time repeats at data row 3"),
    ("empty.csv", "", {}, "the file is empty"),
    ("one.csv", "t,x\n0,1\n", {}, "1 data row(s)"),
    ("nowhere.csv", None, {}, "no such file"),
]


@pytest.mark.parametrize("name, text, mapping, fragment", BAD, ids=[b[0] for b in BAD])
def test_bad_recordings_give_one_line(
    write_experiment, cli, tmp_path, name, text, mapping, fragment
):
    if text is not None:
        (tmp_path / name).write_text(text)
    doc = fig14()
    doc["experiment"]["source"] = "replay"
    doc["replay"] = {"file": name, "time": {"column": "t"}, "position": {"column": "x"}, **mapping}
    result = cli("run", write_experiment(doc, "bad.toml"))
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and name in lines[0], lines
    assert not (tmp_path / "results").exists()


def test_the_real_recordings_are_in_the_repo():
    # data/vtnsi-rotary-actuator/ holds four recordings (see its PROVENANCE.md); none may go missing
    assert len(VTNSI) == 4, VTNSI
    assert (DATA / "vtnsi_actuator_dataset_LICENSE.txt").is_file()
    assert (DATA / "PROVENANCE.md").is_file()


@pytest.mark.parametrize("path", VTNSI, ids=[p.name[:12] for p in VTNSI])
def test_vtnsi_recordings_replay_with_finite_estimates(cli, tmp_path, path):
    doc = tomllib.loads((REPO / "experiments/replay/vtnsi-act5.toml").read_text())
    doc["replay"]["file"] = str(path)
    experiment = tmp_path / "vtnsi.toml"
    experiment.write_text(tomli_w.dumps(doc))
    result = cli("run", experiment, "--out", tmp_path / "v")
    assert result.exit_code == 0, result.output
    ts = pd.read_parquet(tmp_path / "v" / "timeseries")
    for column in ("x_hat", "v_hat", "a_hat", "force_hat", "u"):
        assert np.all(np.isfinite(ts[column])), column
    # during the stroke the pressure difference pushes the way the actuator moves
    stroke = np.abs(ts["v_hat"]) > 0.3 * np.abs(ts["v_hat"]).max()
    assert stroke.sum() > 50
    agree = np.sign(ts["p_load"][stroke]) == np.sign(ts["v_hat"][stroke])
    assert agree.mean() > 0.95, f"{path.name}: sign agreement {agree.mean():.2f}"


def test_replay_file_path_is_relative_to_the_experiment():
    doc = tomllib.loads((REPO / "experiments/replay/vtnsi-act5.toml").read_text())
    target = (REPO / "experiments/replay" / doc["replay"]["file"]).resolve()
    assert target == (DATA / Path(doc["replay"]["file"]).name).resolve()
    assert target.is_file()
