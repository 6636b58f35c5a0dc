"""A store folder built whole or not at all: what a run's and a tuning's writers share.

A folder of the store (a run's, a tuning's) is built in a hidden staging
folder beside its destination, ``.<name>.partial``, under the exclusive
lock of the process building it, and moved into place only when complete.
A destination that holds an earlier folder of the same kind keeps it in
``<name>.history/<its start>``; one that holds anything else (another
kind's folder, a user's files) is refused before anything is written.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from pathlib import Path
from typing import Any

from ehcli.errors import UserError
from ehcli.store.files import history_folder, move_into_place, open_locked_staging
from ehcli.store.lock import LOCK, FolderBusy

__all__ = ["StagedFolder", "StoreError", "history_folder", "oserror_line"]


class StoreError(Exception):
    """The filesystem failed while a folder was written (a full disk, a lost mount).

    One line for the user; the staging folder stays as it is, for ``--resume``.
    """


def oserror_line(exc: OSError) -> str:
    """An OSError in one line: its text and the file it names."""
    text = exc.strerror or str(exc) or type(exc).__name__
    name = exc.filename
    return f"{text}: {name}" if name else text


class StagedFolder:
    """The locked staging folder of one store folder, and its move into place.

    Subclasses set :attr:`KIND` (for messages), :attr:`MARKER` (a file every
    finished folder of the kind holds: a non-empty destination without it
    is refused) and :attr:`INFO` (the JSON whose ``started_at`` names the
    folder's place in the history).

    Parameters
    ----------
    destination : Path
        Final folder, e.g. ``results/fig14-c2``.
    identity : str
        What is built; a resume must match it.
    resume : bool
        Keep a matching staging folder instead of starting afresh.
    made_by : str
        What differs when a resume does not match, for the message.

    Raises
    ------
    UserError
        When another live process writes ``destination`` (its lock), it is
        the current folder, a folder of something else, a resume does not
        match, or the folder cannot be made: all before anything is written.
    """

    KIND = "folder"
    MARKER = ""
    INFO = ""

    def __init__(self, destination: Path, identity: str, resume: bool, made_by: str) -> None:
        self.destination = Path(destination)
        self.made = not self.staging_path.exists()
        try:
            self.staging, self.lock = open_locked_staging(
                self.destination, identity, resume, made_by, self.MARKER, self.KIND
            )
        except FolderBusy as exc:
            raise UserError(
                f"--out {self.destination}: {exc}; wait for it to end or give another --out"
            ) from None
        except OSError as exc:
            raise UserError(
                f"--out {self.destination}: cannot write there: {oserror_line(exc)}"
            ) from None

    @property
    def staging_path(self) -> Path:
        """``.<name>.partial`` beside the destination."""
        return self.destination.parent / f".{self.destination.name}.partial"

    @property
    def stale(self) -> dict[str, Any] | None:
        """What the lock file said of the process it was taken over from (a killed one)."""
        return self.lock.stale

    def move_into_place(self) -> Path:
        """Move the finished staging folder to the destination, the one there to history.

        Raises
        ------
        OSError
            When the filesystem fails; the staging folder is then whole.
        """
        path = move_into_place(self.staging, self.destination, self._history_place())
        # the identity and the lock file moved in with the folder: out of it, then
        # unlocked (a staging folder that failed to move keeps both, for a resume)
        with contextlib.suppress(OSError):
            (path / "meta.json").unlink()
        self.lock.release(remove=path / LOCK)
        return path

    def _history_place(self) -> Path | None:
        """Where the folder this one replaces is kept: ``<name>.history/<its start>``.

        None when the destination holds no earlier folder of this kind. A
        rerun so never loses the previous one, and ``<name>`` is always the
        newest (what compare, plot and the docs' paths mean); ``ehcli runs``
        lists both.
        """
        marker = self.destination / self.MARKER
        if not marker.exists():
            return None
        try:
            info = json.loads((self.destination / self.INFO).read_text(encoding="utf-8"))
            started = info["started_at"]
        except (OSError, ValueError, KeyError, TypeError):
            started = time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(marker.stat().st_mtime))
        stamp = "".join(c if c.isalnum() or c in "-+" else "-" for c in str(started))
        history = history_folder(self.destination)
        place, n = history / stamp, 1
        while place.exists():
            n += 1
            place = history / f"{stamp}-{n}"
        return place

    def discard(self) -> None:
        """Remove the staging folder, when this writer made it and it holds nothing of
        value (only its lock and identity), then unlock."""
        if self.made and {p.name for p in self.staging.iterdir()} <= {LOCK, "meta.json"}:
            with contextlib.suppress(OSError):
                shutil.rmtree(self.staging)
        self.lock.release()

    def remove(self) -> None:
        """Remove the staging folder whole (a tuning with nothing to keep), then unlock."""
        with contextlib.suppress(OSError):
            shutil.rmtree(self.staging)
        self.lock.release()

    def close(self) -> None:
        """Release the lock, leaving the rest of the staging folder (for a resume).

        Does nothing after :meth:`move_into_place`.
        """
        self.lock.release()
