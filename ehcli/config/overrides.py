"""Reading a TOML file and applying ``--set dotted.key=value`` overrides to it.

An error in a value that a ``--set`` gave is that ``--set``'s, not the
file's (:func:`blame_override`): ``--set controller.K3=-1: [controller] K3:
must be greater than 0``, with a hint when an unquoted word was read as a
TOML value where a string was expected (``--set controller.velocity=true``).
"""

from __future__ import annotations

import re
import tomllib
import unicodedata
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from ehcli.config.limits import (
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_KEY_PARTS,
    check_key_parts,
    check_values,
    clip,
)
from ehcli.errors import UserError

__all__ = ["apply_overrides", "blame_override", "parse_override", "read_toml", "set_dotted"]


def _control_character(text: str) -> str | None:
    """What the first line break or control character of ``text`` is, if it has one
    (a tab is none: TOML takes it in a string)."""
    for char in text:
        if char == "\t":
            continue
        category = unicodedata.category(char)
        if char in "\n\r\x85" or category in ("Zl", "Zp"):
            return "a line break"
        if category == "Cc":
            return f"a control character (U+{ord(char):04X})"
    return None


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``--set dotted.key=value``: the value as TOML, else as a string.

    A line break or control character is refused: TOML would read a second
    line as another key and drop it (``--set 'controller.K3=2e-11<newline>plant.m=1'``).
    """
    bad = _control_character(text)
    if bad is not None:
        raise UserError(
            f"--set {clip(text)!r}: holds {bad}; a --set is one key=value on one line "
            "(repeat --set for another key)"
        )
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(
            f"--set {clip(text)!r}: expected dotted.key=value, e.g. --set plant.c_neg=6e9"
        )
    if "." not in key:
        raise UserError(
            f"--set {clip(text)!r}: the key must name its table and key, "
            "e.g. --set controller.K3=2e-11 or --set plant.c_neg=6e9"
        )
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    except (RecursionError, ValueError):  # nesting or an integer beyond the int-string limit
        raise UserError(
            f"--set {clip(text)!r}: the value is nested too deeply or is an integer far "
            "beyond 64 bits"
        ) from None
    return key, parsed


def _key_parts(key: str, where: str) -> list[str]:
    """The tables and key of a dotted key, TOML's quoting honoured:
    ``tune.keys."controller.K3"`` is ``["tune", "keys", "controller.K3"]``.

    More than :data:`~ehcli.config.limits.MAX_KEY_PARTS` parts are refused
    before a table is made (or TOML parses the key)."""
    if '"' not in key and "'" not in key:
        if key.count(".") >= MAX_KEY_PARTS:
            raise UserError(
                f"{where}: {clip(key)}: a dotted key of {key.count('.') + 1} parts, nested "
                f"deeper than {MAX_DEPTH} tables; an experiment file needs at most 4"
            )
        return key.split(".")
    check_key_parts(key, where)
    try:
        node: Any = tomllib.loads(f"{key} = 0")
    except tomllib.TOMLDecodeError:
        raise UserError(
            f"{where}: {clip(key)}: not a dotted key; quote a part holding dots, "
            'e.g. tune.keys."controller.K3"'
        ) from None
    parts = []
    while isinstance(node, dict):
        ((name, node),) = node.items()
        parts.append(name)
    return parts


def set_dotted(raw: dict[str, Any], key: str, value: Any, where: str) -> None:
    """Set ``raw[a][b]... = value`` for ``key = "a.b..."``, making the tables on the way.

    A UserError (prefixed by ``where``) when a part on the way is not a table.
    """
    node = raw
    parts = _key_parts(key, where)
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise UserError(f"{where}: {key}: {part!r} is not a table")
        node = child
    node[parts[-1]] = value


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, or a UserError naming it and the problem.

    A UTF-8 byte-order mark is skipped (Windows editors write one). Files
    over :data:`~ehcli.config.limits.MAX_FILE_BYTES` (by ``stat``, before a
    byte is read), dotted keys of more than
    :data:`~ehcli.config.limits.MAX_KEY_PARTS` parts (on the text, before it
    parses), nesting beyond :data:`~ehcli.config.limits.MAX_DEPTH` and
    integers too long to convert are refused with one line.
    """
    where = str(path)
    try:
        if not path.exists():
            raise UserError(f"{where}: no such file")
        if path.is_dir():
            raise UserError(f"{where}: is a folder, not an experiment file")
        if not path.is_file():
            # a FIFO or a device would block or never end
            raise UserError(f"{where}: not a regular file; give an experiment file (TOML)")
        too_large = path.stat().st_size > MAX_FILE_BYTES  # a sparse file is large for free
        data = b""
        if not too_large:
            with path.open("rb") as handle:  # at most one byte more: it may have grown
                data = handle.read(MAX_FILE_BYTES + 1)
    except (OSError, ValueError) as exc:  # ValueError: a NUL in the path
        raise UserError(f"{where}: cannot read: {clip(str(exc), 200)}") from None
    if too_large or len(data) > MAX_FILE_BYTES:
        raise UserError(
            f"{where}: larger than {MAX_FILE_BYTES // 2**20} MB, the most an experiment "
            "file may be (one is a few kB)"
        )
    try:
        text = data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise UserError(
            f"{where}: not UTF-8 text (byte {exc.start}); save the file as UTF-8"
        ) from None
    check_key_parts(text, where)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{where}: invalid TOML: {exc}") from None
    except RecursionError:
        raise UserError(
            f"{where}: invalid experiment file: arrays or tables nested too deeply "
            f"(at most {MAX_DEPTH} levels)"
        ) from None
    except ValueError as exc:  # an integer beyond Python's int-string limit
        raise UserError(
            f"{where}: invalid experiment file: {clip(str(exc).split(':')[0], 80)} "
            "(an integer far beyond 64 bits)"
        ) from None
    check_values(doc, where, magnitude=False)
    return doc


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


#: Where an error message names its key: ``[table] key: ...`` or ``unknown table [table]``.
_NAMED_KEY = re.compile(
    r"^\[(?P<table>[^\]\s]+)\] (?P<key>[^:\s]+):|^unknown table \[(?P<new>[^\]]+)\]"
)


def _named_key(detail: str) -> str | None:
    """The dotted key an error's detail (its message after ``file: ``) names, if any."""
    found = _NAMED_KEY.match(detail)
    if found is None:
        return None
    if found["new"] is not None:
        return found["new"]
    return f"{found['table']}.{found['key']}"


def _covers(override: str, named: str) -> bool:
    """Whether the key an override set is (or holds, or is held by) the named key."""
    return override == named or override.startswith(f"{named}.") or named.startswith(f"{override}.")


def blame_override(error: UserError, where: str, overrides: Sequence[str]) -> UserError:
    """``error`` blamed on the ``--set`` that gave the value it is about, if one did.

    Parameters
    ----------
    error : UserError
        Raised while loading the file ``where`` with ``overrides`` applied.
    where : str
        The file, as the error's message starts.
    overrides : sequence of str
        The ``--set`` texts, in order (the last one setting a key wins).

    Returns
    -------
    UserError
        ``--set TEXT: <the error's detail>`` when the key the message names
        was set by a ``--set`` (with a quoting hint for an unquoted word taken
        for a TOML boolean, number or date where a string was expected);
        else ``error`` itself.
    """
    message = str(error)
    if not message.startswith(f"{where}: "):
        return error
    detail = message[len(where) + 2 :]
    named = _named_key(detail)
    if named is None:
        return error
    for text in reversed(overrides):
        key, value = parse_override(text)
        if not _covers(key, named):
            continue
        return UserError(f"--set {clip(text)}: {detail}{_quoting_hint(text, key, value, detail)}")
    return error


def _quoting_hint(text: str, key: str, value: Any, detail: str) -> str:
    """How to quote what a ``--set`` meant, when its quotes were what was missing."""
    from ehcli.config.messages import toml_type

    raw = text.partition("=")[2].strip()
    # a word TOML reads as a boolean, number or date, where a string was wanted
    # ("expected a string", or a choice that is that very word)
    if not isinstance(value, str) and ("expected a string" in detail or f"'{raw}'" in detail):
        return (
            f"; {raw} was read as a TOML {toml_type(value)}: to give the string, quote it: "
            f"--set '{key}=\"{raw}\"'"
        )
    parts = key.split(".")
    if parts[0] == "sweep" and len(parts) > 3 and parts[1] in ("grid", "zip", "random"):
        swept = ".".join(parts[2:])
        return f"; a swept key holds dots: quote it, --set 'sweep.{parts[1]}.\"{swept}\"={raw}'"
    return ""
