"""Plugins come from entry points; a broken one is listed and the others keep working."""

import json
import os
import subprocess
import sys

from tests.conftest import EHCLI, base_experiment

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
    assert all(p["status"] == "ok" and p["version"] == "0.2.0" for p in listed
               if p["distribution"] == "ehcli-builtin")
    table = cli("plugins").output.splitlines()
    assert table[0].split() == ["name", "kind", "distribution", "version", "status"]
    assert any(line.split()[:3] == ["alleyne-c2", "controller", "ehcli-builtin"]
               for line in table)


def make_fake_distribution(root):
    """A third-party distribution with one broken and one contract-breaking plugin."""
    dist = root / "fakeplug-0.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: fakeplug\nVersion: 0.3\n")
    (dist / "entry_points.txt").write_text(
        "[ehcli.controllers]\nexploding = fakeplug_boom:Controller\n"
        "paramless = fakeplug_ok:NoParams\n")
    (root / "fakeplug_boom.py").write_text("raise ImportError('needs libfoo')\n")
    (root / "fakeplug_ok.py").write_text("class NoParams:\n    def step(self): pass\n")


def run_with_fake(root, *args, cwd):
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run([*EHCLI, *args], capture_output=True, text=True, env=env, cwd=cwd,
                          timeout=300)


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
    refused = run_with_fake(tmp_path, "run", str(path), "--set", "controller.model=exploding",
                            cwd=tmp_path)
    assert refused.returncode == 2
    assert "is broken" in refused.stderr and "needs libfoo" in refused.stderr
    assert "Traceback" not in refused.stderr


def test_entry_point_module_is_importable_as_module():
    # python -m ehcli works (the tests use it to run the CLI as a process)
    proc = subprocess.run([sys.executable, "-m", "ehcli", "--version"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and "ehcli" in proc.stdout


def test_strict_refuses_broken_plugins(tmp_path, write_experiment):
    make_fake_distribution(tmp_path)
    path = write_experiment(base_experiment(experiment={"duration": 0.05}))
    refused = run_with_fake(tmp_path, "run", str(path), "--strict", cwd=tmp_path)
    assert refused.returncode == 2 and "--strict: broken plugin(s)" in refused.stderr
    assert "exploding" in refused.stderr and "Traceback" not in refused.stderr
    assert not (tmp_path / "results").exists()
