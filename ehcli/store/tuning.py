"""A tuning's folder in the store, built like a run's (:mod:`ehcli.store.staged`).

    results/<name>/
      trials.parquet       every evaluation: generation, values, objective, status,
                           per-scenario metrics
      validation.parquet   the held-out scenarios, for the file's values and the best
      best.toml            the experiment with the best values written in
      convergence.png      objective against evaluations, best so far
      tune.json            the table as run, versions, identity, stop reason, timings
    results/<name>.history/<started at>/   the earlier tunings a rerun replaced

A tuning holds the same lock as a run while it writes (a run and a tuning,
or two tunings, into one folder: the second is refused at once), is built
in ``.<name>.partial`` (trials.parquet rewritten after every generation)
and moved into place when it ends, keeping the folder it replaces in the
history. ``--resume`` continues from the staging folder, or, with a larger
budget, from a finished tuning of the same identity.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.errors import UserError
from ehcli.store.files import atomic_copy, atomic_write_bytes, write_parquet
from ehcli.store.staged import StagedFolder, StoreError, oserror_line

__all__ = ["BEST", "CONVERGENCE", "TRIALS", "TUNE_INFO", "VALIDATION", "TuneWriter"]

#: The files of a tuning folder.
TRIALS, VALIDATION, BEST, CONVERGENCE, TUNE_INFO = (
    "trials.parquet",
    "validation.parquet",
    "best.toml",
    "convergence.png",
    "tune.json",
)


def _identity_of(folder: Path) -> str | None:
    """The identity a finished tuning's tune.json records (None: not one, or unreadable)."""
    try:
        info = json.loads((folder / TUNE_INFO).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return info.get("identity") if isinstance(info, dict) else None


class TuneWriter(StagedFolder):
    """The staging folder of a tuning, and its move into place.

    Parameters
    ----------
    out : Path
        Destination folder.
    identity : str
        Of the study (the search's settings, not when it stops): a resume must match it.
    resume : bool
        Continue the stored trials: the staging folder's, else (a budget
        extension) those of a finished tuning of the same identity at ``out``.

    Attributes
    ----------
    extends : Path or None
        The finished tuning a resume continues, when it does.

    Raises
    ------
    UserError
        As :class:`~ehcli.store.staged.StagedFolder`; and on ``--resume``
        when nothing of this tuning is stored (nothing is left behind).
    """

    KIND, MARKER, INFO = "tuning", TUNE_INFO, TUNE_INFO

    def __init__(self, out: Path, identity: str, resume: bool) -> None:
        super().__init__(out, identity, resume, "another [tune] table, experiment or overrides")
        self.extends: Path | None = None
        if not resume or (self.staging / TRIALS).is_file():
            return
        finished = _identity_of(self.destination)
        if finished == identity and (self.destination / TRIALS).is_file():
            try:
                atomic_copy(self.destination / TRIALS, self.staging / TRIALS)
            except OSError as exc:
                self.close()
                raise UserError(f"--out {out}: cannot write there: {oserror_line(exc)}") from None
            self.extends = self.destination
            return
        self.discard()
        if finished is not None:
            raise UserError(
                f"--resume: {out} holds a tuning of another [tune] table, experiment or "
                "overrides; run without --resume to start afresh (it is kept in its history)"
            )
        raise UserError(
            f"--resume: nothing of this tuning is stored at {out} (no interrupted or "
            "finished tuning); run without --resume to start it"
        )

    def done(self) -> pd.DataFrame | None:
        """The trials of the generations already finished (on a resume)."""
        path = self.staging / TRIALS
        return pd.read_parquet(path) if path.is_file() else None

    def save_trials(self, trials: pd.DataFrame, units: dict[str, str]) -> None:
        """Replace trials.parquet with every trial so far (atomically), units in its metadata.

        Raises
        ------
        StoreError
            When the filesystem fails; the trials stored before stay as they were.
        """
        try:
            write_parquet(trials, self.staging / TRIALS, units)
        except OSError as exc:
            raise StoreError(f"writing {self.staging}: {oserror_line(exc)}") from None

    def finish(
        self,
        files: dict[str, bytes],
        tables: dict[str, tuple[pd.DataFrame, dict[str, str]]],
        info: dict[str, Any],
    ) -> Path:
        """Write the last files and tune.json (last: it marks a finished tuning); move into place.

        Parameters
        ----------
        files : dict
            File name -> its bytes (best.toml, convergence.png).
        tables : dict
            File name -> (frame, units) written as Parquet (validation.parquet).
        info : dict
            tune.json.

        Raises
        ------
        StoreError
            When the filesystem fails; the staging folder is then whole, for a resume.
        """
        try:
            for name, data in files.items():
                atomic_write_bytes(self.staging / name, data)
            for name, (frame, units) in tables.items():
                write_parquet(frame, self.staging / name, units)
            text = json.dumps(info, indent=2, default=str) + "\n"
            atomic_write_bytes(self.staging / TUNE_INFO, text.encode())
            return self.move_into_place()
        except OSError as exc:
            raise StoreError(f"writing {self.destination}: {oserror_line(exc)}") from None
