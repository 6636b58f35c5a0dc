"""`ehcli tune`: CMA-ES against a grid whose optimum is known, resume, penalties, bad tables."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w

from tests.conftest import base_experiment
from tests.test_cli_errors import assert_clean_refusal

#: Two keys of C2 without friction: a smooth objective with its optimum in the box.
KEYS = {
    "controller.K3": {"low": 5e-12, "high": 4.5e-11, "scale": "log"},
    "controller.rho_K": {"low": 1e-8, "high": 4e-7, "scale": "log"},
}
GRID = {
    "controller.K3": np.geomspace(5e-12, 4.5e-11, 12).tolist(),
    "controller.rho_K": np.geomspace(1e-8, 4e-7, 12).tolist(),
}


def tune_doc(noise=True, **tune):
    sensors = {"position_noise": 1e-6, "pressure_noise": 2e4} if noise else {}
    doc = base_experiment(experiment={"duration": 1.5}, sensors=sensors)
    doc["metrics"] = {"start": 0.5}
    doc["tune"] = {"keys": KEYS, "replicates": 2, "budget": 48, "population": 8, "seed": 2, **tune}
    return doc


def test_tuned_objective_is_within_5_percent_of_a_fine_grid_with_fewer_evaluations(
    write_experiment, cli, tmp_path
):
    """Independent check: a 12 x 12 log grid over the same keys, run by `ehcli run`."""
    path = write_experiment(tune_doc(noise=False, budget=64, replicates=1))
    result = cli("tune", path)
    assert result.exit_code == 0, result.output
    assert sum(line.startswith("generation ") for line in result.output.splitlines()) == 8
    folder = tmp_path / "results" / "t-tune"
    trials = pd.read_parquet(folder / "trials.parquet")
    assert len(trials) == 65 and trials["status"].eq("ok").all()  # 64 and the file's values
    best = trials["objective"].min()

    grid_doc = tune_doc(noise=False)
    del grid_doc["tune"]
    grid_doc["sweep"] = {"grid": GRID}
    grid_path = write_experiment(grid_doc, "grid.toml")
    assert cli("run", grid_path, "--out", "results/grid").exit_code == 0
    cases = pd.read_parquet(tmp_path / "results" / "grid" / "cases.parquet")
    grid_best = cases["rms_error"].min()
    print(f"tuned {best:.4f} N in {len(trials)} evaluations; grid {grid_best:.4f} N in 144")
    assert best <= 1.05 * grid_best
    assert len(trials) < 144

    assert (folder / "convergence.png").stat().st_size > 10_000
    assert "[tune]" not in (folder / "best.toml").read_text()


def test_best_toml_reproduces_the_tuned_objective_with_its_noise(write_experiment, cli, tmp_path):
    """Replicate r of every candidate has case r's sensor noise (common random numbers):
    best.toml with sweep.repeat = replicates gives the tuned objective to rounding."""
    assert cli("tune", write_experiment(tune_doc(budget=16))).exit_code == 0
    folder = tmp_path / "results" / "t-tune"
    trials = pd.read_parquet(folder / "trials.parquet")
    best_row = trials.loc[trials["objective"].idxmin()]
    run = cli("run", folder / "best.toml", "--set", "sweep.repeat=2", "--out", "results/best")
    assert run.exit_code == 0, run.output
    rerun = pd.read_parquet(tmp_path / "results" / "best" / "cases.parquet")
    assert rerun["rms_error"].mean() == pytest.approx(best_row["objective"], rel=1e-12)
    assert rerun["rms_error"].std() == pytest.approx(best_row["s0.rms_error_sd"], rel=1e-9)


def interrupt_generation(monkeypatch, n: int):
    """Make the n-th generation of the next tuning raise KeyboardInterrupt (Ctrl-C).

    Returns a function that puts the real generation back, for the resume.
    """
    from ehcli.tune import search

    real, calls = search._generation, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == n:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(search, "_generation", interrupted)
    return lambda: monkeypatch.setattr(search, "_generation", real)


def test_resume_equals_an_uninterrupted_tuning(write_experiment, cli, tmp_path, monkeypatch):
    """Ctrl-C after two generations, then --resume: the same trials and best.toml."""
    path = write_experiment(tune_doc(budget=32))
    assert cli("tune", path, "--out", "results/whole").exit_code == 0

    restore = interrupt_generation(monkeypatch, 3)
    first = cli("tune", path, "--out", "results/resumed")
    assert first.exit_code == 130
    assert not (tmp_path / "results" / "resumed").exists()
    staged = pd.read_parquet(tmp_path / "results" / ".resumed.partial" / "trials.parquet")
    assert staged["generation"].nunique() == 2
    restore()
    second = cli("tune", path, "--out", "results/resumed", "--resume")
    assert second.exit_code == 0, second.output
    assert "resumed: 2 generation(s)" in second.output
    whole = pd.read_parquet(tmp_path / "results" / "whole" / "trials.parquet")
    resumed = pd.read_parquet(tmp_path / "results" / "resumed" / "trials.parquet")
    pd.testing.assert_frame_equal(whole, resumed)
    assert (tmp_path / "results" / "whole" / "best.toml").read_text() == (
        tmp_path / "results" / "resumed" / "best.toml"
    ).read_text()


def test_diverging_candidates_are_penalized_not_fatal(write_experiment, cli, tmp_path):
    """A valve lag down to 10 us under one 1 ms RK4 step: those cases blow up (as in
    test_isolation); the tuning goes on and settles among the stable ones."""
    keys = {"plant.tau": {"low": 1e-5, "high": 3e-3, "scale": "log", "start": 1e-4}}
    doc = tune_doc(keys=keys, budget=24, population=6, sigma0=0.3, penalty=1e4)
    doc["experiment"]["substeps"] = 1
    path = write_experiment(doc)
    result = cli("tune", path)
    assert result.exit_code == 0, result.output
    trials = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    bad = trials[trials["status"] != "ok"]
    assert len(bad) > 0, "the range holds unstable gains"
    assert (bad["fitness"] == 1e4).all() and bad["objective"].isna().all()
    assert "penalized" in result.output
    assert (trials["status"] == "ok").sum() > 0


def test_a_tuning_where_every_candidate_diverges_exits_2_and_leaves_nothing(
    write_experiment, cli, tmp_path
):
    keys = {"plant.tau": {"low": 1e-5, "high": 2e-5, "scale": "log"}}
    doc = tune_doc(keys=keys, budget=8, population=4)
    doc["experiment"]["substeps"] = 1
    result = cli("tune", write_experiment(doc))
    assert result.exit_code == 2
    assert "every candidate diverged, ran away or failed (first: diverged at t=" in result.stderr
    assert list((tmp_path / "results").iterdir()) == []


def test_scenarios_mean_worst_and_cvar_over_scenarios_times_replicates(
    write_experiment, cli, tmp_path
):
    """The objective aggregates every scenario x replicate value. With two replicates the
    pair is recovered exactly from its mean and sample sd (mean +- sd / sqrt 2): the mean
    of all four, the largest, and (cvar, alpha 0.5) the mean of the largest two."""
    scenarios = [{"name": "stiff"}, {"name": "soft", "plant.c_neg": 6e9}]
    for aggregate in ("mean", "worst", "cvar"):
        path = write_experiment(
            tune_doc(
                scenarios=scenarios,
                aggregate=aggregate,
                alpha=0.5,
                budget=8,
                population=4,
                name=aggregate,
            )
        )
        assert cli("tune", path).exit_code == 0
        trials = pd.read_parquet(tmp_path / "results" / aggregate / "trials.parquet")
        means = trials[["stiff.rms_error", "soft.rms_error"]].to_numpy()
        half = trials[["stiff.rms_error_sd", "soft.rms_error_sd"]].to_numpy() / np.sqrt(2)
        values = np.sort(np.concatenate([means - half, means + half], axis=1), axis=1)
        expected = {
            "mean": values.mean(axis=1),
            "worst": values[:, -1],
            "cvar": values[:, -2:].mean(axis=1),
        }[aggregate]
        np.testing.assert_allclose(trials["objective"], expected, rtol=1e-9)
        assert (values[:, -1] > means.max(axis=1)).all()  # noise: the worst replicate is worse


def test_a_tune_file_may_name_its_experiment_and_apply_writes_back(write_experiment, cli, tmp_path):
    doc = tune_doc(budget=8, population=4)
    tune = doc.pop("tune")
    experiment = write_experiment(doc, "exp.toml")
    text = "# my comment\n" + experiment.read_text()
    experiment.write_text(text)
    tune_file = tmp_path / "tune.toml"
    tune_file.write_text(tomli_w.dumps({"tune": {**tune, "experiment": "exp.toml"}}))
    result = cli("tune", tune_file, "--apply")
    assert result.exit_code == 0, result.output
    best = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    best = best.loc[best["objective"].idxmin()]
    applied = experiment.read_text()
    assert applied.startswith("# my comment")
    import tomllib

    controller = tomllib.loads(applied)["controller"]
    assert controller["K3"] == best["controller.K3"]
    assert controller["rho_K"] == best["controller.rho_K"]


@pytest.mark.parametrize(
    ("change", "fragments"),
    [
        ({"keys": {}}, ["[tune] keys", "at least 1"]),
        (
            {"keys": {"controller.nope": {"low": 1.0, "high": 2.0}}},
            ["controller.nope", "unknown key"],
        ),
        ({"keys": {"controller.K3": {"low": 2e-11, "high": 1e-11}}}, ["low must be below high"]),
        (
            {"keys": {"controller.K3": {"low": 0.0, "high": 1e-11, "scale": "log"}}},
            ["needs low > 0"],
        ),
        ({"keys": {"controller.K3": {"low": "a", "high": 1e-11}}}, ["must be a number"]),
        (
            {"keys": {"controller.friction_feedforward": {"low": 0.0, "high": 1.0}}},
            ["friction_feedforward", "true or false"],  # strict values: a bool is no number
        ),
        ({"keys": {"experiment.duration": {"low": 1.0, "high": 2.0}}}, ["cannot be tuned"]),
        ({"objective": "speed"}, ["[tune] objective", "unknown metric"]),
        ({"budget": 10.0}, ["[tune] budget"]),
        ({"colour": "red"}, ["[tune] colour", "unknown key"]),
        ({"scenarios": [{"friction.model": "nope"}]}, ["friction", "nope"]),
        ({"scenarios": [{"model": "x"}]}, ["must be dotted"]),
        ({"aggregate": "median"}, ["[tune] aggregate", "'cvar'"]),
        ({"alpha": 0.0}, ["[tune] alpha", "greater than 0"]),
        ({"conditions": {}}, ["[tune] conditions", "give a grid, zip or random"]),
        (
            {"conditions": {"grid": {"experiment.duration": [1.0, 2.0]}}},
            ["[experiment] cannot vary between scenarios"],
        ),
        (
            {"conditions": {"zip": {"reference.frequency": [1.0, 2.0], "plant.c_neg": [6e9]}}},
            ["[tune] conditions", "equally long"],
        ),
        (
            {"conditions": {"grid": {"controller.K33": [1.0]}}},
            ["[tune] scenario 'c0'", "K33", "unknown key"],
        ),
        ({"validation": {"colour": 1}}, ["[tune] validation.colour", "allowed: scenarios, grid"]),
        (
            {"validation": {"grid": {"reference.kind": ["nope"]}}},
            ["[tune.validation] scenario 'v0'", "[reference] kind"],
        ),
        ({"validation": {"replicates": 0}}, ["[tune] validation.replicates"]),
        ({"patience": 0}, ["[tune] patience"]),
        (
            {"conditions": {"grid": {"controller.K3": [1e-11, 2e-11]}}},
            ["scenario 'c0' sets the tuned key \"controller.K3\""],
        ),
        (
            {"validation": {"scenarios": [{"name": "v", "controller.rho_K": 1e-7}]}},
            ["scenario 'v' sets the tuned key"],
        ),
    ],
)
def test_bad_tune_tables_exit_2_with_one_line_and_write_nothing(
    write_experiment, cli, tmp_path, change, fragments
):
    doc = tune_doc()
    doc["tune"].update(change)
    result = cli("tune", write_experiment(doc))
    assert_clean_refusal(result, tmp_path, "exp.toml", *fragments)


def test_empty_or_missing_tune_table(write_experiment, cli, tmp_path):
    doc = tune_doc()
    doc["tune"] = {}
    assert_clean_refusal(cli("tune", write_experiment(doc)), tmp_path, "[tune] keys", "missing")
    del doc["tune"]
    assert_clean_refusal(cli("tune", write_experiment(doc)), tmp_path, "no [tune] table")


def write_tune_file(write_experiment, tmp_path) -> tuple[Path, dict]:
    """exp.toml (tune_doc's experiment) and tune.toml holding only its [tune]; both tables."""
    doc = tune_doc()
    tune = doc.pop("tune")
    write_experiment(doc, "exp.toml")
    tune_file = tmp_path / "tune.toml"
    tune_file.write_text(tomli_w.dumps({"tune": {**tune, "experiment": "exp.toml"}}))
    return tune_file, tune


def test_validate_checks_a_tune_file_and_its_experiment(write_experiment, cli, tmp_path):
    # a file holding only [tune] is checked as a tuning, without running it
    tune_file, tune = write_tune_file(write_experiment, tmp_path)
    result = cli("validate", tune_file)
    assert result.exit_code == 0, result.output
    assert re.search(r"valid tuning of \S*exp\.toml, 2 key\(s\), 1 scenario\(s\)", result.output)
    assert not (tmp_path / "results").exists()
    bad = {
        "tune": {
            **tune,
            "experiment": "exp.toml",
            "keys": {"controller.nope": tune["keys"]["controller.K3"]},
        }
    }
    tune_file.write_text(tomli_w.dumps(bad))
    assert_clean_refusal(cli("validate", tune_file), tmp_path, "controller.nope", "unknown key")
    # an experiment it cannot find: the tune file and its key named
    tune_file.write_text(tomli_w.dumps({"tune": {**tune, "experiment": "gone.toml"}}))
    assert_clean_refusal(
        cli("validate", tune_file), tmp_path, "tune.toml: [tune] experiment: 'gone.toml'"
    )


def test_validate_checks_the_tune_table_of_an_experiment(write_experiment, cli, tmp_path):
    # an experiment file with its own [tune]: both checked, both said; a bad [tune] exit 2
    result = cli("validate", write_experiment(tune_doc()))
    assert result.exit_code == 0, result.output
    assert re.search(r"exp\.toml: valid, 1 case\(s\)\n.*exp\.toml: valid tuning of ", result.output)
    doc = tune_doc()
    doc["tune"] = {}
    refused = cli("validate", write_experiment(doc))
    assert_clean_refusal(refused, tmp_path, "[tune] keys", "missing")
    assert ": valid" not in refused.output  # nothing said valid before the error


def test_set_takes_a_quoted_dotted_key(write_experiment, cli, tmp_path):
    # --set tune.keys."controller.Ka_pos0"={...}: the quoted part is one key, as in TOML
    path, _ = write_tune_file(write_experiment, tmp_path)
    added = 'tune.keys."controller.Ka_pos0"={low=1e-4, high=1e-3, scale="log"}'
    result = cli("validate", path, "--set", added)
    assert result.exit_code == 0, result.output
    assert "3 key(s)" in result.output
    broken = 'tune.keys."controller.Ka_pos0={low=1e-4, high=1e-3}'
    assert_clean_refusal(cli("validate", path, "--set", broken), tmp_path, "not a dotted key")


def test_nominal_weight_adds_the_file_as_it_is_to_the_objective(write_experiment, cli, tmp_path):
    """w x the nominal scenario's mean + (1 - w) x the aggregate of the others (cvar of the
    largest two of four values here, recovered from mean and sd as above)."""
    scenarios = [{"name": "stiff", "plant.c_neg": 7e9}, {"name": "soft", "plant.c_neg": 6e9}]
    doc = tune_doc(
        scenarios=scenarios, aggregate="cvar", alpha=0.5, nominal_weight=0.3, budget=8,
        population=4,
    )  # fmt: skip
    result = cli("tune", write_experiment(doc))
    assert result.exit_code == 0, result.output
    assert "scenario nominal:" in result.output
    trials = pd.read_parquet(tmp_path / "results" / "t-tune" / "trials.parquet")
    means = trials[["stiff.rms_error", "soft.rms_error"]].to_numpy()
    half = trials[["stiff.rms_error_sd", "soft.rms_error_sd"]].to_numpy() / np.sqrt(2)
    values = np.sort(np.concatenate([means - half, means + half], axis=1), axis=1)
    expected = 0.3 * trials["nominal.rms_error"] + 0.7 * values[:, -2:].mean(axis=1)
    np.testing.assert_allclose(trials["objective"], expected, rtol=1e-9)
    alone = tune_doc(nominal_weight=0.5)
    refused = cli("tune", write_experiment(alone, "alone.toml"))
    assert refused.exit_code == 2 and "already the only scenario" in refused.stderr
