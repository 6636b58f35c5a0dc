"""No symbolic link is followed where the store writes (issue 26 item 3).

``ln -s ../victim results/.x.partial; ehcli run base.toml --out results/x``
emptied ``victim/`` and filled it with the run. Now the staging folder, the
folders in it, the history and the lock file are refused when they are
links, before anything is written, and a temporary file is made under a
new, unpredictable name (``O_EXCL``), so a link planted at its name is
never written through.
"""

import json
import os
import stat
from pathlib import Path

import pandas as pd
import pytest

from ehcli.errors import UserError
from ehcli.store import RunWriter, atomic_write_bytes, write_parquet
from tests.conftest import base_experiment


def _victim(tmp_path: Path) -> tuple[Path, dict[str, bytes]]:
    """A folder of someone's files, and what they hold."""
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "thesis.tex").write_bytes(b"six years")
    (victim / "data.csv").write_bytes(b"t,x\n0,1\n")
    return victim, _contents(victim)


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_the_issues_symlinked_staging_folder_is_refused_with_the_target_untouched(
    write_experiment, cli, tmp_path
):
    victim, before = _victim(tmp_path)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / ".x.partial").symlink_to("../victim")
    path = write_experiment(base_experiment(experiment={"duration": 0.05}), "base.toml")
    result = cli("run", path, "--out", "results/x")
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "results/.x.partial: is a symbolic link" in lines[0], lines
    assert _contents(victim) == before
    assert not (tmp_path / "results" / "x").exists()
    assert os.path.islink(tmp_path / "results" / ".x.partial")  # the user's link, kept


def test_a_dangling_link_at_the_staging_folder_is_refused_and_nothing_made(tmp_path):
    (tmp_path / ".x.partial").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(UserError, match=r"\.x\.partial: is a symbolic link"):
        RunWriter(tmp_path / "x", "id")
    assert not (tmp_path / "elsewhere").exists()


def test_a_linked_history_is_refused_before_the_run_writes(tmp_path):
    victim, before = _victim(tmp_path)
    (tmp_path / "x.history").symlink_to(victim)
    with pytest.raises(UserError, match=r"x\.history: is a symbolic link"):
        RunWriter(tmp_path / "x", "id")
    assert _contents(victim) == before
    assert not (tmp_path / ".x.partial").exists()  # nothing left behind


def test_a_linked_lock_file_is_never_opened(tmp_path):
    victim, before = _victim(tmp_path)
    staging = tmp_path / ".x.partial"
    staging.mkdir()
    (staging / "lock").symlink_to(victim / "thesis.tex")
    with pytest.raises(UserError, match="symbolic link"):
        RunWriter(tmp_path / "x", "id")
    assert _contents(victim) == before


@pytest.mark.parametrize("inner", ["timeseries", "rows"])
def test_a_link_inside_a_resumed_staging_folder_is_refused(tmp_path, inner):
    victim, before = _victim(tmp_path)
    staging = tmp_path / ".x.partial"
    staging.mkdir()
    (staging / "meta.json").write_text(json.dumps({"identity": "id"}))
    (staging / inner).symlink_to(victim)
    with pytest.raises(UserError, match=f"{inner}: is a symbolic link"):
        RunWriter(tmp_path / "x", "id", resume=True)
    assert _contents(victim) == before


def test_a_link_at_a_temporary_name_is_not_written_through(tmp_path):
    victim, before = _victim(tmp_path)
    # the names the temporaries had: .<name>.tmp
    (tmp_path / ".run.json.tmp").symlink_to(victim / "thesis.tex")
    (tmp_path / ".cases.parquet.tmp").symlink_to(victim / "data.csv")
    atomic_write_bytes(tmp_path / "run.json", b"{}")
    write_parquet(pd.DataFrame({"case": [0]}), tmp_path / "cases.parquet", {})
    assert _contents(victim) == before
    assert (tmp_path / "run.json").read_bytes() == b"{}" and not (
        tmp_path / "run.json"
    ).is_symlink()
    assert pd.read_parquet(tmp_path / "cases.parquet")["case"].tolist() == [0]


def test_temporaries_have_unpredictable_names_and_the_usual_mode(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace

    def spy(source, target):
        seen.append(Path(source).name)
        real_replace(source, target)

    monkeypatch.setattr(os, "replace", spy)
    atomic_write_bytes(tmp_path / "a.json", b"1")
    atomic_write_bytes(tmp_path / "a.json", b"2")
    assert len(set(seen)) == 2 and all(n.startswith(".a.json.") for n in seen), seen
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_ehcli_new_and_identifys_written_files_go_through_no_planted_link(tmp_path, cli):
    # their temporaries had predictable names (.NAME.new, .NAME.tmp), written through a link
    victim = tmp_path / "victim.txt"
    victim.write_text("keep me")
    (tmp_path / ".e.toml.new").symlink_to(victim)
    result = cli("new", "e.toml")
    assert result.exit_code == 0, result.output
    assert victim.read_text() == "keep me" and (tmp_path / "e.toml").is_file()
    from ehcli.identify.cli import write_text

    (tmp_path / ".p.toml.tmp").symlink_to(victim)
    write_text(tmp_path / "p.toml", "x = 1\n", "--write-toml")
    assert victim.read_text() == "keep me" and (tmp_path / "p.toml").read_text() == "x = 1\n"
