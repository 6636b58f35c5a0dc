"""`ehcli identify plant` and the driven source it runs on (issue 29).

The independent checks: a driven run against the closed-loop simulation it
replays (the plant tested against solve_ivp elsewhere), and the fits against
the hidden values of recordings made by ehcli itself (ehcli.testing.plant_rig).
The 20-seed coverage study is tools/identify_coverage.py; a 3-seed version
is here.
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
import tomli_w

from ehcli.analysis.fit import fit_metrics, noise_level
from ehcli.testing.plant_rig import (
    FIT_BOUNDS,
    HIDDEN_PLANT,
    PAPER_NOISE,
    REPLAY_COLUMNS,
    fit_document,
    fit_file,
    record_rig,
)
from tests.conftest import REPO, base_experiment

KEYS = list(FIT_BOUNDS)
TRUTH = np.array([HIDDEN_PLANT[k] for k in KEYS])


@pytest.fixture(scope="module")
def rigs(tmp_path_factory):
    """Recordings of the hidden plant, 4 s each: without noise, with the paper's, held out."""
    folder = tmp_path_factory.mktemp("rigs")
    return {
        "clean": record_rig(folder / "clean.parquet", HIDDEN_PLANT, duration=4.0, seed=1),
        "noisy": record_rig(
            folder / "noisy.parquet", HIDDEN_PLANT, duration=4.0, seed=1, sensors=PAPER_NOISE
        ),
        "held": record_rig(
            folder / "held.parquet",
            HIDDEN_PLANT,
            duration=4.0,
            seed=2,
            sensors=PAPER_NOISE,
            amplitude=1.0,
        ),
    }


def _write(path, doc):
    path.write_text(tomli_w.dumps(doc))
    return path


def test_the_plant_driven_by_a_runs_command_reproduces_the_run(cli, tmp_path, write_experiment):
    # item 1: the closed-loop C2 run's command, replayed into the plant open loop, must
    # give back its states (the same plant, the same held command): to the bit
    doc = base_experiment(
        friction={"model": "karnopp-stribeck"},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
    )
    assert cli("run", write_experiment(doc, "c2.toml"), "--out", tmp_path / "c2").exit_code == 0
    assert (
        cli("export", tmp_path / "c2", "--case", "0", "-o", tmp_path / "rec.parquet").exit_code == 0
    )
    recording = pd.read_parquet(tmp_path / "rec.parquet")
    ps = 1.0344e7  # the preset's supply: chambers with p1 + p2 = Ps, p1 - p2 = p_load
    recording["p1"] = 0.5 * (ps + recording["p_load"])
    recording["p2"] = 0.5 * (ps - recording["p_load"])
    recording.to_parquet(tmp_path / "rec.parquet")
    driven = {
        "experiment": {"name": "driven", "source": "driven", "seed": 3},
        "friction": {"model": "karnopp-stribeck"},
        "reference": doc["reference"],  # x0 = "equilibrium": at rest with F_d(0), as the run
        "replay": {
            "file": "rec.parquet",
            "time": {"column": "t"},
            "u": {"column": "u"},
            "position": {"column": "position"},
            "p1": {"column": "p1"},
            "p2": {"column": "p2"},
            "force": {"column": "force"},
        },
    }  # no [controller]: a driven run's command is the recording's
    result = cli("run", write_experiment(driven, "driven.toml"), "--out", tmp_path / "d")
    assert result.exit_code == 0, result.output
    run = pd.read_parquet(tmp_path / "c2" / "timeseries")
    replayed = pd.read_parquet(tmp_path / "d" / "timeseries")
    for column in ("x", "v", "p_load", "x_spool", "friction", "u"):
        np.testing.assert_array_equal(replayed[column], run[column], err_msg=column)
    # the recorded channels beside the simulated ones, in SI with their units
    np.testing.assert_array_equal(replayed["x_recorded"], run["meas.x"])
    np.testing.assert_allclose(replayed["p1"] - replayed["p2"], replayed["p_load"], atol=1e-6)
    np.testing.assert_allclose(replayed["p1_recorded"], recording["p1"])
    np.testing.assert_array_equal(replayed["force_recorded"], run["force"])
    units = json.loads(
        pq.read_schema(tmp_path / "d/timeseries/case-000000.parquet").metadata[b"ehcli.units"]
    )
    assert units["x_recorded"] == "m" and units["p1"] == "Pa" and units["force_recorded"] == "N"
    cases = pd.read_parquet(tmp_path / "d" / "cases.parquet")
    # the fit metrics: the true states against noisy readings leave the noise
    assert cases["rmse_x"][0] == pytest.approx(1e-6, rel=0.1)
    assert cases["rmse_p1"][0] == pytest.approx(1e4, rel=0.1)  # half of p_load's 2e4
    # (force control holds the piston nearly still: its position's variation is the noise)
    assert cases["fit_x"][0] == pytest.approx(100 * (1 - cases["nrmse_x"][0]))
    assert np.isnan(cases["rms_error"][0]), "a driven run tracks nothing"


def test_x0_recording_starts_a_driven_run_at_the_first_recorded_sample(cli, tmp_path):
    t = np.arange(500) * 1e-3
    frame = pd.DataFrame(
        {"t": t, "u": 0.01 * np.sin(2 * np.pi * 5 * t), "position": 2e-3, "p_load": 1.5e6}
    )
    frame.to_parquet(tmp_path / "offset.parquet")
    doc = {
        "experiment": {"name": "x0", "source": "driven"},
        "plant": {"x0": "recording"},
        "replay": {"file": "offset.parquet", **REPLAY_COLUMNS},
    }
    assert cli("run", _write(tmp_path / "x0.toml", doc), "--out", tmp_path / "r").exit_code == 0
    series = pd.read_parquet(tmp_path / "r" / "timeseries")
    assert series["x"][0] == 2e-3 and series["p_load"][0] == 1.5e6 and series["v"][0] == 0.0
    assert series["x_spool"][0] == 0.0  # settled on the first command, u(0) = 0
    doc["experiment"]["source"] = "simulation"
    doc["experiment"]["duration"] = 1.0
    doc.pop("replay")
    doc["controller"] = {"model": "open-loop"}
    result = cli("run", _write(tmp_path / "sim.toml", doc), "--out", tmp_path / "s")
    assert result.exit_code == 2 and '[plant] x0: "recording" starts a driven run' in result.output


def test_fit_metrics_and_noise_level_against_their_definitions():
    # MATLAB's compare: fit = 100 (1 - ||y - yhat|| / ||y - mean(y)||)
    t = np.arange(1000) * 1e-3
    recorded = np.sin(2 * np.pi * t)
    recorded[10] = np.nan  # a missing sample is left out
    simulated = np.sin(2 * np.pi * t) + 0.01
    columns = {"x": simulated[:, None], "x_recorded": recorded[:, None]}
    out = fit_metrics(t, columns, start=0.5)
    y = recorded[t >= 0.5]
    nrmse = np.linalg.norm(0.01 * np.ones(y.size)) / np.linalg.norm(y - y.mean())
    assert out["rmse_x"][0] == pytest.approx(0.01)
    assert out["nrmse_x"][0] == pytest.approx(nrmse)
    assert out["fit_x"][0] == pytest.approx(100 * (1 - nrmse))
    # white noise on a smooth signal: its sd from the third differences
    rng = np.random.default_rng(0)
    assert noise_level(1e-3 * np.sin(t) + 2e-6 * rng.standard_normal(t.size)) == pytest.approx(
        2e-6, rel=0.1
    )


def _template(tmp_path):
    """A C2 experiment with a [tune] table, for --write-tune."""
    doc = base_experiment()
    doc["tune"] = {
        "objective": "rms_error",
        "budget": 8,
        "replicates": 1,
        "keys": {"controller.K3": {"low": 5e-12, "high": 1e-10, "scale": "log"}},
    }
    return _write(tmp_path / "c2-tune.toml", doc)


def test_the_fit_recovers_the_hidden_plant_and_feeds_a_robust_tuning(cli, tmp_path, rigs):
    # Done when: c+, c-, a, tau within 0.1 % without noise, 2 % with the paper's noise
    clean = _write(tmp_path / "clean.toml", fit_document(rigs["clean"]))
    result = cli("identify", "plant", clean, "--out", tmp_path / "clean-fit")
    assert result.exit_code == 0, result.output
    frame = pd.read_parquet(tmp_path / "clean-fit" / "parameters.parquet").set_index("key")
    error = np.abs(frame.loc[KEYS, "value"].to_numpy() / TRUTH - 1.0)
    print("no noise, relative errors:", dict(zip(KEYS, error, strict=True)))
    assert error.max() < 1e-3

    noisy = fit_document(rigs["noisy"], held_out=[str(rigs["held"])])
    written = tmp_path / "plant.toml"
    robust = tmp_path / "robust.toml"
    result = cli(
        "identify", "plant", _write(tmp_path / "noisy.toml", noisy), "--out", tmp_path / "fit",
        "--write-toml", written, "--tune", _template(tmp_path), "--write-tune", robust,
        "--box", "grid", "--box-widen", "50", "--bootstrap", "6",
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    print(result.output)
    frame = pd.read_parquet(tmp_path / "fit" / "parameters.parquet").set_index("key")
    value = frame.loc[KEYS, "value"].to_numpy()
    assert np.abs(value / TRUTH - 1.0).max() < 0.02
    assert np.all(np.abs((value - TRUTH) / frame.loc[KEYS, "se"].to_numpy()) < 4.0)
    assert "95% interval" in result.output and "correlation:" in result.output
    assert "held-out" in result.output and "fit at start" in result.output
    # item 3: a bootstrap over recording segments, intervals of its own about the value
    assert "bootstrap step" in result.output and "bootstrap 95%" in result.output
    assert (frame["boot_low"] < frame["value"]).all() and (
        frame["value"] < frame["boot_high"]
    ).all()

    # item 4: stored like any run: one case per recording, the fit metrics, the figure
    folder = tmp_path / "fit"
    cases = pd.read_parquet(folder / "cases.parquet")
    assert cases["role"].tolist() == ["fit", "held-out"]
    assert (cases["fit_x"] > 99.0).all() and (cases["fit_p_load"] > 90.0).all()
    series = pd.read_parquet(folder / "timeseries" / "case-000001.parquet")
    assert {"x", "x_recorded", "p_load", "p_load_recorded"} <= set(series.columns)
    info = json.loads((folder / "identify.json").read_text())
    assert info["converged"] and info["channels"] == ["x", "p_load"]
    assert (folder / "fit.png").stat().st_size > 20_000
    assert cli("runs", tmp_path).exit_code == 0

    # the [plant] table as fitted runs as is
    tables = tomllib.loads(written.read_text())
    assert tables["plant"]["c_pos"] == pytest.approx(HIDDEN_PLANT["plant.c_pos"], rel=0.02)
    doc = base_experiment()
    doc["plant"] = tables["plant"]
    assert (
        cli("run", _write(tmp_path / "with-plant.toml", doc), "--out", tmp_path / "r").exit_code
        == 0
    )

    # item 5: the intervals (x 50) as the box of a robust [tune], a validation of its own
    result = cli("validate", robust)
    assert result.exit_code == 0, result.output
    assert "16 scenario(s)" in result.output and "16 held-out scenario(s)" in result.output
    tuning = tomllib.loads(robust.read_text())
    assert tuning["plant"]["a"] == pytest.approx(frame.loc["plant.a", "value"], rel=1e-5)
    grid = tuning["tune"]["conditions"]["grid"]
    assert sorted(grid) == sorted(KEYS)
    low, high = grid["plant.tau"]
    row = frame.loc["plant.tau"]  # its interval, or the bootstrap's where that is wider
    lowest, highest = min(row["low"], row["boot_low"]), max(row["high"], row["boot_high"])
    assert low == pytest.approx(row["value"] - 50 * (row["value"] - lowest), rel=1e-5)
    assert high == pytest.approx(row["value"] + 50 * (highest - row["value"]), rel=1e-5)
    assert tuning["tune"]["validation"]["random"]["n"] == 16


def test_the_intervals_cover_the_truth_over_noise_seeds(tmp_path, rigs):
    # Done when (the small version of tools/identify_coverage.py's 20 seeds): over 3
    # seeds x 4 keys the 95 % intervals hold the truth (12 expected, 11.4 on average)
    recordings = [rigs["noisy"]] + [
        record_rig(tmp_path / f"s{seed}.parquet", HIDDEN_PLANT, 4.0, seed, PAPER_NOISE)
        for seed in (3, 4)
    ]
    covered, z = 0, []
    for i, recording in enumerate(recordings):
        frame = fit_file(_write(tmp_path / f"f{i}.toml", fit_document(recording))).set_index("key")
        rows = frame.loc[KEYS]
        covered += int(((rows["low"] <= TRUTH) & (TRUTH <= rows["high"])).sum())
        z.extend((rows["value"] - TRUTH) / rows["se"])
    print("covered", covered, "of 12; z", np.round(z, 2))
    assert covered >= 10
    assert np.all(np.abs(z) < 4.0)


def test_a_parameter_the_data_cannot_see_is_held(cli, tmp_path):
    # Done when: leakage on a recording with no pressure build-up (a free mass moved
    # slowly: the load pressure stays near zero) is held, not fitted to noise
    free = {**HIDDEN_PLANT, "plant.k": 0.0, "plant.b": 0.0, "plant.lam": 1.6}
    t = np.arange(3000) * 1e-3
    recording = record_rig(
        tmp_path / "free.parquet",
        free,
        seed=5,
        sensors=PAPER_NOISE,
        command=0.03 * np.sin(2 * np.pi * 0.5 * t),
    )
    keys = {
        "plant.c_pos": FIT_BOUNDS["plant.c_pos"],
        "plant.c_neg": FIT_BOUNDS["plant.c_neg"],
        "plant.lam": {"low": 0.1, "high": 10.0, "scale": "log"},
    }
    doc = fit_document(recording, keys)
    doc["plant"] = {"k": 0.0, "b": 0.0, "a": 1.38e10, "tau": 3.6e-3}
    result = cli("identify", "plant", _write(tmp_path / "free.toml", doc), "--out", tmp_path / "f")
    assert result.exit_code == 0, result.output
    frame = pd.read_parquet(tmp_path / "f" / "parameters.parquet").set_index("key")
    assert frame.loc["plant.lam", "status"] == "held"
    assert frame.loc["plant.lam", "value"] == 1.0, "held at its start, the preset's"
    assert "held: the data do not see it" in result.output
    assert frame.loc["plant.c_pos", "value"] == pytest.approx(7.2e9, rel=0.02)
    # a fit of nothing the data see is refused, naming the file and the command's column
    doc["identify"]["keys"] = {"plant.lam": keys["plant.lam"]}
    result = cli("identify", "plant", _write(tmp_path / "lam.toml", doc), "--out", tmp_path / "g")
    assert result.exit_code == 2
    assert "column 'u' ([replay] u): the recording does not excite plant.lam" in result.output
    assert not (tmp_path / "g").exists()


def _bad(cli, tmp_path, doc, name="bad.toml"):
    result = cli("identify", "plant", _write(tmp_path / name, doc), "--out", tmp_path / "out")
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert not (tmp_path / "out").exists()
    return lines[0]


@pytest.mark.parametrize(
    "change, expected",
    [
        (lambda d: d["replay"].pop("u"), "[replay] u: missing"),
        (lambda d: d["replay"].update(u={"column": "valve"}), "no column 'valve'"),
        (
            lambda d: d["replay"].update(u={"column": "u", "scale": 1000.0}),
            "column 'u' ([replay] u): the command peaks at",
        ),
        (lambda d: d["experiment"].update(duration=0.02), "too short a recording"),
        (lambda d: d["identify"].update(channels=["p1"]), "p1 is not recorded"),
        (lambda d: d["identify"].update(start=30.0), "[identify] start = 30 s"),
        (
            lambda d: d["identify"]["keys"].update({"plant.x0": {"low": 0.0, "high": 1.0}}),
            'keys."plant.x0": not a number setting',
        ),
        (
            lambda d: d["identify"]["keys"].update({"plant.a": {"low": 2e10, "high": 1e10}}),
            'keys."plant.a": low must be below high',
        ),
        (
            lambda d: d["identify"]["keys"].update({"controller.K3": {"low": 0.0, "high": 1.0}}),
            "fit plant or friction keys",
        ),
        (lambda d: d["identify"].update(keys={}), "[identify] keys: none to fit"),
        (lambda d: d["experiment"].update(source="simulation"), "identify plant fits a recording"),
    ],
)
def test_bad_input_is_one_line_naming_the_file_and_column(cli, tmp_path, rigs, change, expected):
    doc = fit_document(rigs["noisy"])
    change(doc)
    assert expected in _bad(cli, tmp_path, doc)


def test_a_reversed_or_silent_command_is_refused(cli, tmp_path, rigs):
    # item 6: a command of the wrong sign: the plant driven by -u fits better
    doc = fit_document(rigs["noisy"])
    doc["replay"]["u"] = {"column": "u", "scale": -1.0}
    line = _bad(cli, tmp_path, doc)
    assert "column 'u' ([replay] u): the command's sign looks reversed" in line
    assert "negate its [replay] u scale" in line
    silent = tmp_path / "silent.parquet"
    frame = pd.read_parquet(rigs["noisy"])
    frame["u"] = 0.0
    frame.to_parquet(silent)
    line = _bad(cli, tmp_path, fit_document(silent), "silent.toml")
    assert "the command is zero throughout" in line


def test_a_template_without_a_tune_table_is_refused_before_the_fit(cli, tmp_path, rigs):
    template = _write(tmp_path / "plain.toml", base_experiment())
    result = cli(
        "identify", "plant", _write(tmp_path / "f.toml", fit_document(rigs["noisy"])),
        "--out", tmp_path / "out", "--tune", template, "--write-tune", tmp_path / "r.toml",
    )  # fmt: skip
    assert result.exit_code == 2
    assert result.output.strip().splitlines() == [
        f"error: --tune {template}: no [tune] table; give the experiment whose gains to tune, "
        "with its [tune] keys (README, 'Tuning gains')"
    ]
    assert not (tmp_path / "out").exists() and not (tmp_path / "r.toml").exists()


def test_a_fit_that_does_not_converge_says_so_with_its_last_figures(cli, tmp_path, rigs):
    # (two recordings fitted jointly: one residual vector over both)
    doc = fit_document(rigs["noisy"], iterations=2, recordings=[str(rigs["held"])])
    written = tmp_path / "plant.toml"
    result = cli(
        "identify", "plant", _write(tmp_path / "short.toml", doc), "--out", tmp_path / "s",
        "--write-toml", written,
    )  # fmt: skip
    assert result.exit_code == 1, result.output
    assert "WARNING: the fit did not converge" in result.output
    assert "its last figures: weighted cost" in result.output and "plant.c_pos = " in result.output
    assert "nothing written for --write-toml" in result.output
    assert not written.exists(), "no table from a fit that did not converge"
    info = json.loads((tmp_path / "s" / "identify.json").read_text())
    assert info["converged"] is False
    assert [r["role"] for r in info["recordings"]] == ["fit", "fit"]
    assert "over 16000 samples" in result.output  # 2 recordings x 2 channels x 4000


def test_cmaes_generations_run_as_batches_on_two_processes(cli, tmp_path, rigs):
    # the batched search: each CMA-ES generation one set of batches, split over --jobs 2,
    # its costs from the cases' rows (no time series)
    doc = fit_document(rigs["noisy"], method="cmaes", budget=16, population=8)
    result = cli(
        "identify", "plant", _write(tmp_path / "cma.toml", doc), "--out", tmp_path / "c",
        "--jobs", "2",
    )  # fmt: skip
    assert "cmaes generation   1" in result.output, result.output
    search = pd.read_parquet(tmp_path / "c" / "search.parquet")
    assert len(search) == 17, "two generations of 8, and the start"
    start = search[search["generation"] == 0].iloc[-1]  # the start runs beside the first 8
    assert search["cost"].min() < start["cost"]
    stages = json.loads((tmp_path / "c" / "identify.json").read_text())["stages"]
    assert [s["name"] for s in stages] == ["cmaes"]
    # two generations do not converge: said, exit 1
    assert result.exit_code == 1 and "did not converge" in result.output


def test_the_shipped_example_validates_as_an_identification(cli):
    result = cli("validate", REPO / "experiments/identify/rig-plant.toml")
    assert result.exit_code == 0, result.output
    assert "valid identification, 6 key(s) on x, p_load of 2 recording(s), 1 held out" in (
        result.output
    )
    assert REPLAY_COLUMNS["u"] == {"column": "u"}


def test_the_jacobian_covariance_against_a_monte_carlo_of_linear_fits():
    # independent: the spread of least-squares estimates over many noise draws of a linear
    # model must be the standard errors from_jacobian gives from one draw
    from ehcli.identify.uncertainty import from_jacobian

    rng = np.random.default_rng(1)
    design = rng.standard_normal((200, 3))
    truth = np.array([0.2, 0.5, 0.7])
    estimates, errors = [], []
    for _ in range(400):
        y = design @ truth + 0.1 * rng.standard_normal(200)
        z = np.linalg.lstsq(design, y, rcond=None)[0]
        estimates.append(z)
        errors.append(from_jacobian(["a", "b", "c"], design, design @ z - y).se)
    np.testing.assert_allclose(np.std(estimates, axis=0), np.mean(errors, axis=0), rtol=0.1)
    # keys that only trade off (two equal columns): huge standard errors, not an error
    twin = np.column_stack([design[:, 0], design[:, 0], design[:, 1]])
    se = from_jacobian(["a", "b", "c"], twin, rng.standard_normal(200)).se
    assert se[0] > 1e3 and se[1] > 1e3 and se[2] < 1.0


def test_the_box_is_the_widened_intervals_within_the_keys_bounds():
    from ehcli.identify.box import box_of
    from ehcli.tune.spec import KeyRange

    frame = pd.DataFrame(
        [
            {"key": "plant.lam", "value": 1.0, "low": 0.9, "high": 1.2, "status": "fitted"},
            {"key": "plant.a", "value": 2.0, "low": 1.9, "high": 2.1, "status": "fitted"},
            {"key": "plant.tau", "value": 3.0, "low": np.nan, "high": np.nan, "status": "held"},
        ]
    )
    bounds = {
        "plant.lam": KeyRange(low=0.5, high=10.0),
        "plant.a": KeyRange(low=1.0, high=3.0),
    }
    box = box_of(frame, bounds, widen=10.0)
    assert sorted(box) == ["plant.a", "plant.lam"], "a held key has no interval to make a box of"
    # lam: 1 - 10 x 0.1 = 0 below its bound 0.5, 1 + 10 x 0.2 = 3 inside; a: 1 .. 3, clipped
    np.testing.assert_allclose(box["plant.lam"], (0.5, 3.0))
    np.testing.assert_allclose(box["plant.a"], (1.0, 3.0))
