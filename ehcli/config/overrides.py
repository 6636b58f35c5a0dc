"""Reading a TOML file and applying ``--set dotted.key=value`` overrides to it."""

from __future__ import annotations

import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ehcli.errors import UserError

__all__ = ["apply_overrides", "parse_override", "read_toml", "set_dotted"]


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``--set dotted.key=value``: the value as TOML, else as a string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"--set {text!r}: expected dotted.key=value, e.g. --set plant.c_neg=6e9")
    if "." not in key:
        raise UserError(f"--set {text!r}: the key must name its table, e.g. controller.{key}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def set_dotted(raw: dict[str, Any], key: str, value: Any, where: str) -> None:
    """Set ``raw[a][b]... = value`` for ``key = "a.b..."``, making the tables on the way.

    A UserError (prefixed by ``where``) when a part on the way is not a table.
    """
    node = raw
    parts = key.split(".")
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise UserError(f"{where}: {key}: {part!r} is not a table")
        node = child
    node[parts[-1]] = value


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, or a UserError naming it and the problem."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: invalid TOML: {exc}") from None


def apply_overrides(raw: dict[str, Any], overrides: Iterable[str], where: str) -> dict[str, Any]:
    """Apply ``--set dotted.key=value`` strings to ``raw`` in place.

    Returns the overridden keys and values, less the sweep's own keys (which
    shape the cases instead of being recorded as a case's value).
    """
    values: dict[str, Any] = {}
    for text in overrides:
        key, value = parse_override(text)
        set_dotted(raw, key, value, f"{where}: --set")
        if not key.startswith("sweep."):
            values[key] = value
    return values
