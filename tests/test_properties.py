"""Property tests (hypothesis): generated and mutated experiment and replay files.

Whatever the input, ehcli never shows a traceback, never exits 0 on invalid
input, never writes outside the results folder, and never runs code from a
TOML value. The outcomes are tallied and printed at the end (pytest -s).
"""

import atexit
import collections
import string
import tempfile
import tomllib
from pathlib import Path

import pytest
import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehcli.cli import main

OUTCOMES = collections.Counter()
atexit.register(lambda: OUTCOMES and print(f"\nproperty-test outcomes: {dict(OUTCOMES)}"))
SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

CONTROLLERS = ["alleyne-c2", "alleyne-c1", "alleyne-full", "pi", "open-loop"]
FRICTION = ["none", "coulomb", "karnopp-stribeck", "lugre"]


def valid_documents():
    return st.fixed_dictionaries(
        {
            "experiment": st.fixed_dictionaries(
                {
                    "name": st.from_regex(r"[A-Za-z0-9][A-Za-z0-9._-]{0,12}", fullmatch=True),
                    "duration": st.floats(0.005, 0.03),
                    "substeps": st.integers(1, 12),
                    "seed": st.integers(0, 2**31),
                }
            ),
            "friction": st.fixed_dictionaries({"model": st.sampled_from(FRICTION)}),
            "sensors": st.fixed_dictionaries(
                {"position_noise": st.floats(0, 1e-5), "pressure_noise": st.floats(0, 1e5)}
            ),
            "reference": st.fixed_dictionaries(
                {
                    "kind": st.sampled_from(["constant", "sine", "square", "step"]),
                    "offset": st.floats(-2000, 2000),
                    "amplitude": st.floats(0, 500),
                    "frequency": st.floats(0, 20),
                }
            ),
            "controller": st.fixed_dictionaries({"model": st.sampled_from(CONTROLLERS)}),
        }
    )


JUNK = st.one_of(
    st.text(max_size=8),
    st.floats(allow_nan=False),
    st.integers(-(10**6), 10**6),
    st.booleans(),
    st.lists(st.integers(), max_size=3),
    st.just("__import__('os').system('touch pwned')"),
)


@st.composite
def mutated_documents(draw):
    doc = draw(valid_documents())
    table = draw(st.sampled_from(sorted(doc)))
    action = draw(st.sampled_from(["unknown key", "wrong value", "drop table", "unknown table"]))
    if action == "unknown key":
        doc[table][draw(st.text(string.ascii_lowercase, min_size=3, max_size=8)) + "_x"] = draw(
            JUNK
        )
    elif action == "wrong value":
        key = draw(st.sampled_from(sorted(doc[table])))
        doc[table][key] = draw(JUNK)
    elif action == "drop table":
        for required in ("experiment", "controller"):
            doc.pop(required, None) if table == required else None
        doc.pop("controller", None) if table not in ("experiment", "controller") else None
    else:
        doc[draw(st.text(string.ascii_lowercase, min_size=3, max_size=8)) + "_t"] = {"a": 1}
    return doc, action


def invoke(tmp_path, *args):
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def assert_clean(result):
    assert "Traceback" not in (result.output + result.stderr)
    assert result.exit_code in (0, 1, 2)
    if result.exit_code == 2:
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr


@SETTINGS
@given(doc=valid_documents())
def test_valid_files_run_cleanly(tmp_path, monkeypatch, doc):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "valid.toml"
    path.write_text(tomli_w.dumps(doc))
    result = invoke(tmp_path, "run", path, "--out", tmp_path / "out")
    assert_clean(result)
    OUTCOMES[f"valid -> exit {result.exit_code}"] += 1
    assert result.exit_code in (0, 1), result.stderr


@SETTINGS
@given(case=mutated_documents())
def test_mutated_files_never_pass_silently(tmp_path, monkeypatch, case):
    doc, action = case
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "mutated.toml"
    path.write_text(tomli_w.dumps(doc))
    result = invoke(tmp_path, "validate", path)
    assert_clean(result)
    OUTCOMES[f"mutated ({action}) -> exit {result.exit_code}"] += 1
    if action in ("unknown key", "unknown table", "drop table"):
        assert result.exit_code == 2
    assert not (tmp_path / "pwned").exists()


@SETTINGS
@given(text=st.text(max_size=300))
def test_arbitrary_text_is_never_a_traceback(tmp_path, monkeypatch, text):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "garbage.toml"
    path.write_text(text)
    result = invoke(tmp_path, "validate", path)
    assert_clean(result)
    try:
        tomllib.loads(text)
        parsed = True
    except tomllib.TOMLDecodeError:
        parsed = False
    OUTCOMES[f"text (TOML {'ok' if parsed else 'invalid'}) -> exit {result.exit_code}"] += 1
    assert result.exit_code == 2


@SETTINGS
@given(
    name=st.sampled_from(
        ["../escape", "/abs/path", "a/b", ".hidden", "..", "~user", "a\\b", "ok/../../x", "C:evil"]
    )
    | st.text(max_size=20)
)
def test_names_cannot_leave_the_results_folder(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    doc = {"experiment": {"name": name, "duration": 0.005}, "controller": {"model": "pi"}}
    path = tmp_path / "n.toml"
    path.write_text(tomli_w.dumps(doc))
    result = invoke(tmp_path, "run", path)
    assert_clean(result)
    OUTCOMES[f"name -> exit {result.exit_code}"] += 1
    written = [p for p in tmp_path.rglob("*") if p.is_file() and p.name != "n.toml"]
    assert all((tmp_path / "results") in p.parents for p in written), written
    if result.exit_code == 0:
        assert (tmp_path / "results" / name).is_dir()


CSV_CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=False, width=32),
    st.text(alphabet="0123456789.-eNa ", max_size=5),
    st.just(""),
)
#: Cells that no reader takes for a number, nor for a missing value.
NON_NUMERIC = ["abc", "1.2.3", "12mm", "?", "--", "x1", "0x1F"]
#: The defects of an invalid recording, and what the one line of the error must say.
DEFECTS = [
    "time backwards",
    "time missing",
    "non-numeric",
    "no column",
    "too few rows",
    "empty file",
    "time too long",
    "time not finite",
]


@st.composite
def recordings(draw, kinds=("valid", "invalid", "junk"), defects=tuple(DEFECTS)):
    """A replay file, its ``[replay]`` table, and what ``ehcli run`` must do with it.

    Returns ``(kind, defect, name, text, replay, expect)``: kind ``valid`` (exit 0;
    ``expect`` is the number of controller samples, 1000 Hz over the recording's
    span), ``invalid`` (one of ``defects``; exit 2, ``expect`` the fragments its one
    line must hold) or ``junk`` (arbitrary cells: never a traceback).
    """
    kind = draw(st.sampled_from(kinds))
    delimiter, name = draw(st.sampled_from([(",", "rec.csv"), ("\t", "rec.tsv")]))
    if kind == "junk":
        rows = draw(st.lists(st.tuples(CSV_CELLS, CSV_CELLS, CSV_CELLS), max_size=30))
        header = draw(st.sampled_from(["t,x,p", "t,x", "time,x,p", ""]))
        text = "\n".join([header] + [",".join(map(str, r)) for r in rows])
        replay = {"time": {"column": "t"}, "position": {"column": "x"}, "p_load": {"column": "p"}}
        return kind, None, "rec.csv", text, {"file": "rec.csv", **replay}, None
    defect = draw(st.sampled_from(defects)) if kind == "invalid" else None
    clock = draw(st.sampled_from(["s", "ms", "index"] if kind == "valid" else ["s", "ms"]))
    rate = draw(st.sampled_from([250, 500, 1000, 2000])) if clock == "index" else None
    # at least two rows, spanning at least one controller period (1 ms): a shorter
    # recording is a run of one sample, refused by [metrics] start
    n = draw(st.integers(3 if rate == 2000 else 2, 25))
    # time on a 0.1 ms tick, strictly increasing; in s, in ms, or from the row index
    ticks = [draw(st.integers(0, 10_000))]
    for _ in range(n - 1):
        ticks.append(ticks[-1] + draw(st.integers(1, 50)))
    ticks[-1] = max(ticks[-1], ticks[0] + 10)
    columns, replay = {}, {}
    if clock == "index":
        replay["sample_rate"] = float(rate)
        samples = (n - 1) * 1000 // rate + 1
    else:
        per_second = 1.0 if clock == "s" else 1e3  # the column's units in a second
        unit = 1e-4 * per_second  # one tick in the column's units
        columns["t"] = [repr(k * unit) for k in ticks]
        replay["time"] = {"column": "t"} if clock == "s" else {"column": "t", "scale": 1e-3}
        samples = (ticks[-1] - ticks[0]) // 10 + 1
    cell = st.floats(-0.05, 0.05).map(repr) | st.just("")  # an empty cell is a missing value
    columns["x"] = [draw(cell) for _ in range(n)]
    replay["position"] = {"column": "x"}
    if draw(st.booleans()):
        columns["p"] = [repr(draw(st.floats(-1e7, 1e7))) for _ in range(n)]
        replay["p_load"] = {"column": "p"}
    else:
        for side in ("pa", "pb"):
            columns[side] = [repr(draw(st.floats(0.0, 2e7))) for _ in range(n)]
        replay["p1"], replay["p2"] = {"column": "pa"}, {"column": "pb"}
    if draw(st.booleans()):  # a column the table does not map: never read
        columns["note"] = [draw(st.text(string.ascii_letters, max_size=6)) for _ in range(n)]
    order = draw(st.permutations(sorted(columns)))
    expect = samples
    if kind == "invalid":
        row = draw(st.integers(1, n))  # 1-based data row
        if defect == "time backwards":
            row = max(row, 2)
            back = draw(st.integers(0, 20))
            columns["t"][row - 1] = repr((ticks[row - 2] - back) * unit)
            expect = [
                f"column 't' ([replay] time): time "
                f"{'repeats' if back == 0 else 'goes backwards'} at data row {row}"
            ]
        elif defect == "time missing":
            columns["t"][row - 1] = ""
            expect = ["column 't' ([replay] time): missing times"]
        elif defect == "non-numeric":
            mapped = {m["column"]: key for key, m in replay.items() if isinstance(m, dict)}
            column = draw(st.sampled_from(sorted(mapped)))
            token = draw(st.sampled_from(NON_NUMERIC))
            columns[column][row - 1] = token
            expect = [
                f"column '{column}' ([replay] {mapped[column]}): non-numeric value "
                f"'{token}' in data row {row}"
            ]
        elif defect == "no column":
            mapped = {m["column"]: key for key, m in replay.items() if isinstance(m, dict)}
            column = draw(st.sampled_from(sorted(mapped)))
            columns[column.upper()] = columns.pop(column)
            order = [c.upper() if c == column else c for c in order]
            expect = [f"[replay] {mapped[column]}: no column '{column}'"]
        elif defect == "too few rows":
            keep = draw(st.integers(0, 1))
            columns = {c: v[:keep] for c, v in columns.items()}
            expect = [f"{keep} data row(s); a replay needs at least two"]
        elif defect == "time too long":  # a corrupt last timestamp
            columns["t"][-1] = repr((ticks[-2] * 1e-4 + 1e6) * per_second)
            expect = ["[replay] time (t): the recording spans"]
        elif defect == "time not finite":
            first = draw(st.booleans())
            columns["t"][0 if first else -1] = "-inf" if first else "inf"
            expect = ["[replay] time: non-finite times"]
        if defect == "empty file":
            text = ""
            expect = ["the file is empty"]
        else:
            text = "\n".join(
                [delimiter.join(order)]
                + [
                    delimiter.join(columns[c][i] for c in order)
                    for i in range(len(columns[order[0]]))
                ]
            )
    else:
        text = "\n".join(
            [delimiter.join(order)]
            + [delimiter.join(columns[c][i] for c in order) for i in range(n)]
        )
    return kind, defect, name, text, {"file": name, **replay}, expect


def run_recording(tmp_path, recording):
    """``ehcli run`` on a generated recording, in a fresh folder; checks its outcome."""
    kind, defect, name, text, replay, expect = recording
    folder = Path(tempfile.mkdtemp(dir=tmp_path))
    (folder / name).write_text(text)
    doc = {
        "experiment": {"name": "rp", "source": "replay", "sample_rate": 1000.0},
        "replay": replay,
        "controller": {"model": "alleyne-c2"},
        "metrics": {"start": 0.0},
    }
    path = folder / "rp.toml"
    path.write_text(tomli_w.dumps(doc))
    result = invoke(tmp_path, "run", path, "--out", folder / "out")
    assert_clean(result)
    OUTCOMES[f"replay file ({defect or kind}) -> exit {result.exit_code}"] += 1
    recording_file = str((folder / name).resolve())
    if kind == "valid":
        assert result.exit_code == 0, (text, result.stderr)
        assert f"({expect} samples at 1000 Hz" in result.output, result.output
        assert (folder / "out" / "cases.parquet").is_file()
    elif kind == "invalid":
        assert result.exit_code == 2, (text, result.output)
        line = result.stderr.strip()
        assert line.startswith(f"error: {recording_file}: "), line
        assert all(fragment in line for fragment in expect), (expect, line)
    if result.exit_code == 2:
        assert recording_file in result.stderr, result.stderr
        assert not (folder / "out").exists()
    return kind


def test_generated_replay_files_run_or_name_the_file_and_column(tmp_path, monkeypatch):
    """Valid recordings run to exit 0; a recording with one defect exits 2 with one line
    naming the file and the column; arbitrary cells never give a traceback. Both the
    valid and the invalid path must be taken over the run."""
    monkeypatch.chdir(tmp_path)
    seen = collections.Counter()

    @SETTINGS
    @given(recording=recordings())
    def check(recording):
        seen[run_recording(tmp_path, recording)] += 1

    check()
    assert seen["valid"] > 0 and seen["invalid"] > 0, seen


@pytest.mark.parametrize("defect", DEFECTS)
def test_each_replay_defect_names_the_file_and_column(tmp_path, monkeypatch, defect):
    """Every defect, every run (the mixed generator above may leave one out)."""
    monkeypatch.chdir(tmp_path)

    @settings(SETTINGS, max_examples=8)
    @given(recording=recordings(kinds=("invalid",), defects=(defect,)))
    def check(recording):
        assert run_recording(tmp_path, recording) == "invalid"

    check()
