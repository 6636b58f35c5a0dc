"""What run.json says about where a run came from: code, experiment, data, libraries.

- the code that ran: ehcli's and each plugin's version, and, where it sits in
  a git checkout (an editable install), that checkout's commit and whether
  the package's files differ from it (``dirty``);
- the experiment's repository: commit and dirty flag, where the file is in one;
- a replayed recording: its SHA-256;
- the versions of the libraries, and of the optional engines used (Dask).
"""

from __future__ import annotations

import hashlib
import platform
import subprocess
from collections.abc import Sequence
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

__all__ = ["file_sha256", "git_commit", "library_versions", "origin", "source_state"]

_LIBRARIES = ["numpy", "scipy", "numba", "pandas", "pyarrow", "pydantic", "filterpy"]
_ENGINES = {"dask": ["dask", "distributed"]}


def _git(folder: Path, *args: str) -> str | None:
    """``git -C folder ARGS``'s output, or None (no git, not a repository, an error)."""
    try:
        out = subprocess.run(
            ["git", "-C", str(folder), *args], capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout if out.returncode == 0 else None


def git_commit(folder: Path) -> str | None:
    """The commit checked out in the repository holding ``folder`` (None outside one)."""
    out = _git(folder, "rev-parse", "HEAD")
    return out.strip() or None if out is not None else None


def source_state(path: Path, whole_repository: bool = False) -> dict[str, Any] | None:
    """``{"commit", "dirty"}`` of the git checkout holding ``path``, or None outside one.

    Parameters
    ----------
    path : Path
        A package's folder, or an experiment file's.
    whole_repository : bool
        Dirty when anything tracked in the repository differs from the commit;
        else only what is under ``path`` (a package's own files).
    """
    folder = path if path.is_dir() else path.parent
    commit = git_commit(folder)
    if commit is None:
        return None
    scope = [] if whole_repository else ["--", "."]
    status = _git(folder, "status", "--porcelain", "--untracked-files=no", *scope)
    return {"commit": commit, "dirty": bool(status and status.strip())}


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def library_versions(engines: tuple[str, ...] = ()) -> dict[str, str]:
    """Python's, ehcli's and the libraries' versions; ``engines`` adds an optional
    engine's (``"dask"``: dask and distributed)."""
    from ehcli import __version__

    found = {"ehcli": __version__, "python": platform.python_version()}
    for name in [*_LIBRARIES, *(n for engine in engines for n in _ENGINES.get(engine, []))]:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "absent"
    return found


def origin(experiment_file: Path, command: Sequence[str], engines: tuple[str, ...] = ()) -> dict:
    """What run.json and tune.json alike say of where a run came from.

    The command, the versions (:func:`library_versions`), the code that ran
    (ehcli's checkout, an editable install, else null), the experiment file
    and its repository's commit and dirty flag (``git_commit`` repeats the
    commit), and the host.

    Parameters
    ----------
    experiment_file : Path
    command : sequence of str
        The command to record (``ehcli ...``).
    engines : tuple of str
        Optional engines whose versions to add (``"dask"``).
    """
    import ehcli

    repository = source_state(experiment_file.resolve(), whole_repository=True)
    return {
        "ehcli_command": list(command),
        "versions": library_versions(engines),
        "code": source_state(Path(ehcli.__file__).resolve().parent),
        "experiment_file": str(experiment_file),
        "experiment_repository": repository,
        "git_commit": None if repository is None else repository["commit"],
        "host": platform.node(),
    }
