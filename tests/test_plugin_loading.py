"""Plugins are checked as they load: each broken contract is one line in `ehcli plugins`.

Every fake here is a distribution of its own (tests/fakes), installed into a
temporary folder on the PYTHONPATH of a real `ehcli` process, as pip would.
"""

import json
import os
import subprocess
import sys
import textwrap

import pandas as pd
import pytest
from pydantic import Field

from ehcli.plugin.contracts import Controller, PluginParams
from tests.conftest import EHCLI, base_experiment
from tests.fakes import BROKEN, LEGACY, VISCOUS, install, install_broken, run_ehcli

#: What must stay ok whatever else is installed.
SHIPPED = {
    ("alleyne-c2", "controller"),
    ("pi", "controller"),
    ("karnopp-stribeck", "friction"),
    ("lugre", "friction"),
    ("open-loop", "controller"),
    ("none", "friction"),
}


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """`ehcli plugins --json`, the table and the folder, with every fake of BROKEN installed."""
    root = tmp_path_factory.mktemp("site")
    install_broken(root)
    listing = run_ehcli(root, "plugins", "--json", cwd=root)
    assert listing.returncode == 0, listing.stderr
    # the smoke steps print nothing: not the chatty plugin's print, not numpy's warnings
    assert "Warning" not in listing.stderr, listing.stderr
    table = run_ehcli(root, "plugins", cwd=root)
    assert table.returncode == 0, table.stderr
    return json.loads(listing.stdout), table.stdout, root


@pytest.mark.parametrize("name", list(BROKEN))
def test_each_broken_contract_is_listed_with_its_reason(broken, name):
    listed, table, _ = broken
    (info,) = [p for p in listed if p["name"] == name]
    kind, _, reason = BROKEN[name]
    assert (info["kind"], info["distribution"], info["status"]) == (kind, f"fake-{name}", "broken")
    assert reason in info["error"]
    assert "\n" not in info["error"] and "Traceback" not in info["error"]
    (row,) = [line for line in table.splitlines() if line.split()[:1] == [name]]
    assert f"broken: {info['error']}" in row


def test_the_others_stay_ok_beside_the_broken(broken):
    listed, table, _ = broken
    status = {(p["name"], p["kind"]): p["status"] for p in listed}
    assert all(status[key] == "ok" for key in SHIPPED)
    assert "Traceback" not in table


def test_a_plugin_that_prints_does_not_spoil_the_json(broken):
    listed, _, _ = broken  # the fixture parsed it
    (info,) = [p for p in listed if p["name"] == "chatty"]
    assert info["status"] == "ok" and info["api_version"] == "2.0"


def test_a_broken_plugin_shows_its_declared_api_version(broken):
    listed, _, _ = broken
    (info,) = [p for p in listed if p["name"] == "api-1"]
    assert info["api_version"] == "1.0"


def test_a_plugin_for_api_1_is_told_what_changed(broken):
    listed, _, _ = broken
    (info,) = [p for p in listed if p["name"] == "api-1"]
    for change in (
        'api_version = "2.0" (ehcli>=0.2) or "2.1" (ehcli>=0.3)',
        "ehcli.api",
        "stick_band()",
        "check_velocity_source",
        'CHANGELOG.md, Plugin API 2.0, "To port one"',
    ):
        assert change in info["error"]


@pytest.mark.parametrize("name", list(LEGACY))
def test_a_real_1x_plugin_importing_a_1x_module_gets_the_porting_hint(broken, name):
    """Not "No module named 'ehcli.contracts'": one line naming API 2, the checklist
    and the plugin's distribution (issue 28, item 1)."""
    listed, table, _ = broken
    (info,) = [p for p in listed if p["name"] == name]
    assert info["status"] == "broken" and "\n" not in info["error"]
    error = info["error"]
    assert error.startswith("ImportError: ehcli.") and "ModuleNotFoundError" not in error
    for part in (
        "is plugin API 1.x, gone since plugin API 2.0",
        f"distribution fake-{name} (module fake_{name.replace('-', '_')})",
        "this ehcli 0.3.0 has plugin API 2.1",
        "import from ehcli.api instead",
        'CHANGELOG.md, Plugin API 2.0, "To port one"',
        'declare api_version = "2.0" (ehcli>=0.2) or "2.1" (ehcli>=0.3)',
    ):
        assert part in error, error
    assert f"broken: {error}" in table


def test_every_version_refusal_gives_the_same_advice(broken):
    """The advice is stated once (ehcli.plugin.versions) and every message ends with it."""
    from ehcli.plugin.versions import version_advice

    listed, _, _ = broken
    refused = ["no-api-version", "api-1", "api-number", "api-newer", "api-major-only", "api-3"]
    errors = {p["name"]: p["error"] for p in listed if p["name"] in refused + list(LEGACY)}
    assert set(errors) == set(refused) | set(LEGACY)
    for name, error in errors.items():
        assert error.endswith(version_advice()), (name, error)


def test_the_version_rules():
    """Same major, minor at most ehcli's; a 2.0 plugin loads in a 2.1 ehcli."""
    from ehcli import API_VERSION
    from ehcli.plugin.versions import api_version_problem

    assert API_VERSION == "2.1"
    for accepted in ("2.0", "2.1"):
        assert api_version_problem(accepted) is None
    for refused in ("2.2", "2.9", "2.10", "3.0", "1.0", "1.9", "0.3", "2", "2.1.0", "v2.1", ""):
        assert api_version_problem(refused) is not None, refused
    assert "newer than this ehcli's plugin API 2.1" in api_version_problem("2.10")


def test_a_non_subclass_is_not_called_an_old_api(broken):
    listed, _, _ = broken
    (info,) = [p for p in listed if p["name"] == "not-subclass"]
    assert "plugin API" not in info["error"]


def test_a_broken_plugin_is_refused_by_run_and_check(broken, tmp_path, write_experiment):
    root = broken[2]
    path = write_experiment(base_experiment(experiment={"duration": 0.05}))
    run = run_ehcli(root, "run", str(path), "--set", "controller.model=wrong-shape", cwd=tmp_path)
    assert run.returncode == 2 and "is broken" in run.stderr and "returned shape" in run.stderr
    assert not (tmp_path / "results").exists()
    check = run_ehcli(root, "plugins", "check", "kernel-signature", cwd=tmp_path)
    assert check.returncode == 1 and check.stdout.startswith("FAIL friction 'kernel-signature'")


@pytest.fixture
def conflict(tmp_path):
    """A second distribution, `fake-none`, offering friction `none` as ehcli does."""
    root = tmp_path / "site"
    install(root, "fake-none", {("friction", "none"): "fake_none:Viscous"}, {"fake_none": VISCOUS})
    return root


def test_a_name_offered_twice_is_a_conflict_listed_on_both(conflict, tmp_path):
    listing = run_ehcli(conflict, "plugins", "--json", cwd=tmp_path)
    assert listing.returncode == 0, listing.stderr
    listed = json.loads(listing.stdout)
    nones = {p["distribution"]: p for p in listed if (p["name"], p["kind"]) == ("none", "friction")}
    assert set(nones) == {"ehcli", "fake-none"}
    assert nones["ehcli"]["status"] == nones["fake-none"]["status"] == "conflict"
    assert nones["ehcli"]["conflicts"] == ["fake-none"]
    assert nones["fake-none"]["conflicts"] == ["ehcli"]
    status = {(p["name"], p["kind"]): p["status"] for p in listed}
    assert all(status[key] == "ok" for key in SHIPPED - {("none", "friction")})
    table = run_ehcli(conflict, "plugins", cwd=tmp_path).stdout.splitlines()
    rows = [line for line in table if line.split()[:2] == ["none", "friction"]]
    assert len(rows) == 2
    assert any(
        "conflict: friction 'none' is also in fake-none; choose with \"ehcli:none\"" in row
        for row in rows
    )


def test_the_bare_name_is_refused_and_dist_name_runs_the_one_named(
    conflict, tmp_path, write_experiment
):
    path = write_experiment(base_experiment(experiment={"duration": 0.3}))
    refused = run_ehcli(conflict, "run", str(path), cwd=tmp_path)
    assert refused.returncode == 2, refused.stderr
    assert "'none' is offered by several distributions (ehcli, fake-none)" in refused.stderr
    assert 'friction.model = "fake-none:none"' in refused.stderr and "prefer" in refused.stderr
    assert "Traceback" not in refused.stderr and not (tmp_path / "results").exists()

    rms = {}
    for dist in ("fake-none", "ehcli"):
        out = tmp_path / f"run-{dist}"
        ran = run_ehcli(
            conflict,
            "run",
            str(path),
            "--set",
            f"friction.model={dist}:none",
            "--out",
            str(out),
            cwd=tmp_path,
        )
        assert ran.returncode == 0, ran.stderr
        rms[dist] = pd.read_parquet(out / "cases.parquet")["rms_error"].iloc[0]
    # 3000 N s/m of viscous friction against none at all: the named one ran
    assert rms["fake-none"] != pytest.approx(rms["ehcli"], rel=1e-3)

    unknown = run_ehcli(
        conflict, "run", str(path), "--set", "friction.model=nope:none", cwd=tmp_path
    )
    assert unknown.returncode == 2
    assert "distribution 'nope' offers no friction 'none'" in unknown.stderr


def test_resolve_plugin_takes_prefer_and_records_the_distribution(conflict, tmp_path):
    script = textwrap.dedent("""
        from ehcli.errors import UserError
        from ehcli.plugin.registry import load_plugin, resolve_plugin
        print(resolve_plugin("friction", "none", "t", prefer=["fake-none", "ehcli"]).distribution)
        print(resolve_plugin("friction", "none", "t", prefer=["Fake_None"]).distribution)
        print(resolve_plugin("friction", "none", "t", prefer=["other", "ehcli"]).distribution)
        info = resolve_plugin("friction", "fake-none:none", "t", prefer=["ehcli"])
        print(info.distribution, info.version, info.name, info.cls.__name__)
        print(load_plugin("friction", "none", "t", prefer=["fake-none"]).__name__)
        print(resolve_plugin("friction", "lugre", "t", prefer=["fake-none"]).distribution)
        try:
            load_plugin("friction", "none", "t", prefer=["other"])
        except UserError as exc:
            print("refused:", exc)
    """)
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(conflict)},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[:6] == [
        "fake-none",
        "fake-none",
        "ehcli",
        "fake-none 0.1 none Viscous",
        "Viscous",
        "ehcli-builtin",
    ]
    assert lines[6].startswith("refused: t: friction 'none' is offered by several")


def test_plugins_show_and_check_with_a_conflict(conflict, tmp_path):
    shown = run_ehcli(conflict, "plugins", "show", "none", "--json", cwd=tmp_path)
    assert shown.returncode == 0, shown.stderr
    assert {d["distribution"] for d in json.loads(shown.stdout)} == {"ehcli", "fake-none"}
    ambiguous = run_ehcli(conflict, "plugins", "check", "none", cwd=tmp_path)
    assert ambiguous.returncode == 2 and "ehcli plugins check fake-none:none" in ambiguous.stderr
    checked = run_ehcli(conflict, "plugins", "check", "fake-none:none", cwd=tmp_path)
    assert checked.returncode == 0, checked.stdout + checked.stderr
    assert checked.stdout.startswith("pass friction 'none' (fake-none 0.1)")


REQUIRED = """
import numpy as np
from pydantic import Field
from ehcli.api import Controller, PluginParams


class Gain(Controller):
    \"\"\"A gain with no default.\"\"\"

    api_version = "2.0"

    class Params(PluginParams):
        gain: float = Field(gt=0.0, description="pressure gain, m/Pa")

    def step(self, t, meas, ref):
        return -self.params.gain * (meas.p_load - ref.F_d / self.plant.A) / self.plant.K
"""


def test_required_params_skip_the_smoke_step_with_a_note(tmp_path):
    root = tmp_path / "site"
    install(
        root,
        "fake-required",
        {("controller", "needs-gain"): "fake_required:Gain"},
        {"fake_required": REQUIRED},
    )
    listing = run_ehcli(root, "plugins", "--json", cwd=tmp_path)
    (info,) = [p for p in json.loads(listing.stdout) if p["name"] == "needs-gain"]
    assert info["status"] == "ok"
    assert info["note"] == "smoke step skipped at load: Params() has required key(s) gain"
    table = run_ehcli(root, "plugins", cwd=tmp_path).stdout
    assert "ok (smoke step skipped at load" in table
    failed = run_ehcli(root, "plugins", "check", "needs-gain", cwd=tmp_path)
    assert failed.returncode == 1 and "Params refuses the parameters" in failed.stdout
    passed = run_ehcli(
        root, "plugins", "check", "needs-gain", "--param", "gain=1e-11", cwd=tmp_path
    )
    assert passed.returncode == 0, passed.stdout + passed.stderr
    assert passed.stdout.startswith("pass controller 'needs-gain' (fake-required 0.1)")


class RegisteredGain(Controller):
    """Pressure feedback with one gain: a plugin registered, not installed."""

    api_version = "2.1"

    class Params(PluginParams):
        gain: float = Field(1.0e-11, gt=0.0, description="pressure gain, m/Pa")

    def step(self, t, meas, ref):
        return -self.params.gain * (meas.p_load - ref.F_d / self.plant.A) / self.plant.K


def test_registered_plugins_are_seen_here_and_by_the_processes_started(tmp_path, write_experiment):
    """For a plugin's tests without installing it (issue 28, item 5): in this process,
    in an `ehcli` process started inside, and in that run's worker processes."""
    from ehcli.api import load_plugin, registered_plugins
    from ehcli.errors import UserError
    from ehcli.plugin.registry import ENV_PLUGINS

    before = os.environ.get(ENV_PLUGINS)
    doc = base_experiment(
        experiment={"duration": 0.2},
        controller={"model": "registered-gain"},
        sweep={"grid": {"controller.gain": [1.0e-11, 2.0e-11]}, "batch_size": 1},
    )
    for key in ("K3", "rho_K", "Ka_pos0", "Ka_neg0", "velocity_cutoff", "pressure_cutoff"):
        del doc["controller"][key]
    path = write_experiment(doc)
    with registered_plugins({"registered-gain": RegisteredGain}):
        assert load_plugin("controller", "registered-gain") is RegisteredGain
        listing = subprocess.run(
            [*EHCLI, "plugins", "--json"], capture_output=True, text=True, timeout=300
        )
        (info,) = [p for p in json.loads(listing.stdout) if p["name"] == "registered-gain"]
        assert (info["status"], info["distribution"], info["version"]) == (
            "ok",
            RegisteredGain.__module__,
            "not installed",
        )
        ran = subprocess.run(
            [*EHCLI, "run", path, "--jobs", "2", "--out", tmp_path / "run"],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert ran.returncode == 0, ran.stderr
    cases = pd.read_parquet(tmp_path / "run" / "cases.parquet")
    assert list(cases["status"]) == ["ok", "ok"] and cases["rms_error"].nunique() == 2
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    assert info["plugins"]["controller:registered-gain"]["class"].endswith(":RegisteredGain")
    # gone after the with, here and for the processes started after it
    assert os.environ.get(ENV_PLUGINS) == before
    with pytest.raises(UserError, match="unknown controller 'registered-gain'"):
        load_plugin("controller", "registered-gain")


def test_a_registered_name_hides_an_installed_one_for_the_duration():
    from ehcli.api import load_plugin, registered_plugins
    from ehcli.plugin.registry import discover

    builtin = load_plugin("controller", "pi")
    with registered_plugins({"pi": RegisteredGain}):
        assert load_plugin("controller", "pi") is RegisteredGain
        (info,) = [i for i in discover() if (i.kind, i.name) == ("controller", "pi")]
        assert info.status == "ok" and info.conflicts == ()
    assert load_plugin("controller", "pi") is builtin


def test_a_local_class_is_registered_in_this_process_only():
    from ehcli.api import load_plugin, registered_plugins
    from ehcli.plugin.registry import ENV_PLUGINS

    class Local(RegisteredGain):
        pass

    with registered_plugins({"local-gain": Local}):
        assert load_plugin("controller", "local-gain") is Local
        assert "local-gain" not in os.environ.get(ENV_PLUGINS, "")
    with pytest.raises(TypeError, match="neither an ehcli.api.Controller"):
        with registered_plugins({"number": int}):
            pass
    with pytest.raises(ValueError, match="a name without"):
        with registered_plugins({"dist:name": Local}):
            pass


def test_ehcli_plugins_reads_the_environment(tmp_path):
    env = {**os.environ, "EHCLI_PLUGINS": "controller:gone=no_such_module:Nothing"}
    listing = subprocess.run(
        [*EHCLI, "plugins", "--json"], capture_output=True, text=True, env=env, timeout=300
    )
    (info,) = [p for p in json.loads(listing.stdout) if p["name"] == "gone"]
    assert info["status"] == "broken" and "No module named 'no_such_module'" in info["error"]
    env["EHCLI_PLUGINS"] = "gone=no_such_module:Nothing"
    bad = subprocess.run([*EHCLI, "plugins"], capture_output=True, text=True, env=env, timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.startswith("error: EHCLI_PLUGINS: 'gone=no_such_module:Nothing': expected")
