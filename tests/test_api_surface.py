"""The plugin API is one declared surface: ``ehcli.api.__all__``, documented,
and every import inside the project uses names a module declares public."""

import ast
import importlib
import inspect
from pathlib import Path

import pytest

import ehcli.api as api

REPO = Path(__file__).resolve().parents[1]


def test_all_is_exactly_the_public_names():
    public = {
        name
        for name, value in vars(api).items()
        if not name.startswith("_") and not inspect.ismodule(value)
    } | set(api._LAZY_NAMES)  # built by the module's __getattr__ (numba types) when asked
    assert set(api.__all__) == public, "ehcli.api's __all__ and its public names differ"
    assert len(api.__all__) == len(set(api.__all__))


@pytest.mark.parametrize("name", api.__all__)
def test_every_api_name_is_documented(name):
    value = getattr(api, name)
    if inspect.isclass(value) or inspect.isfunction(value) or hasattr(value, "py_func"):
        doc = inspect.getdoc(getattr(value, "py_func", value)) or ""
        assert len(doc.split()) >= 5, f"ehcli.api.{name} needs a docstring"
    for attribute in ("step", "estimate", "kernel_params", "needs", "check_context"):
        member = getattr(value, attribute, None) if inspect.isclass(value) else None
        if member is not None and attribute in vars(value):
            assert inspect.getdoc(member), f"{name}.{attribute} needs a docstring"


def _from_imports():
    for root in ("ehcli", "plugins", "tests", "tools", "bench"):
        for path in sorted((REPO / root).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (
                    isinstance(node, ast.ImportFrom)
                    and not node.level
                    and (node.module or "").startswith("ehcli.")
                ):
                    for alias in node.names:
                        yield path.relative_to(REPO), node.lineno, node.module, alias.name


def test_imports_use_only_declared_names():
    """A name imported from an ehcli module is in that module's __all__ (or a submodule)."""
    bad = []
    for path, line, module, name in _from_imports():
        target = importlib.import_module(module)
        declared = getattr(target, "__all__", None)
        if declared is None or name in declared:
            continue
        if inspect.ismodule(getattr(target, name, None)):
            continue
        bad.append(f"{path}:{line}: {name} is not in {module}.__all__")
    assert bad == []
