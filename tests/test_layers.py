"""The layers of the tree hold: no module imports a layer above its own.

An ast walk over every module (imports inside functions too), checked
against the rules docs/design.md section 3 draws:

    cli, tune, identify  (commands, the tuner, the plant's fit)
    run              (batches on executors, into the store)
    analysis         (metrics, compare, plot, identify)
    engine           (plant, sensors, estimator, loop, replay)
    store            (the run folder's layout)      config (the experiment file)
    plugin           (contracts and blocks; ehcli.api re-exports them)

and plugins import ``ehcli.api`` alone.
"""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

UPPER = (
    "ehcli.cli",
    "ehcli.tune",
    "ehcli.identify",
    "ehcli.testing",
    "ehcli.api",
    "ehcli.core_plugins",
)
#: package -> what it must not import
FORBIDDEN = {
    "ehcli.plugin": (
        "ehcli.config",
        "ehcli.engine",
        "ehcli.store",
        "ehcli.analysis",
        "ehcli.run",
        *UPPER,
    ),
    "ehcli.config": ("ehcli.engine", "ehcli.store", "ehcli.analysis", "ehcli.run", *UPPER),
    "ehcli.store": (
        "ehcli.plugin",
        "ehcli.config",
        "ehcli.engine",
        "ehcli.analysis",
        "ehcli.run",
        *UPPER,
    ),
    "ehcli.engine": ("ehcli.store", "ehcli.analysis", "ehcli.run", *UPPER),
    "ehcli.analysis": ("ehcli.run", *UPPER),
    "ehcli.run": UPPER,
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, relative ones resolved."""
    package = ".".join(path.relative_to(REPO).with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            found.append((node.lineno, module))
    return found


def _violations(root: Path, allowed) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        for line, module in imported_modules(path):
            problem = allowed(path, module)
            if problem:
                bad.append(f"{path.relative_to(REPO)}:{line}: imports {module} ({problem})")
    return bad


def _layer_rule(path: Path, module: str) -> str | None:
    name = ".".join(path.relative_to(REPO).with_suffix("").parts)
    for package, forbidden in FORBIDDEN.items():
        if name == package or name.startswith(package + "."):
            for above in forbidden:
                if module == above or module.startswith(above + "."):
                    return f"{package} must not import {above}"
    return None


def test_no_layer_imports_one_above_it():
    assert _violations(REPO / "ehcli", _layer_rule) == []


def _plugin_rule(path: Path, module: str) -> str | None:
    if (
        module.startswith("ehcli")
        and module != "ehcli.api"
        and not module.startswith(("ehcli_builtin", "ehcli_plugin_template"))
    ):
        return "plugins import ehcli.api only"
    return None


def test_plugins_import_only_the_api():
    assert _violations(REPO / "plugins", _plugin_rule) == []


@pytest.mark.parametrize(
    "source, forbidden",
    [
        ("from ehcli.run.batch import BatchJob\n", "ehcli.engine must not import ehcli.run"),
        (
            "def f():\n    from ehcli.analysis import metrics\n",
            "ehcli.engine must not import ehcli.analysis",
        ),
    ],
)
def test_the_rule_sees_a_violation(tmp_path, monkeypatch, source, forbidden):
    """The check itself: an engine module that imports upwards is reported."""
    fake_repo = tmp_path
    module = fake_repo / "ehcli" / "engine" / "bad.py"
    module.parent.mkdir(parents=True)
    module.write_text(source)
    monkeypatch.setitem(globals(), "REPO", fake_repo)
    found = _violations(fake_repo / "ehcli", _layer_rule)
    assert len(found) == 1 and forbidden in found[0]
