"""Bounds every experiment file obeys, whatever its keys: size, nesting, numbers.

A parsed file (and every ``--set`` on it) is walked once before the schema
sees it: nesting deeper than :data:`MAX_DEPTH`, a NaN or infinity, a number
beyond :data:`MAX_MAGNITUDE`, an integer beyond 64 bits or a string longer
than :data:`MAX_STRING` is refused with one line naming the key. What would
cost memory before that walk is bounded before it is spent: a file's size
(:data:`MAX_FILE_BYTES`, a recording's :data:`MAX_RECORDING_BYTES`, from
``stat`` before a byte is read) and a dotted key's parts
(:data:`MAX_KEY_PARTS`, :func:`check_key_parts`, on the text before TOML's
parser, whose cost grows with their square). The schema's own bounds
(``[plant] m``, ``[sensors] position_noise`` ...) are tighter where physics
or numerics need them; this is the floor under every key, plugin keys
included.
"""

from __future__ import annotations

import math
import re
from typing import Any

from ehcli.errors import UserError

__all__ = [
    "MAX_CASES",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_ECHO",
    "MAX_INT",
    "MAX_KEY_PARTS",
    "MAX_MAGNITUDE",
    "MAX_RECORDING_BYTES",
    "MAX_SAMPLES",
    "MAX_STRING",
    "check_key_parts",
    "check_values",
    "clip",
    "key_name",
]

#: Largest experiment file read [bytes]; a sweep of 10^5 values fits many times.
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of tables and arrays (a file uses 4: [sweep.random.key] {dist}).
MAX_DEPTH = 16
#: Most parts of a dotted key (``a.b.c = 1``, ``[a.b.c]``, ``--set a.b.c=1``): each is a
#: table deep. TOML's parser spends memory and time with their square (20,000 parts, a
#: 40 kB line, took 2.4 GB), so they are counted on the text, before it parses.
MAX_KEY_PARTS = MAX_DEPTH
#: Largest recording read [bytes]: a CSV's size on disk, a Parquet file's columns
#: decoded (its footer says). Reading takes about three times as much memory (a file of
#: one line, 300 MB of NUL bytes, took 2.3 GB); 256 MB of CSV is an hour of eight
#: channels at 1 kHz.
MAX_RECORDING_BYTES = 256 * 2**20
#: Largest magnitude of any number in a file; products of two stay far from overflow.
MAX_MAGNITUDE = 1e30
#: Largest magnitude of an integer: what Parquet and numpy store (int64).
MAX_INT = 2**63 - 1
#: Longest string value or key [characters].
MAX_STRING = 4096
#: Most cases a sweep may have (see the README: a case costs about 10 kB while it runs).
MAX_CASES = 10**7
#: Most controller samples a case may have (duration x sample_rate), a replay's too.
MAX_SAMPLES = 1e8
#: Longest echo of a value inside an error line [characters].
MAX_ECHO = 60


def clip(text: str, limit: int = MAX_ECHO) -> str:
    """``text`` cut to ``limit`` characters, with how much was cut."""
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"


def key_name(path: tuple[str | int, ...]) -> str:
    """``[table] key.sub[2]`` for a path into a parsed file."""
    if not path:
        return "the file"
    head, rest = path[0], path[1:]
    text = ""
    for part in rest:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            shown = clip(part, 40)
            text += f".{shown}" if text else shown
    return f"[{clip(str(head), 40)}] {text}".rstrip()


#: One part of a dotted key: a bare key, a "basic" or a 'literal' string (possessive: a
#: failed match does not backtrack, so the scan is linear in the text).
_KEY_PART = r"""(?:[A-Za-z0-9_-]++|"(?:[^"\\\n]|\\.)*+"|'[^'\n]*+')"""
#: A dotted key of more than MAX_KEY_PARTS parts where TOML has a key: at the start of a
#: line, in a table header, after an inline table's ``{`` or ``,``.
_LONG_KEY = re.compile(
    rf"(?:^[ \t]*+\[{{0,2}}|[{{,])[ \t]*+(?P<key>{_KEY_PART}"
    rf"(?:[ \t]*+\.[ \t]*+{_KEY_PART}){{{MAX_KEY_PARTS}}})",
    re.MULTILINE,
)


def check_key_parts(text: str, where: str) -> None:
    """Refuse a dotted key of more than :data:`MAX_KEY_PARTS` parts in TOML ``text``.

    A scan of the text, before it is parsed (the parser's cost grows with the
    square of a key's parts). It looks where TOML puts a key, so a string
    value is read as one only when it holds a line that starts like one;
    such a key would be refused after the parse anyway, as nested too deep.

    Parameters
    ----------
    text : str
        A TOML document, or a ``--set``'s dotted key.
    where : str
        The file (or ``--set ...``), for the message.

    Raises
    ------
    UserError
        One line: where, the line, the key's start and the bound.
    """
    found = _LONG_KEY.search(text)
    if found is None:
        return
    line = text.count("\n", 0, found.start("key")) + 1
    at = f" line {line}:" if "\n" in text else ""
    raise UserError(
        f"{where}:{at} a dotted key of more than {MAX_KEY_PARTS} parts "
        f"({clip(found['key'].strip(), 40)}): nested deeper than {MAX_DEPTH} tables; an "
        "experiment file needs at most 4"
    )


def check_values(raw: Any, where: str, magnitude: bool = True) -> None:
    """Refuse what no key accepts: deep nesting, NaN, inf, huge numbers and strings.

    Parameters
    ----------
    raw : dict
        A parsed TOML document (overrides applied).
    where : str
        The file, for the message.
    magnitude : bool
        Also refuse numbers beyond :data:`MAX_MAGNITUDE` (left out before the
        schema has had its say, so that a key's own bound is named first).

    Raises
    ------
    UserError
        One line: the file, the key and the bound.
    """
    # an explicit stack: a recursive walk is what overflowed on 1000 nested arrays
    stack: list[tuple[Any, tuple[str | int, ...]]] = [(raw, ())]
    while stack:
        value, path = stack.pop()
        if len(path) > MAX_DEPTH:
            raise UserError(
                f"{where}: {key_name(path[:2])}: nested deeper than {MAX_DEPTH} tables or "
                "arrays; an experiment file needs at most 4"
            )
        if isinstance(value, dict):
            for key, item in value.items():
                if len(key) > MAX_STRING:
                    raise UserError(
                        f"{where}: {key_name(path)}: a key of {len(key)} characters "
                        f"(at most {MAX_STRING})"
                    )
                stack.append((item, (*path, key)))
        elif isinstance(value, list):
            stack.extend((item, (*path, i)) for i, item in enumerate(value))
        elif isinstance(value, bool):
            continue
        elif isinstance(value, float):
            if math.isnan(value) or math.isinf(value):
                raise UserError(
                    f"{where}: {key_name(path)}: must be a finite number (got {value!r}); "
                    "no key takes nan or inf"
                )
            if magnitude and abs(value) > MAX_MAGNITUDE:
                raise UserError(
                    f"{where}: {key_name(path)}: {value!r} is out of range: a number in an "
                    f"experiment file must be within +-{MAX_MAGNITUDE:.0e}"
                )
        elif isinstance(value, int):
            if abs(value) > MAX_INT:
                raise UserError(
                    f"{where}: {key_name(path)}: an integer of {value.bit_length()} bits is "
                    "out of range: at most 2^63 - 1"
                )
        elif isinstance(value, str) and len(value) > MAX_STRING:
            raise UserError(
                f"{where}: {key_name(path)}: a string of {len(value)} characters "
                f"(at most {MAX_STRING}): {clip(value)!r}"
            )
