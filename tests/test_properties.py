"""Property tests (hypothesis): generated and mutated experiment and replay files.

Whatever the input, ehcli never shows a traceback, never exits 0 on invalid
input, never writes outside the results folder, and never runs code from a
TOML value. The outcomes are tallied and printed at the end (pytest -s).
"""

import atexit
import collections
import string
import tomllib

import tomli_w
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehcli.cli import main

OUTCOMES = collections.Counter()
atexit.register(lambda: OUTCOMES and print(f"\nproperty-test outcomes: {dict(OUTCOMES)}"))
SETTINGS = settings(max_examples=60, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

CONTROLLERS = ["alleyne-c2", "alleyne-c1", "alleyne-full", "pi", "open-loop"]
FRICTION = ["none", "coulomb", "karnopp-stribeck", "lugre"]


def valid_documents():
    return st.fixed_dictionaries({
        "experiment": st.fixed_dictionaries({
            "name": st.from_regex(r"[A-Za-z0-9][A-Za-z0-9._-]{0,12}", fullmatch=True),
            "duration": st.floats(0.005, 0.03),
            "substeps": st.integers(1, 12),
            "seed": st.integers(0, 2**31)}),
        "friction": st.fixed_dictionaries({"model": st.sampled_from(FRICTION)}),
        "sensors": st.fixed_dictionaries({"position_noise": st.floats(0, 1e-5),
                                          "pressure_noise": st.floats(0, 1e5)}),
        "reference": st.fixed_dictionaries({
            "kind": st.sampled_from(["constant", "sine", "square", "step"]),
            "offset": st.floats(-2000, 2000), "amplitude": st.floats(0, 500),
            "frequency": st.floats(0, 20)}),
        "controller": st.fixed_dictionaries({"model": st.sampled_from(CONTROLLERS)}),
    })


JUNK = st.one_of(st.text(max_size=8), st.floats(allow_nan=False), st.integers(-10**6, 10**6),
                 st.booleans(), st.lists(st.integers(), max_size=3),
                 st.just("__import__('os').system('touch pwned')"))


@st.composite
def mutated_documents(draw):
    doc = draw(valid_documents())
    table = draw(st.sampled_from(sorted(doc)))
    action = draw(st.sampled_from(["unknown key", "wrong value", "drop table", "unknown table"]))
    if action == "unknown key":
        doc[table][draw(st.text(string.ascii_lowercase, min_size=3, max_size=8)) + "_x"] = (
            draw(JUNK))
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
@given(name=st.sampled_from(["../escape", "/abs/path", "a/b", ".hidden", "..", "~user",
                             "a\\b", "ok/../../x", "C:evil"]) | st.text(max_size=20))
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


CSV_CELLS = st.one_of(st.floats(allow_nan=True, allow_infinity=False, width=32),
                      st.text(alphabet="0123456789.-eNa ", max_size=5), st.just(""))


@SETTINGS
@given(rows=st.lists(st.tuples(CSV_CELLS, CSV_CELLS, CSV_CELLS), max_size=30),
       header=st.sampled_from(["t,x,p", "t,x", "time,x,p", ""]))
def test_generated_replay_files_never_give_a_traceback(tmp_path, monkeypatch, rows, header):
    monkeypatch.chdir(tmp_path)
    lines = [header] + [",".join(map(str, r)) for r in rows]
    (tmp_path / "rec.csv").write_text("\n".join(lines))
    doc = {"experiment": {"name": "rp", "source": "replay", "sample_rate": 1000.0},
           "replay": {"file": "rec.csv", "time": {"column": "t"}, "position": {"column": "x"},
                      "p_load": {"column": "p"}},
           "controller": {"model": "alleyne-c2"}, "metrics": {"start": 0.0}}
    path = tmp_path / "rp.toml"
    path.write_text(tomli_w.dumps(doc))
    result = invoke(tmp_path, "run", path, "--out", tmp_path / "out")
    assert_clean(result)
    OUTCOMES[f"replay file -> exit {result.exit_code}"] += 1
    if result.exit_code == 2:
        assert not (tmp_path / "out").exists()
