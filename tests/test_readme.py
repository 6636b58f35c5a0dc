"""The README's code runs as written (issue 27 item 6).

Every shell and Python block of README.md, and the blocks of docs/*.md
marked ``<!-- readme-test: run -->``, runs in order on a fresh store: a
temporary folder holding copies of ``experiments/``, ``data/`` and the
Makefile, no ``results/``. A shell line is a command: ``ehcli ...`` (or
``.venv/bin/ehcli ...``) runs in this process through click's runner (a
line's ``> file`` writes its output there), ``make TARGET`` runs the
target's recipe from the Makefile (``make -n``) the same way. A Python
block runs as a script in that folder, in this process too.

A block is kept short by a marker comment right above it (the README shows
none of them):

``<!-- readme-test: skip (why) -->``
    the block is not run (a diagram, a plugin's two files);
``<!-- readme-test: skip-line "make test" (why) -->``
    its lines starting so are not run (``make test`` is this suite);
``<!-- readme-test: append "--set tune.budget=10" to "tune" (why) -->``
    every ``ehcli`` line of the block whose arguments start so (``tune``,
    ``run experiments/sweeps/plant-monte-carlo.toml``; without ``to``:
    every line) gets these arguments last: a tuning of one generation on
    two conditions and one replicate instead of up to 400 evaluations on 24
    conditions x 4 replicates, a Monte Carlo of 30 plants instead of 300:
    the same commands, in the suite's time.

What is chosen to stay within the suite's five minutes: commands and Python
blocks run in-process (no interpreter, numpy and numba start-up per line,
about 1.5 s each); the tuning's evaluations and the Monte Carlo's draws are
capped by ``append``, and those two run on this process (``--jobs 1``: a
worker spawned from the suite's threaded process costs seconds to start,
and --jobs gives the same store, tests/test_sweeps.py); every other command
runs as written, on the shipped experiment files (their compiled loops make
a 10 s case take 0.05 s).
"""

from __future__ import annotations

import json
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from click.testing import CliRunner

from ehcli.cli import main
from tests.conftest import REPO

#: A block's first words that make it a shell block.
SHELL = ("make", "ehcli", ".venv/bin/ehcli")
_MARKER = re.compile(r"<!--\s*readme-test:\s*(?P<directives>.*?)\s*-->")
_DIRECTIVE = re.compile(
    r'(?P<verb>run|skip-line|skip|append)(?:\s+"(?P<arg>[^"]*)")?(?:\s+to\s+"(?P<to>[^"]*)")?'
)


@dataclass
class Block:
    """A code block of a markdown file: where, what kind, its text and its marker's say."""

    path: Path
    line: int
    text: str
    kind: str  # "shell", "python" or "other"
    run: bool = False  # marked to run (docs/*.md)
    skip: bool = False
    skip_lines: list[str] = field(default_factory=list)
    append: dict[str, list[str]] = field(default_factory=dict)  # args' start ("": any) -> args

    @property
    def where(self) -> str:
        shown = self.path.relative_to(REPO) if self.path.is_relative_to(REPO) else self.path
        return f"{shown}:{self.line}"


def _kind(lines: list[str], info: str = "") -> str:
    if info in ("sh", "bash", "shell", "console"):
        return "shell"
    if info in ("python", "py"):
        return "python"
    code = [line for line in lines if line.strip() and not line.lstrip().startswith("#")]
    if not code:
        return "other"
    if all(line.split()[0] in SHELL for line in code):
        return "shell"
    python = any(re.match(r"(import |from \w[\w.]* import )", line) for line in code)
    if python and not any(line.startswith("[") for line in code):
        return "python"
    return "other"


def _with_marker(block: Block, lines: list[str], before: int) -> Block:
    """The marker comment on the nearest non-blank line above the block, applied."""
    for line in reversed(lines[:before]):
        if not line.strip():
            continue
        found = _MARKER.search(line)
        if found is None:
            return block
        for directive in _DIRECTIVE.finditer(found["directives"]):
            verb, arg = directive["verb"], directive["arg"]
            if verb == "run":
                block.run = True
            elif verb == "skip":
                block.skip = True
            elif verb == "skip-line":
                block.skip_lines.append(arg or "")
            else:
                block.append[directive["to"] or ""] = shlex.split(arg or "")
        return block
    return block


def code_blocks(path: Path) -> list[Block]:
    """The code blocks of a markdown file: indented (4 spaces after a blank line) and fenced."""
    lines = path.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        line = lines[i]
        fence = re.match(r"\s*```(\w*)", line)
        if fence:
            end = next(j for j in range(i + 1, len(lines)) if lines[j].strip().startswith("```"))
            body = lines[i + 1 : end]
            blocks.append(
                _with_marker(Block(path, i + 2, "\n".join(body), _kind(body, fence[1])), lines, i)
            )
            i = end + 1
            continue
        if line.startswith("    ") and line.strip() and (i == 0 or not lines[i - 1].strip()):
            start, body = i, []
            while i < len(lines) and (lines[i].startswith("    ") or not lines[i].strip()):
                body.append(lines[i][4:])
                i += 1
            while body and not body[-1].strip():
                body.pop()
            blocks.append(
                _with_marker(Block(path, start + 1, "\n".join(body), _kind(body)), lines, start)
            )
            continue
        i += 1
    return blocks


@pytest.fixture
def fresh_store(tmp_path, monkeypatch):
    """A folder as a fresh clone has it, with the venv: experiments, data, Makefile."""
    for name in ("experiments", "data"):
        shutil.copytree(REPO / name, tmp_path / name)
    shutil.copy(REPO / "Makefile", tmp_path / "Makefile")
    (tmp_path / ".venv").symlink_to(Path(sys.executable).parents[1])
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _recipe(target: str, folder: Path) -> list[str]:
    """The commands ``make TARGET`` runs (the venv taken as set up)."""
    out = subprocess.run(
        ["make", "-n", "-s", "-o", ".venv/.installed", target],
        cwd=folder,
        capture_output=True,
        text=True,
        check=True,
    )
    return [line for line in out.stdout.splitlines() if line.strip()]


def _run_shell_line(line: str, block: Block, folder: Path) -> None:
    words = shlex.split(line, comments=True)
    if not words:
        return
    if words[0] == "make":
        for command in _recipe(words[1], folder):
            _run_shell_line(command, block, folder)
        return
    if words[0] not in ("ehcli", ".venv/bin/ehcli"):
        raise AssertionError(f"{block.where}: {line!r}: not a command this test runs")
    redirect = None
    if ">" in words:
        at = words.index(">")
        words, redirect = words[:at], words[at + 1]
    args = words[1:]
    for start, extra in block.append.items():
        if " ".join(args).startswith(start):
            args += extra
    result = CliRunner().invoke(main, args, catch_exceptions=False)
    assert result.exit_code == 0, (
        f"{block.where}: `{line}` exited {result.exit_code}:\n{result.output}\n{result.stderr}"
    )
    if redirect is not None:
        (folder / redirect).write_text(result.stdout, encoding="utf-8")


def _run(block: Block, folder: Path) -> None:
    if block.kind == "shell":
        for line in block.text.splitlines():
            if line.strip() and not any(line.startswith(s) for s in block.skip_lines):
                _run_shell_line(line, block, folder)
        return
    code = compile(block.text, block.where, "exec")
    try:
        exec(code, {"__name__": "__readme__"})  # noqa: S102 -- the README's own code
    except Exception as exc:
        raise AssertionError(f"{block.where}: the Python block raised {exc!r}") from exc
    finally:
        import matplotlib.pyplot as plt

        plt.close("all")


def test_every_shell_and_python_block_of_the_readme_runs(fresh_store):
    blocks = [b for b in code_blocks(REPO / "README.md") if b.kind != "other" and not b.skip]
    assert len(blocks) >= 6, [b.where for b in blocks]
    for block in blocks:
        _run(block, fresh_store)
    # the store the quickstart promises
    assert (fresh_store / "results" / "fig14-c2" / "cases.parquet").is_file()
    assert (fresh_store / "results" / "compare-models" / "plot.png").stat().st_size > 10_000


def test_the_marked_blocks_of_the_docs_run(fresh_store):
    marked = [b for doc in sorted((REPO / "docs").glob("*.md")) for b in code_blocks(doc) if b.run]
    assert marked, "docs/*.md mark the blocks this test runs"
    for block in marked:
        assert block.kind in ("shell", "python"), f"{block.where}: marked but not shell or Python"
        _run(block, fresh_store)
    # docs/plugins.md's: the schema, saved as the editor's directive names it
    schema = json.loads((fresh_store / "experiment.schema.json").read_text())
    assert "controller" in schema["properties"]


def test_blocks_are_found_and_told_apart(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text(
        "Text\n\n    ehcli validate a.toml\n    make run   # comment\n\nmore\n\n"
        "<!-- readme-test: skip (a diagram) -->\n\n    import ehcli\n\ntext\n\n"
        "    [experiment]\n    name = 'x'\n\n"
        '<!-- readme-test: append "--set tune.budget=20" to "tune"; skip-line "make test" -->\n'
        "```bash\nehcli tune t.toml\n```\n"
    )
    blocks = code_blocks(doc)
    assert [(b.line, b.kind, b.skip) for b in blocks] == [
        (3, "shell", False),
        (10, "python", True),
        (14, "other", False),
        (19, "shell", False),
    ]
    assert blocks[3].append == {"tune": ["--set", "tune.budget=20"]}
    assert blocks[3].skip_lines == ["make test"]
