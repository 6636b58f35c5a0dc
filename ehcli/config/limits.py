"""Bounds every experiment file obeys, whatever its keys: size, nesting, numbers.

A parsed file (and every ``--set`` on it) is walked once before the schema
sees it: nesting deeper than :data:`MAX_DEPTH`, a NaN or infinity, a number
beyond :data:`MAX_MAGNITUDE`, an integer beyond 64 bits or a string longer
than :data:`MAX_STRING` is refused with one line naming the key. The schema's
own bounds (``[plant] m``, ``[sensors] position_noise`` ...) are tighter
where physics or numerics need them; this is the floor under every key,
plugin keys included.
"""

from __future__ import annotations

import math
from typing import Any

from ehcli.errors import UserError

__all__ = [
    "MAX_CASES",
    "MAX_DEPTH",
    "MAX_FILE_BYTES",
    "MAX_ECHO",
    "MAX_INT",
    "MAX_MAGNITUDE",
    "MAX_SAMPLES",
    "MAX_STRING",
    "check_values",
    "clip",
    "key_name",
]

#: Largest experiment file read [bytes]; a sweep of 10^5 values fits many times.
MAX_FILE_BYTES = 16 * 1024 * 1024
#: Deepest nesting of tables and arrays (a file uses 4: [sweep.random.key] {dist}).
MAX_DEPTH = 16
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
