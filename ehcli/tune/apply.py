"""``ehcli tune --apply``: the best values written back into the experiment file, safely.

Written only when the best beats the file's own values on the objective and
is not worse on the held-out validation (``--force`` writes anyway), and
only into the file as it was read when the tuning started. The write keeps
what the user has: it goes through a symlink to its target, keeps the
target's mode, is a rename of a complete temporary file beside it (a crash
leaves the old file or the new one), and a read-only file or folder is
refused in one line rather than written over.
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

from ehcli.errors import UserError

__all__ = ["refusal", "write_back"]


def refusal(
    improved: bool, worse_on_validation: bool, start_failed: bool, force: bool
) -> str | None:
    """Why ``--apply`` writes nothing (None: it writes).

    Parameters
    ----------
    improved : bool
        The best beats the file's values on the objective.
    worse_on_validation : bool
        The best does worse than the file's values on the held-out scenarios.
    start_failed : bool
        The file's values were penalized (then any ok best improves on them).
    force : bool
        ``--force``: write anyway.
    """
    if force:
        return None
    if not improved and not start_failed:
        return "no candidate beat the file's own values on the objective"
    if worse_on_validation:
        return "the best is worse than the file's own values on the held-out validation"
    return None


def _read_only(mode: int) -> bool:
    return not mode & (stat.S_IWUSR | stat.S_IWGRP | stat.S_IWOTH)


def write_back(path: Path, text: str, read_at_start: str) -> Path:
    """Replace the file at ``path`` (through a symlink: its target) with ``text``.

    Parameters
    ----------
    path : Path
        The experiment file the tuning read.
    text : str
        Its new content.
    read_at_start : str
        What it held when the tuning read it: a file changed since is refused.

    Returns
    -------
    Path
        The file written (the symlink's target).

    Raises
    ------
    UserError
        One line, nothing written: the file changed since the tuning read it,
        is read-only (no write permission bit, whoever runs ehcli), sits in a
        read-only folder, or the write fails (the old file is then intact).
    """
    target = Path(os.path.realpath(path))
    try:
        now = target.read_text(encoding="utf-8")
        mode = stat.S_IMODE(target.stat().st_mode)
        folder_mode = target.parent.stat().st_mode
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--apply: {path}: cannot read it again: {exc}") from None
    if now != read_at_start:
        raise UserError(
            f"--apply: {path}: changed since the tuning read it; not written (the tuned "
            "values are in the tuning's best.toml)"
        )
    if _read_only(mode):
        raise UserError(
            f"--apply: {path}: is read-only (mode {mode:04o}); not written (chmod u+w it, "
            "or take the values from the tuning's best.toml)"
        )
    if _read_only(folder_mode) or not os.access(target.parent, os.W_OK | os.X_OK):
        raise UserError(
            f"--apply: {path}: its folder {target.parent} is read-only; not written (the "
            "tuned values are in the tuning's best.toml)"
        )
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        os.chmod(tmp, mode)  # the umask narrowed the mode open gave it
        os.replace(tmp, target)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        reason = exc.strerror or str(exc)
        raise UserError(f"--apply: {path}: not written: {reason}; the file is as it was") from None
    return target
