"""One writer per run folder: an exclusive ``flock`` on a lock file in the staging folder.

The lock file, ``.<name>.partial/lock``, holds a small JSON (pid, host,
start time, command) of the run that holds it. The kernel releases a
``flock`` when its process dies, however it dies, so a lock file left by a
killed run (its JSON still there) is free and the next run takes it over;
while the run lives, a second run to the same folder is refused at once.

A ``flock`` belongs to the open file, which a forked process shares: a
worker forked by the run closes its copy at once (:func:`os.register_at_fork`),
so that the lock is held by the run's own process alone and is free the
moment that process dies, whatever its workers do.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

__all__ = ["LOCK", "FolderBusy", "RunLock"]

#: The lock file's name in the staging folder.
LOCK = "lock"
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0) | os.O_CLOEXEC

#: The descriptors of the locks this process holds (a forked child closes them).
_HELD: set[int] = set()


def _close_inherited_locks() -> None:
    """In a forked child: close the lock files' descriptors (the parent keeps the locks)."""
    for fd in list(_HELD):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


os.register_at_fork(after_in_child=_close_inherited_locks)


class FolderBusy(Exception):
    """Another live process holds the lock: ``holder`` is what its lock file says."""

    def __init__(self, path: Path, holder: dict[str, Any]) -> None:
        self.path, self.holder = path, holder
        pid, started = holder.get("pid", "?"), holder.get("started_at", "?")
        host = holder.get("host")
        where = f" on {host}" if host and host != platform.node() else ""
        command = holder.get("command")
        # what holds it: `ehcli run` or `ehcli tune` (a run's word for either, as before)
        what = "tuning" if isinstance(command, list) and "tune" in command[1:2] else "run"
        super().__init__(f"another {what} (pid {pid}{where}, started {started}) is writing it")


def _read_holder(fd: int) -> dict[str, Any]:
    """The JSON of a lock file (``{}`` when it is empty or torn)."""
    try:
        data = os.pread(fd, 65536, 0)
        holder = json.loads(data.decode()) if data.strip() else {}
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


class RunLock:
    """An exclusive, non-blocking ``flock`` on ``path``, with who holds it written inside.

    Parameters
    ----------
    path : Path
        The lock file (created when missing; its folder must exist).

    Attributes
    ----------
    stale : dict or None
        What the lock file said when it was taken over from a run that no
        longer holds it (a killed run's), else None.

    Raises
    ------
    FolderBusy
        When another live process holds it.
    OSError
        When the file cannot be created or written.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.stale: dict[str, Any] | None = None
        self.fd = self._acquire()
        try:
            self.stale = _read_holder(self.fd) or None
            self.holder = {
                "pid": os.getpid(),
                "host": platform.node(),
                "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "command": sys.argv,
            }
            os.ftruncate(self.fd, 0)
            os.pwrite(self.fd, (json.dumps(self.holder) + "\n").encode(), 0)
        except BaseException:
            os.close(self.fd)
            raise
        _HELD.add(self.fd)

    def _acquire(self) -> int:
        while True:
            try:
                # never through a symbolic link planted at the lock's name (ELOOP)
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o644)
            except FileNotFoundError:  # the folder was just moved into place by its run
                self.path.parent.mkdir(parents=True, exist_ok=True)
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _read_holder(fd)
                os.close(fd)
                raise FolderBusy(self.path, holder) from None
            except BaseException:
                os.close(fd)
                raise
            # the holder may have finished (its lock file removed or moved) between
            # our open and our flock: then this inode locks nothing, try again
            try:
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                return fd
            os.close(fd)

    def release(self, remove: Path | None = None) -> None:
        """Delete the lock file (at ``remove`` when it moved, else at its path) and unlock.

        Deleted while still locked, so that a lock file left behind always
        means a run that died; a run that opened it meanwhile sees its inode
        gone and tries again (:meth:`_acquire`).
        """
        if self.fd < 0:
            return
        try:
            (remove or self.path).unlink(missing_ok=True)
        except OSError:
            pass  # a read-only place: the kernel's unlock below is what counts
        _HELD.discard(self.fd)
        os.close(self.fd)
        self.fd = -1
