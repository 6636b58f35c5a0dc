"""Plugins come from entry points; a broken one is listed and the others keep working.

`ehcli plugins show` and `check` on the installed ones; each load-time check
against a fake distribution is in test_plugin_loading.py.
"""

import json
import os
import shutil
import subprocess
import sys
from importlib import metadata

import numpy as np
import pytest
from click.testing import CliRunner
from pydantic.fields import FieldInfo

from ehcli.cli import main
from ehcli.cli.plugins import field_unit
from ehcli.plugin.contracts import Controller
from tests.conftest import EHCLI, REPO, base_experiment

BUILTIN = {("alleyne-c2", "controller"), ("pi", "controller"), ("karnopp-stribeck", "friction")}
#: What ehcli itself ships, so that a bare install runs (ehcli/core_plugins.py).
CORE = {("open-loop", "controller"), ("none", "friction")}


def test_plugins_lists_builtins_with_distribution_and_version(cli):
    result = cli("plugins", "--json")
    assert result.exit_code == 0
    listed = json.loads(result.output)
    found = {(p["name"], p["kind"]) for p in listed if p["distribution"] == "ehcli-builtin"}
    assert BUILTIN <= found
    assert CORE <= {(p["name"], p["kind"]) for p in listed if p["distribution"] == "ehcli"}
    assert all(
        p["status"] == "ok" and p["version"] == "0.2.0"
        for p in listed
        if p["distribution"] == "ehcli-builtin"
    )
    table = cli("plugins").output.splitlines()
    assert table[0].split() == ["name", "kind", "distribution", "version", "status"]
    assert any(line.split()[:3] == ["alleyne-c2", "controller", "ehcli-builtin"] for line in table)


def make_fake_distribution(root):
    """A third-party distribution with one broken and one contract-breaking plugin."""
    dist = root / "fakeplug-0.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 0.3\n")
    (dist / "entry_points.txt").write_text(
        "[ehcli.controllers]\nexploding = fakeplug_boom:Controller\n"
        "paramless = fakeplug_ok:NoParams\n"
    )
    (root / "fakeplug_boom.py").write_text("raise ImportError('needs libfoo')\n")
    (root / "fakeplug_ok.py").write_text(
        "from ehcli.api import Controller\n\n"
        "class NoParams(Controller):\n    api_version = '2.0'\n    Params = None\n\n"
        "    def step(self, t, meas, ref):\n        return 0.0\n"
    )


def run_with_fake(root, *args, cwd):
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [*EHCLI, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=300
    )


def test_broken_plugin_is_reported_and_others_work(tmp_path, write_experiment):
    make_fake_distribution(tmp_path)
    listing = run_with_fake(tmp_path, "plugins", "--json", cwd=tmp_path)
    assert listing.returncode == 0, listing.stderr
    by_name = {p["name"]: p for p in json.loads(listing.stdout)}
    assert by_name["exploding"]["status"] == "broken"
    assert "needs libfoo" in by_name["exploding"]["error"]
    assert by_name["exploding"]["distribution"] == "fakeplug"
    assert by_name["paramless"]["status"] == "broken"
    assert "Params" in by_name["paramless"]["error"]
    assert by_name["alleyne-c2"]["status"] == "ok"

    path = write_experiment(base_experiment(experiment={"duration": 0.05}))
    ok = run_with_fake(tmp_path, "run", str(path), cwd=tmp_path)
    assert ok.returncode == 0, ok.stderr
    refused = run_with_fake(
        tmp_path, "run", str(path), "--set", "controller.model=exploding", cwd=tmp_path
    )
    assert refused.returncode == 2
    assert "is broken" in refused.stderr and "needs libfoo" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_entry_point_module_is_importable_as_module():
    # python -m ehcli works (the tests use it to run the CLI as a process)
    proc = subprocess.run(
        [sys.executable, "-m", "ehcli", "--version"], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0 and "ehcli" in proc.stdout


def test_strict_refuses_broken_plugins(tmp_path, write_experiment):
    make_fake_distribution(tmp_path)
    path = write_experiment(base_experiment(experiment={"duration": 0.05}))
    refused = run_with_fake(tmp_path, "run", str(path), "--strict", cwd=tmp_path)
    assert refused.returncode == 2 and "--strict: broken plugin(s)" in refused.stderr
    assert "exploding" in refused.stderr and "Traceback" not in refused.stderr
    assert not (tmp_path / "results").exists()


def test_listing_json_carries_status_conflicts_note_and_api_version(cli):
    listed = json.loads(cli("plugins", "--json").output)
    (c2,) = [p for p in listed if p["name"] == "alleyne-c2"]
    assert c2["api_version"] == "2.1" and c2["conflicts"] == [] and c2["note"] is None
    assert c2["entry_point"] == "ehcli_builtin.simplified:AlleyneC2"
    assert {p["status"] for p in listed if p["distribution"] in ("ehcli", "ehcli-builtin")} == {
        "ok"
    }


def test_plugins_show_a_controller(cli):
    result = cli("plugins", "show", "alleyne-c2", "--json")
    assert result.exit_code == 0, result.output
    shown = json.loads(result.output)
    assert (shown["kind"], shown["distribution"], shown["api_version"]) == (
        "controller",
        "ehcli-builtin",
        "2.1",
    )
    assert shown["summary"].startswith("C2 (eq. 26)")
    params = {p["name"]: p for p in shown["parameters"]}
    assert params["K3"] == {
        "name": "K3",
        "type": "float",
        "default": 2.0e-11,
        "unit": "m/Pa",
        "range": "> 0",
        "description": "pressure-error gain",
    }
    assert params["velocity_cutoff"]["unit"] == "Hz"
    assert (params["pressure_cutoff"]["unit"], params["pressure_cutoff"]["description"]) == (
        "Hz",
        "0 = unfiltered",
    )
    assert params["feedforward_scale"]["range"] == ">= 0, <= 10"
    assert "'butterworth'" in params["velocity"]["type"]
    assert isinstance(shown["needs"], list)
    text = cli("plugins", "show", "alleyne-c2").output
    assert text.startswith("alleyne-c2  (controller)")
    for part in (
        "parameters ([controller] keys besides model)",
        "m/Pa",
        "needs (with the default parameters)",
        "signals (recorded as ctrl.<name>)",
    ):
        assert part in text


def test_plugins_show_a_friction_model_and_dist_name(cli):
    shown = json.loads(cli("plugins", "show", "ehcli-builtin:lugre", "--json").output)
    assert shown["kind"] == "friction" and shown["n_states"] == 1
    assert {p["name"]: p["unit"] for p in shown["parameters"]}["sigma0"] == "N/m"
    assert "states (n_states = 1" in cli("plugins", "show", "lugre").output


def test_plugins_show_an_unknown_name_is_exit_2(cli):
    result = CliRunner().invoke(main, ["plugins", "show", "nope"])
    assert result.exit_code == 2
    assert "no plugin 'nope'" in result.output


def test_plugins_check_passes_a_builtin(cli):
    result = CliRunner().invoke(main, ["plugins", "check", "coulomb"])
    assert result.exit_code == 0, result.output
    assert (
        result.output.strip() == "pass friction 'coulomb' (ehcli-builtin 0.2.0): "
        "check_friction_model"
    )
    assert CliRunner().invoke(main, ["plugins", "check", "pi"]).exit_code == 0


def test_plugins_check_reports_a_failure_with_exit_1(cli):
    # the check's parameters are validated like a [controller] table's
    result = CliRunner().invoke(main, ["plugins", "check", "pi", "--param", "Kp=-1"])
    assert result.exit_code == 1
    assert result.output.startswith("FAIL controller 'pi' (ehcli-builtin 0.2.0): ")
    assert "Params refuses" in result.output
    bad = CliRunner().invoke(main, ["plugins", "check", "pi", "--param", "Kp"])
    assert bad.exit_code == 2 and "expected KEY=VALUE" in bad.output


@pytest.mark.parametrize(
    "description, unit, rest",
    [
        ("pressure-error gain, m/Pa", "m/Pa", "pressure-error gain"),
        ("Hz", "Hz", ""),
        ("Hz, filter of x4d'", "Hz", "filter of x4d'"),
        ("outer force loop gain, 1/s; 0 = off", "1/s", "outer force loop gain; 0 = off"),
        (
            "initial (or fixed) ĉ, Pa^0.5/(m s); 0 = the plant's c_pos",
            "Pa^0.5/(m s)",
            "initial (or fixed) ĉ; 0 = the plant's c_pos",
        ),
        (
            "s: the desired velocity taken this far ahead",
            "s",
            "the desired velocity taken this far ahead",
        ),
        ("rho3/rho_a, N/m^3 per (m/s Pa s)", "N/m^3 per (m/s Pa s)", "rho3/rho_a"),
        ("factor on the friction estimate, -", "-", "factor on the friction estimate"),
        ("gradient gain on c", "", "gradient gain on c"),
        (
            "velocity source; 'true' is for analysis only",
            "",
            "velocity source; 'true' is for analysis only",
        ),
    ],
)
def test_units_are_read_from_the_description(description, unit, rest):
    assert field_unit(FieldInfo(description=description)) == (unit, rest)


def test_a_declared_unit_wins_over_the_description():
    field = FieldInfo(description="gain, N", json_schema_extra={"unit": "kN"})
    assert field_unit(field) == ("kN", "gain, N")


def test_the_template_tests_pass_without_installing_it(tmp_path):
    """A copy of the template's folder, as its README says to start, passes its tests
    from the folder: conftest.py registers the plugins (ehcli.api.registered_plugins)."""
    copy = tmp_path / "my-plugins"
    shutil.copytree(
        REPO / "plugins" / "ehcli-plugin-template",
        copy,
        ignore=shutil.ignore_patterns("*.egg-info", "__pycache__", ".pytest_cache"),
    )
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "tests"],
        capture_output=True,
        text=True,
        cwd=copy,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    try:
        metadata.distribution("ehcli-plugin-template")
    except metadata.PackageNotFoundError:  # CI: make test runs before make test-template
        assert "1 skipped" in proc.stdout and "is not installed" in proc.stdout, proc.stdout


def _feedforward_controllers():
    from ehcli.plugin.registry import discover

    return [
        info.name
        for info in discover()
        if info.kind == "controller"
        and info.distribution == "ehcli-builtin"
        and "friction_feedforward" in info.cls.Params.model_fields
    ]


@pytest.mark.parametrize("name", _feedforward_controllers())
def test_plugins_check_with_feedforward_and_a_friction_model(name):
    """`--friction` reaches the suite and the compiled-step check (issue 28, item 4):
    with feedforward on, every built-in passes, its compiled step checked too."""
    from ehcli.plugin.registry import load_plugin

    args = ["plugins", "check", name, "--param", "friction_feedforward=true"]
    result = CliRunner().invoke(main, [*args, "--friction", "karnopp-stribeck"])
    assert result.exit_code == 0, result.output
    compiled = "compiled" in vars(load_plugin("controller", name))
    assert result.output.rstrip().endswith(
        "check_controller, check_compiled_step" if compiled else "check_controller"
    )
    # the default friction (ehcli's none) has a compiled estimate too: no --friction needed
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 0, result.output


def test_plugins_check_takes_the_estimator_and_refuses_what_validate_would(cli):
    args = ["plugins", "check", "alleyne-c2", "--estimator", "none"]
    ran = CliRunner().invoke(main, [*args, "--param", "force_loop_Ki=2.0"])
    assert ran.exit_code == 0, ran.output  # the force loop's own Butterworth estimate
    assert "check_compiled_step" in ran.output
    refused = CliRunner().invoke(main, [*args, "--param", 'velocity="kalman"'])
    assert refused.exit_code == 2 and "needs the estimator" in refused.output
    for bad in (
        ["plugins", "check", "lugre", "--friction", "coulomb"],
        ["plugins", "check", "pi", "--friction-param", "Fc=1.0"],
        ["plugins", "check", "pi", "--friction", "lugre", "--friction-param", "Fc=-1.0"],
        ["plugins", "check", "pi", "--friction", "nope"],
    ):
        result = CliRunner().invoke(main, bad)
        assert result.exit_code == 2 and "Traceback" not in result.output, (bad, result.output)


def test_plugins_check_says_when_a_compiled_step_is_not_used():
    """A friction model without estimate_kernel: compiled() returns None, said, not failed."""
    from ehcli.api import FrictionModel, PluginParams, registered_plugins
    from ehcli.core_plugins import NoFriction

    class Slow(FrictionModel):
        """No friction, and no compiled estimate."""

        api_version = "2.0"
        Params = PluginParams
        kernel = NoFriction.kernel

        def estimate(self, v):
            return 0.0 * v

    with registered_plugins({"slow": Slow}):
        result = CliRunner().invoke(
            main,
            ["plugins", "check", "alleyne-c2", "--param", "friction_feedforward=true"]
            + ["--friction", "slow"],
        )
    assert result.exit_code == 0, result.output
    assert "note: compiled() returns None for these settings" in result.output
    assert result.output.rstrip().endswith(": check_controller")


def test_the_estimator_choices_are_the_estimator_models():
    import typing

    from ehcli.config.tables import EstimatorTable

    check = main.get_command(None, "plugins").commands["check"]
    (option,) = [p for p in check.params if p.name == "estimator"]
    model = EstimatorTable.model_fields["model"].annotation
    assert list(option.type.choices) == list(typing.get_args(model))


class _BrokenStep(Controller):
    """Returns one command too many: broken at the smoke step."""

    api_version = "2.0"

    def step(self, t, meas, ref):
        return np.zeros(self.n + 1)


def test_plugins_show_a_broken_plugin_is_exit_1():
    from ehcli.api import registered_plugins

    with registered_plugins({"broken-step": _BrokenStep}):
        result = CliRunner().invoke(main, ["plugins", "show", "broken-step"])
    assert result.exit_code == 1
    assert "status        broken: smoke step on 2 cases: step() returned shape (3,)" in (
        result.output
    )


def test_plugins_show_gives_the_needs_at_the_parameters_given():
    def needs(*args):
        result = CliRunner().invoke(main, ["plugins", "show", "alleyne-c2", "--json", *args])
        assert result.exit_code == 0, result.output
        return json.loads(result.output)["needs"]

    assert needs() == []
    assert needs("--param", 'velocity="kalman"') == ["estimator"]
    assert needs("--param", 'velocity="true"', "--param", "friction_feedforward=true") == [
        "friction_estimate",
        "true_state",
    ]
    text = CliRunner().invoke(
        main, ["plugins", "show", "alleyne-c2", "--param", 'velocity="kalman"']
    )
    assert "needs (with velocity = 'kalman')" in text.output
    bad = CliRunner().invoke(main, ["plugins", "show", "alleyne-c2", "--param", "velocity=3"])
    assert bad.exit_code == 2 and "--param: [controller] velocity" in bad.output
