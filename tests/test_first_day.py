"""The stumbles of a first day (issue 27 item 7): typos get a "did you mean", a bad
--set value is blamed on the --set, a word TOML reads as a boolean gets a quoting hint."""

import os
import re

import pytest

from ehcli.errors import did_you_mean
from tests.conftest import base_experiment
from tests.test_cli_errors import assert_clean_refusal


@pytest.mark.parametrize(
    "word, choices, meant",
    [
        ("K33", ["K3", "rho_K", "Ka_pos0"], "K3"),
        ("k3", ["K3", "k4"], "K3"),  # the same name in another case first
        ("karnop", ["coulomb", "karnopp-stribeck", "lugre"], "karnopp-stribeck"),
        ("lugr", ["coulomb", "karnopp-stribeck", "lugre"], "lugre"),
        ("controler", ["experiment", "controller", "plant"], "controller"),
        ("duraton", ["name", "duration", "seed"], "duration"),
    ],
)
def test_did_you_mean_finds_the_intended_name(word, choices, meant):
    assert did_you_mean(word, choices) == f" (did you mean {meant}?)"


def test_did_you_mean_stays_quiet_when_nothing_is_close():
    assert did_you_mean("zzz", ["K3", "rho_K"]) == ""
    assert did_you_mean("K3", ["K3"]) == "", "not the word itself"


@pytest.mark.parametrize(
    "tables, fragments",
    [
        ({"controller": {"K33": 1e-11}}, ["[controller] K33: unknown key (did you mean K3?)"]),
        ({"plant": {"c_ng": 6e9}}, ["[plant] c_ng: unknown key (did you mean c_neg?)"]),
        ({"friction": {"model": "karnop"}}, ["unknown friction 'karnop'", "karnopp-stribeck?)"]),
        ({"controller": {"model": "alleyne-c"}}, ["unknown controller 'alleyne-c' (did you mean"]),
        (
            {"experiment": {"duraton": 2.0}},
            ["[experiment] duraton: unknown key (did you mean duration?)"],
        ),
    ],
)
def test_a_typo_in_the_file_gets_a_suggestion(write_experiment, cli, tmp_path, tables, fragments):
    doc = base_experiment(**tables)
    path = write_experiment(doc)
    result = cli("validate", path)
    assert result.exit_code == 2
    line = result.stderr.strip()
    assert line.startswith(f"error: {path}: "), line  # the file's own value: the file
    for fragment in fragments:
        assert fragment in line, line


def test_an_unknown_table_gets_a_suggestion(write_experiment, cli):
    doc = base_experiment()
    doc["controler"] = {"K3": 1e-11}
    result = cli("validate", write_experiment(doc))
    assert "unknown table [controler] (did you mean controller?)" in result.stderr


@pytest.mark.parametrize(
    "override, expected",
    [
        # issue 27: --set controller.K3=-1 was blamed on the file
        (
            "controller.K3=-1",
            "error: --set controller.K3=-1: [controller] K3: must be greater than 0",
        ),
        (
            "controller.K33=1e-11",
            "error: --set controller.K33=1e-11: [controller] K33: unknown key (did you mean K3?)",
        ),
        (
            "controler.K3=1e-11",
            "error: --set controler.K3=1e-11: unknown table [controler] (did you mean controller?)",
        ),
        (
            "friction.model=karnop",
            "error: --set friction.model=karnop: [friction] model: unknown friction",
        ),
        (
            "controller.velocity_cutoff=900",
            "error: --set controller.velocity_cutoff=900: [controller] velocity_cutoff: must",
        ),
    ],
)
def test_a_bad_set_value_names_the_set(write_experiment, cli, tmp_path, override, expected):
    path = write_experiment(base_experiment())
    result = cli("run", path, "--set", override)
    assert_clean_refusal(result, tmp_path)
    assert result.stderr.startswith(expected), result.stderr
    assert str(path) not in result.stderr, "the file is not to blame"


def test_an_unquoted_word_read_as_a_boolean_gets_a_quoting_hint(write_experiment, cli, tmp_path):
    path = write_experiment(base_experiment())
    result = cli("validate", path, "--set", "controller.velocity=true")
    assert result.exit_code == 2
    assert (
        "true was read as a TOML boolean: to give the string, quote it: "
        "--set 'controller.velocity=\"true\"'" in result.stderr
    ), result.stderr
    # the hint works as given
    assert cli("validate", path, "--set", 'controller.velocity="true"').exit_code == 0
    # a name where a string is expected
    result = cli("validate", path, "--set", "experiment.name=2")
    assert "quote it: --set 'experiment.name=\"2\"'" in result.stderr
    # a swept key's dots
    result = cli("validate", path, "--set", "sweep.grid.controller.K3=[1e-11]")
    assert """quote it, --set 'sweep.grid."controller.K3"=[1e-11]'""" in result.stderr
    assert cli("validate", path, "--set", 'sweep.grid."controller.K3"=[1e-11]').exit_code == 0


# -- ehcli new -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "args", [[], ["--controller", "pi"], ["--controller", "alleyne-full", "--friction", "lugre"]]
)
def test_new_writes_a_commented_starter_that_validates_and_runs(cli, tmp_path, args):
    result = cli("new", "my-experiment.toml", *args)
    assert result.exit_code == 0, result.output
    path = tmp_path / "my-experiment.toml"
    text = path.read_text()
    assert 'name = "my-experiment"' in text
    assert "# m/Pa, pressure-error gain" in text or args, "C2's K3 with its unit and meaning"
    assert text.count("#") > 30, "commented: every key says its unit and meaning"
    assert "next: ehcli validate my-experiment.toml" in result.output
    assert cli("validate", path).exit_code == 0
    # it runs (on a short duration, to keep the suite fast)
    ran = cli("run", path, "--set", "experiment.duration=6", "--out", tmp_path / "r")
    assert ran.exit_code == 0, ran.output
    import pandas as pd

    cases = pd.read_parquet(tmp_path / "r" / "cases.parquet")
    # (PI's own defaults, Kp = 2e-3 V/N and Ki = 0.5 V/(N s), run away on the paper's
    # plant: the run works, its case is unstable; the built-in plugin's to change)
    assert set(cases["status"]) <= ({"ok", "unstable"} if "pi" in args else {"ok"})
    # its commented sweep validates when uncommented
    lines = text.splitlines()
    sweep = lines.index(next(line for line in lines if line.startswith("# [sweep]")))
    uncommented = [line[2:] for line in lines[sweep : sweep + 3]]
    path.write_text("\n".join([*lines[:sweep], *uncommented]) + "\n")
    checked = cli("validate", path)
    assert checked.exit_code == 0 and "12 case(s)" in checked.output, checked.output


def test_the_default_starter_tracks_the_papers_sine(cli, tmp_path):
    # C2 on the frictionless rig at its defaults: a first run that tracks
    assert cli("new", "first.toml").exit_code == 0
    assert cli("run", "first.toml", "--out", tmp_path / "first").exit_code == 0
    import pandas as pd

    row = pd.read_parquet(tmp_path / "first" / "cases.parquet").iloc[0]
    assert row["rms_error"] < 20.0 and abs(row["phase_lag_deg"]) < 5.0  # of a 131 N sine


def test_new_refuses_an_existing_file_and_an_unknown_plugin(cli, tmp_path):
    (tmp_path / "taken.toml").write_text("# mine\n")
    result = cli("new", "taken.toml")
    assert_clean_refusal(result, tmp_path, "taken.toml: exists")
    assert (tmp_path / "taken.toml").read_text() == "# mine\n", "never overwritten"
    result = cli("new", "x.toml", "--controller", "alleyne-c3")
    assert_clean_refusal(result, tmp_path, "unknown controller 'alleyne-c3' (did you mean")
    assert not (tmp_path / "x.toml").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken.toml"], "no temporary left"


def test_a_starter_names_the_plugin_keys_without_a_default():
    from pydantic import Field

    from ehcli.api import PluginParams
    from ehcli.config.starter import key_lines

    class Params(PluginParams):
        gain: float = Field(description="loop gain, V/N")
        cutoff: float = Field(70.0, gt=0, description="filter, Hz")

    lines, missing = key_lines(Params)
    assert missing == ["gain"]
    assert lines[0].startswith("# gain = ...") and "REQUIRED" in lines[0] and "V/N" in lines[0]
    assert lines[1].startswith("cutoff = 70.0") and lines[1].endswith("# Hz, filter")


# -- a line before numba compiles ------------------------------------------------------


def test_is_cached_reads_numbas_cache_index(tmp_path):
    # a function of its own, in a module and a cache folder of their own (a process of its
    # own too: numba reads its cache folder once): not cached before its first call
    import subprocess
    import sys

    (tmp_path / "fresh_module.py").write_text(
        "import numba\n\n@numba.njit(cache=True)\ndef twice(x):\n    return 2.0 * x\n"
    )
    code = (
        "from fresh_module import twice\n"
        "from ehcli.engine.kernels import is_cached\n"
        "before = is_cached(twice)\n"
        "assert twice(2.0) == 4.0\n"
        "print(before, is_cached(twice))\n"
    )
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(tmp_path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert out.stdout.split() == ["False", "True"], out.stderr


def test_run_says_what_numba_compiles_before_it_does(write_experiment, cli, monkeypatch):
    from ehcli.engine import loop

    path = write_experiment(base_experiment(experiment={"duration": 0.1}))
    monkeypatch.setattr(loop, "is_cached", lambda dispatcher: False)  # as on a fresh clone
    result = cli("run", path)
    assert result.exit_code == 0
    assert (
        "note: compiling the compiled loop once (numba), about 30 s; later runs load it"
        in result.stderr
    ), result.stderr
    # C2 runs the compiled loop; a controller without a compiled step the plant's loop
    from ehcli_builtin.simplified import AlleyneC2

    with monkeypatch.context() as patched:
        patched.setattr(AlleyneC2, "compiled", lambda self: None)
        result = cli("run", path, "--out", "numpy")
    assert "note: compiling the plant once (numba), about 6 s" in result.stderr, result.stderr
    # and how long it took, once it did (the run's start-up: here a compile of 1.2 s)
    import time

    from ehcli.run import runner

    with monkeypatch.context() as patched:
        patched.setattr(runner, "load_compiled_code", lambda *args: time.sleep(1.2))
        result = cli("run", path, "--out", "slow")
    assert re.search(r"note: numba compiled it in \d+ s; later runs load it", result.stderr)
    monkeypatch.setattr(loop, "is_cached", lambda dispatcher: True)  # every later run
    result = cli("run", path)
    assert "compiling" not in result.stderr and "compiled it" not in result.stderr
