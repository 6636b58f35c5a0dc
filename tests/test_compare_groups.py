"""`ehcli compare --group-by`: replicates as mean, sd and n per group (issue 27 item 3),
checked against pandas' groupby on cases.parquet read directly."""

import csv
import io
import json
import statistics

import numpy as np
import pandas as pd
import pytest

from tests.conftest import base_experiment


@pytest.fixture(scope="module")
def replicated(tmp_path_factory):
    """A K3 x plant.a grid, 3 noise replicates of each point (12 cases of 0.4 s)."""
    import tomli_w
    from click.testing import CliRunner

    from ehcli.cli import main

    folder = tmp_path_factory.mktemp("groups")
    doc = base_experiment(
        experiment={"duration": 0.4},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        sweep={
            "grid": {"controller.K3": [1e-11, 2e-11], "plant.a": [1.4e10, 1.5e10]},
            "repeat": 3,
        },
    )
    path = folder / "rep.toml"
    path.write_text(tomli_w.dumps(doc))
    result = CliRunner().invoke(main, ["run", str(path), "--out", str(folder / "rep")])
    assert result.exit_code == 0, result.output
    return folder / "rep"


def _json(cli, *args):
    result = cli("compare", *map(str, args), "--format", "json")
    assert result.exit_code == 0, result.stderr
    return json.loads(result.output)


METRICS = ["rms_error", "phase_lag_deg", "u_rms"]


def test_group_by_alone_groups_the_replicates_as_pandas_groupby_does(replicated, cli):
    document = _json(cli, replicated, "--group-by", "--metrics", ",".join(METRICS))
    assert document["group_by"] == ["run", "controller.K3", "plant.a"]
    cases = pd.read_parquet(replicated / "cases.parquet")
    expected = (
        cases.groupby(["controller.K3", "plant.a"], sort=False)[METRICS]
        .agg(["mean", "std", "count"])
        .reset_index()
    )
    rows = document["rows"]
    assert len(rows) == len(expected) == 4
    for row, (_, want) in zip(rows, expected.iterrows(), strict=True):
        assert row["run"] == "rep" and row["cases"] == 3
        assert (row["controller.K3"], row["plant.a"]) == (
            want["controller.K3"].item(),
            want["plant.a"].item(),
        )
        for m in METRICS:
            assert row[f"{m}_mean"] == pytest.approx(want[(m, "mean")], rel=1e-12)
            assert row[f"{m}_sd"] == pytest.approx(want[(m, "std")], rel=1e-12)
            assert row[f"{m}_n"] == want[(m, "count")] == 3
    # and by hand, for one group: the sample standard deviation (n - 1)
    first = cases[(cases["controller.K3"] == 1e-11) & (cases["plant.a"] == 1.4e10)]["rms_error"]
    assert rows[0]["rms_error_sd"] == pytest.approx(statistics.stdev(first), rel=1e-12)
    assert document["units"]["rms_error_mean"] == "N" and document["units"]["rms_error_sd"] == "N"
    assert document["units"]["rms_error_n"] == "" and document["units"]["plant.a"] == "Pa/m"


def test_group_by_keys_sort_limit_and_every_format(replicated, cli):
    document = _json(cli, replicated, "--group-by=controller.K3", "--sort", "-rms_error")
    cases = pd.read_parquet(replicated / "cases.parquet")
    expected = cases.groupby("controller.K3")["rms_error"].agg(["mean", "std", "count"])
    expected = expected.sort_values("mean", ascending=False)
    assert [r["controller.K3"] for r in document["rows"]] == list(expected.index)
    assert [r["rms_error_mean"] for r in document["rows"]] == pytest.approx(list(expected["mean"]))
    assert [r["cases"] for r in document["rows"]] == [6, 6]
    # csv: the same columns, the units in the first line
    text = cli("compare", replicated, "--group-by=controller.K3", "--format", "csv").output
    first, body = text.split("\n", 1)
    assert "rms_error_mean=N" in first and "rms_error_sd=N" in first
    rows = list(csv.DictReader(io.StringIO(body)))
    assert float(rows[0]["rms_error_sd"]) == pytest.approx(expected.sort_index()["std"].iloc[0])
    # table and markdown: one "mean ± sd" cell per metric, the group's case count
    table = cli("compare", replicated, "--group-by", "--metrics", "rms_error").output
    header, *lines = table.splitlines()
    assert "rms_error (mean ± sd) [N]" in header and "cases" in header and len(lines) == 4
    mean, sd = (
        cases.groupby(["controller.K3", "plant.a"], sort=False)["rms_error"]
        .agg(["mean", "std"])
        .iloc[0]
    )
    assert f"{mean:.6g} ± {sd:.4g}" in lines[0]
    markdown = cli("compare", replicated, "--group-by", "--format", "markdown", "--limit", "1")
    assert markdown.output.count("\n") == 3 and " ± " in markdown.output
    assert "nan" not in table.lower() + markdown.output.lower()


def test_group_by_with_a_baseline_groups_the_paired_ratios(replicated, cli, tmp_path):
    # replicate r of every point against replicate r of the baseline (the same noise)
    base = base_experiment(
        experiment={"duration": 0.4},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        sweep={"repeat": 3},
    )
    import tomli_w

    (tmp_path / "base.toml").write_text(tomli_w.dumps(base))
    assert cli("run", tmp_path / "base.toml", "--out", tmp_path / "base").exit_code == 0
    document = _json(
        cli, replicated, "--baseline", tmp_path / "base", "--group-by", "--metrics", "rms_error"
    )
    cases = pd.read_parquet(replicated / "cases.parquet")
    base_cases = pd.read_parquet(tmp_path / "base" / "cases.parquet").set_index("sweep.replicate")
    cases["ratio"] = cases["rms_error"] / cases["sweep.replicate"].map(base_cases["rms_error"])
    expected = cases.groupby(["controller.K3", "plant.a"], sort=False)["ratio"].agg(["mean", "std"])
    got = [[r["rms_error_ratio_mean"], r["rms_error_ratio_sd"]] for r in document["rows"]]
    np.testing.assert_allclose(got, expected.to_numpy(), rtol=1e-12)
    assert document["units"]["rms_error_diff_mean"] == "N"


def test_group_by_refuses_an_unknown_key_with_a_suggestion(replicated, cli):
    result = cli("compare", replicated, "--group-by=controller.K33")
    assert result.exit_code == 2
    assert "--group-by: unknown key 'controller.K33' (did you mean controller.K3?)" in result.stderr
    # a run folder after --group-by is taken for its value: said so
    result = cli("compare", "--group-by", replicated)
    assert result.exit_code == 2 and "took the run for its keys" in result.stderr
    result = cli("compare", replicated, "--group-by", "--params", "plant.a")
    assert result.exit_code == 2 and "--params and --group-by" in result.stderr


def test_a_group_with_missing_values_counts_them_out(write_experiment, cli, tmp_path, monkeypatch):
    # a case with no value (a failed case's NaN metrics) is left out of its group's
    # mean and sd, and its n says so
    from ehcli.run import batch

    real = batch.simulate_batch

    def third_fails(cases, *args, **kwargs):
        if any(c.index == 2 for c in cases):
            raise RuntimeError("a plugin raised")
        return real(cases, *args, **kwargs)

    monkeypatch.setattr(batch, "simulate_batch", third_fails)
    doc = base_experiment(experiment={"duration": 0.3}, sweep={"repeat": 4, "batch_size": 1})
    assert cli("run", write_experiment(doc), "--out", tmp_path / "r").exit_code == 1
    document = _json(cli, tmp_path / "r", "--group-by", "--metrics", "rms_error")
    (row,) = document["rows"]
    cases = pd.read_parquet(tmp_path / "r" / "cases.parquet")
    assert row["cases"] == 4 and row["rms_error_n"] == 3
    assert row["rms_error_mean"] == pytest.approx(np.nanmean(cases["rms_error"]), rel=1e-12)
    table = cli("compare", tmp_path / "r", "--group-by", "--metrics", "rms_error").output
    assert "(n=3)" in table
