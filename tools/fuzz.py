"""Bad input through the real CLI: mutated experiment files and recordings.

Generates mutations of the shipped experiments (``experiments/``) and of the
shared recordings (``data/vtnsi-rotary-actuator/``, plus small CSV and
Parquet files made here): wrong types, out-of-range values, NaN and inf,
deep nesting, huge sizes, bad names, other encodings, truncation, oversized
sweeps, cut-offs past Nyquist, recordings that are no table at all. Every
one is bad input, and ``python -m ehcli validate FILE`` (``run`` for a
seeded subset) must answer it with exit status 2, one line on stderr naming
the file and the key or column, no traceback, nothing written, within
:data:`TIMEOUT` seconds of CPU time and :data:`MEMORY` bytes of address space.

Usage::

    python tools/fuzz.py                 # all of them; counts per kind; exit 1 on a failure
    python tools/fuzz.py --sample 100    # a seeded sample, every kind in it (tests/test_fuzz.py's)
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import copy
import io
import json
import math
import os
import random
import resource
import signal
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "vtnsi-rotary-actuator"
#: Seconds and bytes of address space each CLI call may take.
TIMEOUT = 10.0
MEMORY = 1 << 30
#: Wall seconds after which a child counts as hung. The cost budget is TIMEOUT
#: seconds of CPU time (RLIMIT_CPU), which a busy machine does not shorten; wall
#: time does not measure it (CI machines run other work beside the suite).
HANG = 600.0
#: Tables whose leaves are mutated ([tune] is ehcli tune's; validate ignores it).
SKIP_TABLES = ("tune",)


@dataclass
class Mutation:
    """One bad input: the files to write, the file to give the CLI, what its line must name."""

    kind: str
    label: str
    files: dict[str, bytes]  # b"<dir>": make a folder; b"<fifo>": a FIFO
    target: str
    fragments: list[str]
    command: str = "validate"
    extra_args: list[str] = field(default_factory=list)


# -- experiment files -------------------------------------------------------------------------


def shipped_experiments() -> dict[str, dict[str, Any]]:
    """The runnable experiments of experiments/ (not the [tune]-only files), parsed."""
    found = {}
    for path in sorted(REPO.glob("experiments/*/*.toml")):
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
        replay = doc.get("replay")
        if isinstance(replay, dict) and "file" in replay:
            replay["file"] = str((path.parent / replay["file"]).resolve())
        identify = doc.get("identify")
        for key in ("recordings", "held_out") if isinstance(identify, dict) else ():
            identify[key] = [str((path.parent / f).resolve()) for f in identify.get(key, [])]
        found[path.stem] = doc
    return found


def leaves(doc: dict[str, Any]) -> list[tuple[tuple[str, ...], Any]]:
    """Every ``(table, ..., key)`` path to a scalar (or a list) below a table."""
    out: list[tuple[tuple[str, ...], Any]] = []

    def walk(node: dict[str, Any], path: tuple[str, ...]) -> None:
        for key, value in node.items():
            if isinstance(value, dict):
                walk(value, (*path, key))
            elif path:
                out.append(((*path, key), value))

    walk({k: v for k, v in doc.items() if k not in SKIP_TABLES}, ())
    return out


def set_path(doc: dict[str, Any], path: tuple[str, ...], value: Any) -> dict[str, Any]:
    """A copy of ``doc`` with ``path`` set to ``value`` (making the tables on the way)."""
    out = copy.deepcopy(doc)
    node = out
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = value
    return out


def dump(doc: dict[str, Any]) -> bytes:
    return tomli_w.dumps(doc).encode("utf-8")


def raw_value(doc: dict[str, Any], path: tuple[str, ...], literal: str) -> bytes:
    """``doc`` with ``path`` set to a TOML literal written as is (nan, deep arrays...)."""
    marker = "__fuzz_marker__"
    text = tomli_w.dumps(set_path(doc, path, marker))
    return text.replace(f'"{marker}"', literal, 1).encode("utf-8")


def wrong_types(value: Any) -> list[Any]:
    """Values of another TOML type than ``value``'s (an int for a float is allowed)."""
    if isinstance(value, bool):
        return ["yes", 1, 0.0]
    if isinstance(value, int):
        return [2.5, True, str(value)]
    if isinstance(value, float):
        return [True, repr(value), {"v": value}]
    if isinstance(value, str):
        return [7, True, 1.5]
    return ["x", 3]  # a list


def key_of(path: tuple[str, ...]) -> str:
    return path[-1]


def experiment_mutations(rng: random.Random) -> Iterator[Mutation]:
    """About 700 bad experiment files from the shipped ones."""
    docs = shipped_experiments()
    for stem, doc in docs.items():
        name = f"{stem}.toml"
        paths = leaves(doc)
        numeric = [
            (p, v) for p, v in paths if isinstance(v, int | float) and not isinstance(v, bool)
        ]
        top = [(p, v) for p, v in paths if len(p) == 2]

        def make(
            kind: str, label: str, data: bytes, *fragments: str, stem: str = stem, name: str = name
        ) -> Mutation:
            return Mutation(kind, f"{stem}: {label}", {name: data}, name, [name, *fragments])

        for path, value in rng.sample(paths, min(14, len(paths))):
            bad = rng.choice(wrong_types(value))
            yield make(
                "type", f"{'.'.join(path)} = {bad!r}", dump(set_path(doc, path, bad)), key_of(path)
            )
        for path, _ in rng.sample(numeric, min(8, len(numeric))):
            literal = rng.choice(["nan", "inf", "-inf", "+nan"])
            yield make(
                "nan-inf",
                f"{'.'.join(path)} = {literal}",
                raw_value(doc, path, literal),
                key_of(path),
            )
        for path, value in rng.sample(numeric, min(8, len(numeric))):
            bad = rng.choice([1e35, -1e35, 1e300]) if isinstance(value, float) else -(2**70)
            yield make(
                "range", f"{'.'.join(path)} = {bad!r}", dump(set_path(doc, path, bad)), key_of(path)
            )
        extremes = [
            (("experiment", "sample_rate"), 1e-300),
            (("experiment", "sample_rate"), 0.0),
            (("experiment", "substeps"), 0),
            (("experiment", "seed"), -1),
            (("sensors", "position_noise"), 1e308),
            (("sensors", "pressure_noise"), -1.0),
            (("reference", "frequency"), 1e308),
            (("reference", "amplitude"), 1e20),
            (("plant", "m"), 0.0),
            (("plant", "tau"), 1e9),
            (("metrics", "start"), 1e9),
        ]
        if doc["experiment"].get("source") != "replay":
            extremes.append((("experiment", "duration"), 1e-300))
        for path, bad in rng.sample(extremes, 5):
            yield make(
                "range", f"{'.'.join(path)} = {bad!r}", dump(set_path(doc, path, bad)), key_of(path)
            )
        # nesting: too deep for the schema, and too deep for a recursive parser
        path, _ = rng.choice(top)
        deep = "[" * 40 + "1" + "]" * 40
        yield make(
            "nesting", f"{'.'.join(path)} = 40 arrays", raw_value(doc, path, deep), key_of(path)
        )
        yield make(
            "nesting",
            "1000 nested arrays",
            dump(doc) + b"zz = " + b"[" * 1000 + b"]" * 1000 + b"\n",
            "nested",
        )
        header = ".".join(["t"] * 1000)
        yield make(
            "nesting", "1000-deep table header", dump(doc) + f"[{header}]\n".encode(), "nested"
        )
        inline = "{a = " * 600 + "1" + "}" * 600
        yield make("nesting", "600 inline tables", raw_value(doc, path, inline), "nested")
        # sizes
        path, value = rng.choice(numeric)
        yield make(
            "size", f"{'.'.join(path)} = 5000 digits", raw_value(doc, path, "9" * 5000), "integer"
        )
        yield make(
            "size", f"{'.'.join(path)} = 2**64", raw_value(doc, path, str(2**64)), key_of(path)
        )
        strings = [(p, v) for p, v in paths if isinstance(v, str)]
        path, _ = rng.choice(strings)
        yield make(
            "size",
            f"{'.'.join(path)} = 100 kB string",
            dump(set_path(doc, path, "s" * 100_000)),
            key_of(path),
        )
        path, _ = rng.choice(top)
        yield make(
            "size",
            f"{'.'.join(path)} = 100k-element array",
            dump(set_path(doc, path, list(range(100_000)))),
            key_of(path),
        )
        yield make(
            "size",
            "a 5000-character key",
            dump(set_path(doc, ("experiment", "k" * 5000), 1)),
            "[experiment]",
        )
        # names
        bad_name = rng.choice(["../escape", "a/b", "", ".hidden", "x y", "ü", "n" * 200])
        yield make(
            "name",
            f"experiment.name = {bad_name[:20]!r}",
            dump(set_path(doc, ("experiment", "name"), bad_name)),
            "[experiment] name",
        )
        table = rng.choice([t for t in doc if t not in SKIP_TABLES and isinstance(doc[t], dict)])
        yield make(
            "name",
            f"[{table}] unknown key",
            dump(set_path(doc, (table, "zz_unknown"), 1.0)),
            "zz_unknown",
        )
        yield make("name", "unknown table", dump({**doc, "zz_table": {"a": 1}}), "zz_table")
        yield make(
            "name",
            "unknown controller",
            dump(set_path(doc, ("controller", "model"), "no-such-ctl")),
            "[controller] model",
        )
        missing = copy.deepcopy(doc)
        del missing["experiment"]["name"]
        yield make("name", "no experiment.name", dump(missing), "[experiment] name")
        # encodings
        text = tomli_w.dumps(doc)
        yield make("encoding", "UTF-16", text.encode("utf-16"), "UTF-8")
        yield make("encoding", "Latin-1 comment", b"# r\xe9glage\n" + dump(doc), "UTF-8")
        cut = rng.randrange(len(text) // 2, len(text))
        yield make(
            "encoding", "a NUL byte", dump(doc)[:cut] + b"\0" + dump(doc)[cut:], "invalid TOML"
        )
        yield make("encoding", "two BOMs", b"\xef\xbb\xbf\xef\xbb\xbf" + dump(doc), "invalid TOML")
        # truncation: after an `=`, inside a string, inside a header
        lines = text.splitlines(keepends=True)
        starts = [sum(len(x) for x in lines[:i]) for i in range(len(lines))]
        assigns = [i for i, line in enumerate(lines) if " = " in line]
        i = rng.choice(assigns)
        yield make(
            "truncation",
            f"cut after line {i + 1}'s =",
            text[: starts[i] + lines[i].index("=") + 1].encode(),
            "invalid TOML",
        )
        quoted = [i for i, line in enumerate(lines) if '"' in line]
        i = rng.choice(quoted)
        yield make(
            "truncation",
            f"cut in line {i + 1}'s string",
            text[: starts[i] + lines[i].index('"') + 2].encode(),
            "invalid TOML",
        )
        headers = [i for i, line in enumerate(lines) if line.startswith("[")]
        i = rng.choice(headers)
        yield make(
            "truncation",
            f"cut in line {i + 1}'s header",
            text[: starts[i] + 3].encode(),
            "invalid TOML",
        )
        # sweeps: too many cases, malformed
        values = [1e-11 * (1 + k / 1000) for k in range(1000)]
        big = set_path(
            doc,
            ("sweep", "grid"),
            {
                "plant.a": [1.5e10 * (1 + k / 1e4) for k in range(1000)],
                "plant.c_pos": [8e9 * (1 + k / 1e4) for k in range(1000)],
                "plant.c_neg": [8e9 * (1 + k / 1e4) for k in range(1000)],
            },
        )
        yield make("sweep", "a 10^9-case grid", dump(big), "[sweep]")
        rand = set_path(
            doc,
            ("sweep", "random"),
            {"n": 10_000_000, "plant.a": {"dist": "normal", "mean": 1.5e10, "relative": 0.01}},
        )
        rand["sweep"]["repeat"] = 100
        yield make("sweep", "random 10^7 x repeat 100", dump(rand), "[sweep]")
        yield make(
            "sweep",
            "an empty grid list",
            dump(set_path(doc, ("sweep", "grid"), {"plant.a": []})),
            "[sweep]",
        )
        yield make(
            "sweep",
            "zip of unequal lists",
            dump(
                set_path(doc, ("sweep", "zip"), {"plant.a": values[:2], "plant.c_pos": values[:3]})
            ),
            "[sweep]",
        )
        yield make(
            "sweep",
            "a grid over experiment.duration",
            dump(set_path(doc, ("sweep", "grid"), {"experiment.duration": [1.0, 2.0]})),
            "[sweep]",
        )
        # cut-offs and frequencies against Nyquist
        rate = float(doc["experiment"].get("sample_rate", 1000.0))
        sine = set_path(doc, ("reference", "kind"), "sine")
        sine["reference"]["frequency"] = rate * 0.6
        yield make(
            "nyquist", "reference.frequency past Nyquist", dump(sine), "[reference] frequency"
        )
        est = set_path(doc, ("estimator", "model"), "butterworth")
        est["estimator"]["cutoff"] = rate
        yield make("nyquist", "estimator cutoff past Nyquist", dump(est), "[estimator] cutoff")
        cutoffs = [
            k for k in doc.get("controller", {}) if k.endswith("_cutoff")
        ]  # (a driven file has none)
        if cutoffs:
            low = set_path(doc, ("experiment", "sample_rate"), 250.0)
            for key in cutoffs:
                low["controller"].pop(key)  # the defaults (150 Hz and 70 Hz) against 125 Hz
            yield make("nyquist", "sample_rate = 250 with default cut-offs", dump(low), "Nyquist")


# -- recordings -------------------------------------------------------------------------------


def replay_experiment(file: str, replay: dict[str, Any]) -> bytes:
    doc = {
        "experiment": {"name": "fuzz-replay", "source": "replay", "sample_rate": 250.0},
        "replay": {"file": file, **replay},
        "plant": {"m": 24.0, "k": 0.0, "b": 0.0},
        "reference": {"kind": "constant", "offset": 0.0},
        "controller": {"model": "pi"},
    }
    return dump(doc)


VTNSI = {
    "delimiter": "\t",
    "sample_rate": 250.0,
    "position": {"column": "Angle", "scale": 2.27e-5},
    "p1": {"column": "PG_1", "scale": 1263.0},
    "p2": {"column": "PG_2", "scale": 1263.0},
}
SMALL = {"time": {"column": "t"}, "position": {"column": "x"}, "p_load": {"column": "p"}}


def small_frame(rng: random.Random, n: int = 60) -> pd.DataFrame:
    t = np.arange(n) / 250.0
    return pd.DataFrame(
        {
            "t": t,
            "x": 1e-3 * np.sin(2 * np.pi * t) + rng.random() * 1e-4,
            "p": 1e6 * np.cos(2 * np.pi * t),
        }
    )


def parquet_bytes(frame: pd.DataFrame) -> bytes:
    buffer = io.BytesIO()
    frame.to_parquet(buffer)
    return buffer.getvalue()


def recording_mutations(rng: random.Random) -> Iterator[Mutation]:
    """About 150 bad recordings: the shared ones and small generated CSV and Parquet files."""
    sources = sorted(DATA.glob("vtnsi_Act_*.txt"))

    def make(
        kind: str, label: str, rec: str, data: bytes | None, replay: dict[str, Any], *fragments: str
    ) -> Mutation:
        files = {"replay.toml": replay_experiment(rec, replay)}
        if data is not None:
            files[rec] = data
        return Mutation(kind, label, files, "replay.toml", list(fragments))

    for source in sources:
        lines = source.read_text(encoding="utf-8").splitlines(keepends=True)[:400]
        text = "".join(lines)
        rec = source.name
        header = lines[0].rstrip("\n").split("\t")
        for column in ("Angle", "PG_1", "PG_2"):
            yield make(
                "rec-column",
                f"{rec}: {column} renamed",
                rec,
                text.replace(column, column.lower() + "_x", 1).encode(),
                VTNSI,
                rec,
                column,
            )
        for _ in range(4):
            column = rng.choice(["Angle", "PG_1", "PG_2"])
            row = rng.randrange(2, len(lines))
            cells = lines[row].rstrip("\n").split("\t")
            cells[header.index(column)] = rng.choice(["abc", "1,5", "0x1F", "--", "1e", "NaNx"])
            bad = lines[:row] + ["\t".join(cells) + "\n"] + lines[row + 1 :]
            yield make(
                "rec-value",
                f"{rec}: text in {column} row {row}",
                rec,
                "".join(bad).encode(),
                VTNSI,
                rec,
                column,
            )
        yield make("rec-size", f"{rec}: header only", rec, lines[0].encode(), VTNSI, rec, "row")
        yield make(
            "rec-size", f"{rec}: one row", rec, "".join(lines[:2]).encode(), VTNSI, rec, "row"
        )
        yield make("rec-size", f"{rec}: empty", rec, b"", VTNSI, rec, "empty")
        yield make("rec-encoding", f"{rec}: UTF-16", rec, text.encode("utf-16"), VTNSI, rec)
        yield make(
            "rec-encoding",
            f"{rec}: read as CSV",
            rec,
            text.encode(),
            {**VTNSI, "delimiter": ","},
            rec,
            "Angle",
        )
        yield make(
            "rec-time",
            f"{rec}: 10^6 s a sample",
            rec,
            text.encode(),
            {**VTNSI, "sample_rate": 1e-6},
            rec,
            "[replay] time",
        )
        truncated = text[: rng.randrange(1, len(lines[0]))]
        yield make(
            "rec-truncation", f"{rec}: cut in the header", rec, truncated.encode(), VTNSI, rec
        )
    for i in range(6):
        frame = small_frame(rng)
        for suffix in (".csv", ".parquet"):
            rec = f"small{i}{suffix}"
            replay = SMALL

            def data(f: pd.DataFrame, suffix: str = suffix) -> bytes:
                return parquet_bytes(f) if suffix == ".parquet" else f.to_csv(index=False).encode()

            back = frame.copy()
            row = rng.randrange(2, len(frame))
            back.loc[row, "t"] = back.loc[row - 1, "t"] - rng.choice([0.0, 0.01])
            yield make(
                "rec-time", f"{rec}: time back at row {row}", rec, data(back), replay, rec, "'t'"
            )
            gap = frame.copy()
            gap.loc[rng.randrange(len(frame)), "t"] = np.nan
            yield make("rec-time", f"{rec}: a missing time", rec, data(gap), replay, rec, "'t'")
            inf = frame.copy()
            inf.loc[len(frame) - 1, "t"] = np.inf
            yield make("rec-time", f"{rec}: infinite time", rec, data(inf), replay, rec, "time")
            renamed = frame.rename(columns={"p": "P"})
            yield make("rec-column", f"{rec}: p renamed", rec, data(renamed), replay, rec, "'p'")
            texty = frame.astype({"x": str})
            texty.loc[rng.randrange(len(frame)), "x"] = "n/a?"
            yield make("rec-value", f"{rec}: text in x", rec, data(texty), replay, rec, "'x'")
            yield make("rec-size", f"{rec}: one row", rec, data(frame.iloc[:1]), replay, rec, "row")
            whole = data(frame)
            yield make(
                "rec-truncation",
                f"{rec}: half the bytes",
                rec,
                whole[: len(whole) // 2] if suffix == ".parquet" else whole[: whole.index(b"\n")],
                replay,
                rec,
            )
        rec = f"binary{i}.parquet"
        binary = frame.astype({"x": object})
        binary["x"] = [bytes([0xFF, 0xFE, k % 256]) for k in range(len(frame))]
        yield make(
            "rec-value", f"{rec}: binary column", rec, parquet_bytes(binary), SMALL, rec, "'x'"
        )
        rec = f"nested{i}.parquet"
        nested = frame.astype({"p": object})
        nested["p"] = [[1.0, 2.0] for _ in range(len(frame))]
        yield make(
            "rec-value", f"{rec}: a column of lists", rec, parquet_bytes(nested), SMALL, rec, "'p'"
        )
        rec = f"garbage{i}.csv"
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 3000)))
        yield make("rec-encoding", f"{rec}: random bytes", rec, junk, SMALL, rec)
    # not a recording at all
    yield make("rec-path", "a folder", "folder.csv", b"<dir>", SMALL, "folder.csv", "folder")
    yield make("rec-path", "a FIFO", "pipe.csv", b"<fifo>", SMALL, "pipe.csv", "not a regular file")
    yield make("rec-path", "/dev/zero", "/dev/zero", None, SMALL, "/dev/zero", "not a regular file")
    yield make("rec-path", "no such file", "absent.csv", None, SMALL, "absent.csv", "no such file")
    yield make("rec-path", "a NUL in the path", "a\0b.csv", None, SMALL, "[replay] file", "NUL")
    yield make("rec-path", "a 300-character name", "n" * 300 + ".csv", None, SMALL, "[replay] file")
    yield make(
        "rec-path", "a 5000-character path", "d/" * 2500 + "x.csv", None, SMALL, "[replay] file"
    )


# -- input faults (issue 26 item 6) ----------------------------------------------------------

#: Digits of other scripts, which str.isdigit takes (and int() refuses, or reads as 0-9).
UNICODE_DIGITS = ["³", "٣", "３", "१", "๓", "𝟑", "1²", "۴"]
#: Line breaks and control characters a ``--set`` value must not hold.
BREAKS = ["\n", "\r\n", "\r", "\u2028", "\x85", "\x07", "\x1b"]  # (argv holds no NUL)
#: Size of a sparse file [bytes]: past every limit, and no disk spent.
SPARSE = 300 * 2**20


def sparse(size: int = SPARSE) -> bytes:
    """The ``files`` entry of a sparse file of ``size`` bytes (:func:`_write` makes it)."""
    return b"<sparse %d>" % size


def unicode_digit_mutations(rng: random.Random) -> Iterator[Mutation]:
    """``[output] timeseries = "first N"`` with N in another script's digits, in the file
    and by ``--set``: validate took them (``int("³")`` raised at run time)."""
    for stem, doc in shipped_experiments().items():
        name = f"{stem}.toml"
        for digits in rng.sample(UNICODE_DIGITS, 2):
            bad = set_path(doc, ("output", "timeseries"), f"first {digits}")
            yield Mutation(
                "unicode-digits",
                f"{stem}: timeseries = 'first {digits}'",
                {name: dump(bad)},
                name,
                [name, "[output] timeseries"],
                command=rng.choice(["validate", "run"]),
            )
        digits = rng.choice(UNICODE_DIGITS)
        yield Mutation(
            "unicode-digits",
            f"{stem}: --set output.timeseries='first {digits}'",
            {name: dump(doc)},
            name,
            ["--set", "[output] timeseries"],
            command=rng.choice(["validate", "run"]),
            extra_args=["--set", f'output.timeseries="first {digits}"'],
        )


def set_newline_mutations(rng: random.Random) -> Iterator[Mutation]:
    """A ``--set`` holding a line break or a control character: TOML read the second line as
    another key and dropped it."""
    for stem, doc in shipped_experiments().items():
        name = f"{stem}.toml"
        key = rng.choice([".".join(p) for p, v in leaves(doc) if isinstance(v, float)])
        for brk in rng.sample(BREAKS, 2):
            text = rng.choice([f"{key}=1.0{brk}plant.m=-1", f"{key}{brk}=1.0", f"{key}=1{brk}"])
            yield Mutation(
                "set-newline",
                f"{stem}: --set {text!r}",
                {name: dump(doc)},
                name,
                ["--set", "line break" if brk not in ("\x07", "\x1b") else "control character"],
                command=rng.choice(["validate", "run"]),
                extra_args=["--set", text],
            )


def deep_key_mutations(rng: random.Random) -> Iterator[Mutation]:
    """Dotted keys of thousands of parts (keys, a header, an inline table's, a --set): TOML's
    parser took 2.4 GB for a key of 20,000 parts in a 40 kB file (its cost grows with the
    square of a key's parts; a header's and an inline table's were refused as too deep)."""
    for stem, doc in shipped_experiments().items():
        name = f"{stem}.toml"
        parts = rng.choice([20_000, 40_000, 60_000])  # 2,000 parts cost tomllib little
        dotted = ".".join(["a"] * parts)
        quoted = ".".join(['"a.b"'] * parts)
        keys = {
            "a key": f"{dotted} = 1",
            "a key of quoted parts": f"{quoted} = 1",
            "a key spaced out": " . ".join(["'a'"] * parts) + " = 1",
        }
        shapes = {
            "a table header": f"[{dotted}]",
            "an array-of-tables header": f"[[{quoted}]]",
            "an inline table's key": f"zz = {{ {quoted} = 1 }}",
        }
        for what, line in (rng.choice(sorted(keys.items())), rng.choice(sorted(shapes.items()))):
            yield Mutation(
                "deep-keys",
                f"{stem}: {what} of {parts} parts",
                {name: dump(doc) + line.encode() + b"\n"},
                name,
                [name, "nested"],
                command=rng.choice(["validate", "run"]),
            )
        # 10,000 parts: an argument of argv holds at most 128 kB (MAX_ARG_STRLEN)
        key = rng.choice(
            ["a." * 10_000 + "b", '"a.b".' * 10_000 + "c", "sweep.grid." + "a." * 9_999]
        )
        yield Mutation(
            "deep-keys",
            f"{stem}: --set of a key of 10000 parts",
            {name: dump(doc)},
            name,
            ["--set", "a dotted key of"],
            command=rng.choice(["validate", "run"]),
            extra_args=["--set", f"{key}=1"],
        )


def datetime_column_mutations(rng: random.Random) -> Iterator[Mutation]:
    """A recorded signal (or the time) mapped to a column of dates, durations or booleans: a
    datetime column as position ran (meas.x 3.6e10 m, its nanoseconds)."""
    for i in range(8):
        frame = small_frame(rng)
        column, key = rng.choice([("x", "position"), ("p", "p_load"), ("t", "time")])
        n = len(frame)
        values, what = rng.choice(
            [
                (pd.date_range("2024-01-01", periods=n, freq="4ms"), "dates and times"),
                (pd.date_range("2024-01-01", periods=n, freq="h", tz="UTC"), "dates and times"),
                (pd.to_timedelta(np.arange(n) * 4, unit="ms"), "durations"),
                (np.arange(n) % 2 == 0, "booleans"),
            ]
        )
        frame[column] = values
        rec = f"dates{i}.parquet"
        yield Mutation(
            "rec-datetime",
            f"{rec}: {column} ({key}) holds {what}",
            {"replay.toml": replay_experiment(rec, SMALL), rec: parquet_bytes(frame)},
            "replay.toml",
            [rec, f"'{column}' ([replay] {key})", what],
            command=rng.choice(["validate", "run"]),
        )


def sparse_file_mutations(rng: random.Random) -> Iterator[Mutation]:
    """Sparse files of 300 MB (no disk spent) as experiment files and recordings, and a
    recording of NUL bytes: pandas took 2.3 GB of one before refusing it."""
    stem, doc = rng.choice(sorted(shipped_experiments().items()))
    name = f"{stem}.toml"
    yield Mutation("sparse", f"{name}: 300 MB sparse", {name: sparse()}, name, [name, "16 MB"])
    for suffix in (".csv", ".tsv", ".parquet", ".txt"):
        rec = f"sparse{suffix}"
        for command in ("validate", "run"):
            yield Mutation(
                "rec-sparse",
                f"{rec}: 300 MB sparse [{command}]",
                {"replay.toml": replay_experiment(rec, SMALL), rec: sparse()},
                "replay.toml",
                [rec, "300 MB", "256 MB"],
                command=command,
            )
    for i in range(4):
        rec = f"holes{i}.csv"
        text = small_frame(rng).to_csv(index=False).encode()
        cut = rng.randrange(len(text))
        yield Mutation(
            "rec-sparse",
            f"{rec}: NUL bytes from byte {cut}",
            {"replay.toml": replay_experiment(rec, SMALL), rec: text[:cut] + bytes(4096)},
            "replay.toml",
            [rec, f"a NUL byte at byte {cut}"],
            command=rng.choice(["validate", "run"]),
        )


def input_fault_mutations(rng: random.Random) -> Iterator[Mutation]:
    """Issue 26's input faults: the families above, in order."""
    yield from unicode_digit_mutations(rng)
    yield from set_newline_mutations(rng)
    yield from deep_key_mutations(rng)
    yield from datetime_column_mutations(rng)
    yield from sparse_file_mutations(rng)


# -- damaged stores ---------------------------------------------------------------------------

#: The run folder a damaged-store mutation gives the readers, and the commands that read it
#: (each with its output at the top of the mutation's folder, so that a write is seen).
STORE = "run"
READERS = {
    "plot": ["--kind", "timeseries", "-o", "out.png"],
    "sweep": ["--kind", "sweep", "-o", "out.png"],
    "export": ["-o", "out.parquet"],
    "identify": ["-o", "out.png"],
    "compare": [],
    "runs": [],
    "report": ["-o", "out.html"],
}
#: Which readers read each file of a run, and how far (export and identify: the
#: footer of cases.parquet and case 0's part; compare and runs: no part).
READ_BY = {
    "cases": ("plot", "sweep", "export", "identify", "compare", "runs", "report"),
    "cases-rows": ("plot", "sweep", "compare", "runs", "report"),
    "part": ("plot", "export", "identify", "report"),
    "stray-part": ("plot", "report"),
    "run-json": ("runs", "report"),
    "run-json-fields": ("runs",),
    "experiment": ("plot", "sweep", "identify", "compare", "report"),
}


def reader_args(reader: str) -> list[str]:
    """The CLI arguments with which ``reader`` (of :data:`READERS`) reads :data:`STORE`."""
    command = "plot" if reader == "sweep" else reader
    where = ["friction", STORE] if reader == "identify" else [STORE]
    return [command, *where, *READERS[reader]]


def good_store() -> dict[str, bytes]:
    """A small sound run folder, written by ehcli's own store: two cases of a PI Kp sweep."""
    from ehcli.analysis.metrics import METRIC_UNITS
    from ehcli.store import write_parquet

    doc = {
        "experiment": {"name": "fuzz-store", "duration": 0.2, "sample_rate": 250.0, "seed": 1},
        "friction": {"model": "none"},
        "reference": {"kind": "sine", "offset": 1000.0, "amplitude": 100.0, "frequency": 1.0},
        "controller": {"model": "pi"},
        "output": {"timeseries": "all"},
        "sweep": {"grid": {"controller.Kp": [1e-3, 2e-3]}},
    }
    t = np.arange(50) / 250.0
    cases = pd.DataFrame({"run_id": "fuzz-store-1", "case": [0, 1], "status": "ok", "error": None})
    cases["controller.Kp"] = [1e-3, 2e-3]
    for k, name in enumerate(METRIC_UNITS):
        cases[name] = [1.0 + k, 2.0 + k]
    signals = ["x", "v", "p_load", "x_spool", "u", "force", "force_ref", "friction"]
    signals += ["meas.x", "meas.p_load", "meas.x_spool"]
    info = {"run_id": "fuzz-store-1", "started_at": "2026-01-01T00:00:00+0000"}
    info["ehcli_command"] = ["ehcli", "run", "fuzz.toml"]
    files = {
        "experiment.toml": dump(doc),
        "run.json": json.dumps(info).encode(),
    }
    with tempfile.TemporaryDirectory(prefix="ehcli-fuzz-store-") as tmp:
        write_parquet(cases, Path(tmp) / "cases.parquet", dict(METRIC_UNITS))
        files["cases.parquet"] = (Path(tmp) / "cases.parquet").read_bytes()
        for case in (0, 1):
            frame = pd.DataFrame({"case": case, "t": t})
            for i, name in enumerate(signals):
                frame[name] = np.sin(2 * np.pi * t + i) * (1e-3 if "x" in name else 1e3)
            write_parquet(frame, Path(tmp) / "part.parquet", {"t": "s"})
            files[f"timeseries/case-{case:06d}.parquet"] = (Path(tmp) / "part.parquet").read_bytes()
    return {f"{STORE}/{name}": data for name, data in files.items()}


def _damages(store: dict[str, bytes], rng: random.Random) -> Iterator[tuple[str, str, str, dict]]:
    """(what reads it, :data:`READ_BY`; the file the line names; the damage; the new bytes)."""
    cases, part = "cases.parquet", "timeseries/case-000000.parquet"
    for name, kind, column, bad in ((cases, "cases", "status", 1.5), (part, "part", "t", "0.1")):
        whole = store[f"{STORE}/{name}"]
        frame = pd.read_parquet(io.BytesIO(whole))
        cut = rng.randrange(8, len(whole) - 8)
        yield kind, name, "empty", {name: b""}
        yield kind, name, f"cut at byte {cut}", {name: whole[:cut]}
        yield kind, name, "random bytes", {name: rng.randbytes(rng.randrange(1, 2000))}
        yield kind, name, "a folder", {name: b"<dir>"}
        yield kind, name, "a foreign table", {name: parquet_bytes(pd.DataFrame({"a": [1]}))}
        wrong = parquet_bytes(frame.assign(**{column: bad}))
        yield kind, name, f"{column} = {bad!r}", {name: wrong}
        yield kind, name, "case as text", {name: parquet_bytes(frame.astype({"case": str}))}
        yield kind, name, "no case column", {name: parquet_bytes(frame.drop(columns="case"))}
    frame = pd.read_parquet(io.BytesIO(store[f"{STORE}/{cases}"]))
    texty = parquet_bytes(frame.astype({"rms_error": str}))
    yield "cases", cases, "rms_error as text", {cases: texty}
    yield "cases", cases, "error = 2.0", {cases: parquet_bytes(frame.assign(error=2.0))}
    yield "cases-rows", cases, "no row", {cases: parquet_bytes(frame.iloc[:0])}
    twice = pd.concat([frame, frame.iloc[:1]], ignore_index=True)
    yield "cases-rows", cases, "case 0 twice", {cases: parquet_bytes(twice)}
    yield "part", "timeseries", "a file", {"timeseries": b"a file"}
    for stray in ("case-abc.parquet", "case-1.parquet", "case--00001.parquet"):
        stray = f"timeseries/{stray}"
        yield "stray-part", stray, "a stray part", {stray: store[f"{STORE}/{part}"]}
    for bad in (b"[1, 2]", b"{", b"", b"<dir>", b'"a string"', b"\xff\xfe{}"):
        yield (
            "run-json",
            "run.json",
            "a folder" if bad == b"<dir>" else repr(bad),
            {"run.json": bad},
        )
    info = json.loads(store[f"{STORE}/run.json"])
    for key, value in (("started_at", 5), ("ehcli_command", "ehcli run"), ("run_id", [1])):
        bad = json.dumps({**info, key: value}).encode()
        yield "run-json-fields", "run.json", f"{key} = {value!r}", {"run.json": bad}
    for bad in (b"", b"[experiment\n", b"# \xe9\n", b"<dir>", b"a = 1\na = 2\n"):
        label = "a folder" if bad == b"<dir>" else repr(bad)
        yield "experiment", "experiment.toml", label, {"experiment.toml": bad}


def damaged_store_mutations(rng: random.Random) -> Iterator[Mutation]:
    """About 200 damaged run folders through every reader (``store-*``: issue 26 item 5).

    One file of a sound run (:func:`good_store`) torn, emptied, of another
    schema or types, a folder, or a stray part beside them; each reader of
    that file must refuse it in one line naming it (exit 2, nothing written).
    """
    store = good_store()
    for read, named, damage, replaced in _damages(store, rng):
        files = dict(store)
        for name, data in replaced.items():
            files = {k: v for k, v in files.items() if not k.startswith(f"{STORE}/{name}/")}
            files[f"{STORE}/{name}"] = data
        label = f"{named}: {damage}"
        for reader in READ_BY[read]:
            command, target, *extra = reader_args(reader)
            yield Mutation(
                f"store-{read}",
                f"{reader}: {label}",
                files,
                target,
                [f"{STORE}/{named}"],
                command,
                extra,
            )


# -- running them -----------------------------------------------------------------------------


def _limits() -> None:
    """In the child: at most MEMORY of address space and TIMEOUT of CPU."""
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))
    cpu = math.ceil(TIMEOUT) + 1
    resource.setrlimit(resource.RLIMIT_CPU, (cpu, cpu))


def _write(folder: Path, files: dict[str, bytes]) -> None:
    for name, data in files.items():
        if "\0" in name or len(name) > 255 or name.startswith("/") or ".." in name:
            continue  # paths the file system refuses: the experiment names them
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)  # a damaged store's run/timeseries/
        if data == b"<dir>":
            path.mkdir()
        elif data == b"<fifo>":
            os.mkfifo(path)
        elif data.startswith(b"<sparse "):  # sparse(): holes, no disk spent
            with path.open("wb") as handle:
                handle.truncate(int(data[8:-1]))
        else:
            path.write_bytes(data)


def check(mutation: Mutation, root: Path, index: int) -> str | None:
    """Run the CLI on one mutation; what went wrong, or None."""
    folder = root / f"m{index:04d}"
    folder.mkdir()
    _write(folder, mutation.files)
    before = sorted(p.name for p in folder.iterdir())
    command = [
        sys.executable,
        "-m",
        "ehcli",
        mutation.command,
        mutation.target,
        *mutation.extra_args,
    ]
    env = {**os.environ, "EHCLI_PROGRESS_INTERVAL": "3600", "PYTHONWARNINGS": "default"}
    try:
        result = subprocess.run(
            command, cwd=folder, capture_output=True, timeout=HANG, preexec_fn=_limits, env=env
        )
    except subprocess.TimeoutExpired:
        return f"hung: no answer in {HANG:g} s of wall time"
    if result.returncode in (-signal.SIGXCPU, -signal.SIGKILL):
        return f"over {TIMEOUT:g} s of CPU time (RLIMIT_CPU)"
    stderr = result.stderr.decode("utf-8", "replace")
    lines = stderr.strip().splitlines()
    after = sorted(p.name for p in folder.iterdir())
    problems = []
    if result.returncode != 2:
        problems.append(f"exit {result.returncode}")
    if "Traceback" in stderr or "Traceback" in result.stdout.decode("utf-8", "replace"):
        problems.append("a traceback")
    if len(lines) != 1:
        problems.append(f"{len(lines)} lines on stderr")
    elif not lines[0].startswith("error: "):
        problems.append("not an error line")
    else:
        missing = [f for f in mutation.fragments if f not in lines[0]]
        if missing:
            problems.append(f"the line does not name {missing}")
    if after != before:
        problems.append(f"wrote {sorted(set(after) - set(before))}")
    if not problems:
        return None
    return "; ".join(problems) + f": {stderr.strip()[:300]!r}"


def _ignored_by_run(mutation: Mutation) -> bool:
    """Whether the mutation is of a table ``ehcli run`` ignores (``[tune]``, ``[identify]``)."""
    key = mutation.label.partition(": ")[2]  # "<file>: <dotted key> = <value>", "... [table]"
    return key.startswith(("tune.", "identify.", "[tune", "[identify"))


def generate(seed: int) -> list[Mutation]:
    """Every mutation, in a fixed order for ``seed``; a seeded tenth given to ``run``."""
    rng = random.Random(seed)
    mutations = [
        *experiment_mutations(rng),
        *recording_mutations(rng),
        *input_fault_mutations(rng),
    ]
    for mutation in mutations:
        # (a [tune] or [identify] table is validate's to check: ehcli run ignores it)
        if rng.random() < 0.1 and not _ignored_by_run(mutation):
            mutation.command = "run"
    mutations += damaged_store_mutations(random.Random(seed))  # each its own reader already
    return mutations


def seeded_sample(mutations: list[Mutation], n: int, seed: int) -> list[Mutation]:
    """``n`` of ``mutations``, seeded: one of every kind first (while ``n`` allows), the rest
    drawn from all the others, so that a small sample still has every family in it."""
    rng = random.Random(seed)
    kinds: dict[str, list[int]] = {}
    for i, mutation in enumerate(mutations):
        kinds.setdefault(mutation.kind, []).append(i)
    first = [rng.choice(indices) for indices in kinds.values()][:n]
    rest = sorted(set(range(len(mutations))) - set(first))
    chosen = first + rng.sample(rest, min(n - len(first), len(rest)))
    return [mutations[i] for i in chosen]


def run_all(
    mutations: list[Mutation], jobs: int, report: Callable[[str], None] = print
) -> tuple[collections.Counter[str], list[tuple[Mutation, str]]]:
    """Check every mutation on ``jobs`` processes; the counts per kind and the failures."""
    counts: collections.Counter[str] = collections.Counter()
    failures: list[tuple[Mutation, str]] = []
    with tempfile.TemporaryDirectory(prefix="ehcli-fuzz-") as tmp:
        root = Path(tmp)
        with concurrent.futures.ThreadPoolExecutor(jobs) as pool:
            futures = {pool.submit(check, m, root, i): m for i, m in enumerate(mutations)}
            for future in concurrent.futures.as_completed(futures):
                mutation = futures[future]
                counts[mutation.kind] += 1
                problem = future.result()
                if problem is not None:
                    failures.append((mutation, problem))
                    report(f"FAIL {mutation.kind} [{mutation.command}] {mutation.label}: {problem}")
    return counts, failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=16)
    parser.add_argument("--sample", type=int, default=0, help="a seeded sample of this many")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 2)
    args = parser.parse_args(argv)
    mutations = generate(args.seed)
    if args.sample:
        mutations = seeded_sample(mutations, args.sample, args.seed)
    experiments = sum(1 for m in mutations if not m.kind.startswith("rec-"))
    print(
        f"fuzz: {len(mutations)} bad inputs ({experiments} experiment files, "
        f"{len(mutations) - experiments} recordings), {sum(m.command == 'run' for m in mutations)} "
        f"through run, {args.jobs} at a time"
    )
    counts, failures = run_all(mutations, args.jobs)
    for kind, count in sorted(counts.items()):
        failed = sum(1 for m, _ in failures if m.kind == kind)
        print(f"  {kind:16} {count:4d} checked, {failed} failed")
    print(f"fuzz: {len(mutations) - len(failures)} of {len(mutations)} refused cleanly")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
