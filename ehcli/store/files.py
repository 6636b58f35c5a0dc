"""Files written whole or not at all, and folders that are never a symbolic link.

A file is written under a temporary name made exclusively (``O_EXCL``: a
name already there, a symbolic link included, is never opened) with
random letters in it, then renamed onto its name: a rename replaces a
symbolic link found there, it never writes through it. A folder the store
writes into (the staging folder, its ``timeseries/``, the history) is
refused when it is a symbolic link (:func:`real_folder`), before anything
is written: else a link planted at ``.<name>.partial`` would have the run
empty and fill the folder it points to.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import secrets
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ehcli.store.lock import LOCK, RunLock

#: The file that marks each kind of store folder, and the kind's name.
KINDS = {"cases.parquet": "run", "tune.json": "tuning"}

__all__ = [
    "atomic_copy",
    "atomic_write_bytes",
    "history_folder",
    "move_into_place",
    "open_locked_staging",
    "read_units",
    "real_folder",
    "refuse_link",
    "write_parquet",
    "write_table",
]


def history_folder(destination: Path) -> Path:
    """The folder that keeps the earlier folders of ``destination``: ``<name>.history``."""
    return destination.parent / f"{destination.name}.history"


def _exclusive(path: Path) -> tuple[int, Path]:
    """A new file beside ``path`` under an unpredictable name, opened for writing.

    ``O_CREAT | O_EXCL``: never a file (or symbolic link) that was there;
    mode 0644 less the umask, as a plain ``open`` would give.
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | os.O_CLOEXEC
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(8)}.tmp")
        try:
            return os.open(tmp, flags, 0o644), tmp
        except FileExistsError:  # 2**-64 per try
            continue


@contextlib.contextmanager
def _replacing(path: Path) -> Iterator[BinaryIO]:
    """A file open under a temporary name beside ``path``, renamed onto it when the block ends well.

    When the block fails (a full disk), the temporary file is removed and
    ``path`` is left as it was.
    """
    fd, tmp = _exclusive(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name, then rename it into place."""
    with _replacing(path) as handle:
        handle.write(data)


def atomic_copy(source: Path, path: Path) -> None:
    """Copy ``source`` to ``path`` under a temporary name, then rename it into place."""
    with _replacing(path) as handle, open(source, "rb") as stream:
        shutil.copyfileobj(stream, handle)


def write_parquet(
    frame: pd.DataFrame,
    path: Path,
    units: dict[str, str],
    fields_metadata: dict[str, dict[str, str]] | None = None,
) -> None:
    """Write ``frame`` to ``path`` atomically, each column's unit in its field metadata.

    Parameters
    ----------
    frame : DataFrame
    path : Path
    units : dict of str to str
        Column -> SI unit, stored as the field metadata ``unit`` and, whole,
        in the schema metadata (``ehcli.units``).
    fields_metadata : dict of str to dict, optional
        Column -> more field metadata, e.g. a signal's plot ``group`` and ``label``.

    A column holding no value at all (all None) is written as a string
    column: Parquet's null type would not scan beside the same column holding
    text in another file (polars: ``SchemaError``).
    """
    table = pa.Table.from_pandas(frame, preserve_index=False)
    extra = fields_metadata or {}
    fields = [
        # a column with no value at all (``error`` when no case failed) has no type of
        # its own: it is text, so that tools scan it beside a run where it holds some
        (field.with_type(_text_type()) if pa.types.is_null(field.type) else field).with_metadata(
            {"unit": units.get(field.name, ""), **extra.get(field.name, {})}
        )
        for field in table.schema
    ]
    metadata = dict(table.schema.metadata or {})
    metadata[b"ehcli.units"] = json.dumps(
        {name: units.get(name, "") for name in table.column_names}
    ).encode()
    write_table(table.cast(pa.schema(fields, metadata=metadata)), path)


def write_table(table: pa.Table, path: Path) -> None:
    """Write an Arrow ``table`` to ``path`` as Parquet, atomically (:func:`atomic_write_bytes`)."""
    with _replacing(path) as handle:
        pq.write_table(table, handle)


@functools.cache
def _text_type() -> pa.DataType:
    """The Arrow type pandas gives a column of text (``large_string`` in pandas 3)."""
    return pa.Table.from_pandas(pd.DataFrame({"text": ["x"]}), preserve_index=False).schema[0].type


def refuse_link(path: Path, what: str) -> None:
    """A UserError when ``path`` is a symbolic link: the store writes ``what`` in its own folders.

    Nothing is written through a link: a link planted where a run or a
    tuning writes would have it emptied and filled the folder it points to.
    """
    from ehcli.errors import UserError

    if os.path.islink(path):
        raise UserError(
            f"{path}: is a symbolic link (to {os.readlink(path)}), and ehcli writes {what} "
            "in a real folder only (through a link it would empty and fill what the link "
            f"points to); remove the link (rm {path}) and try again"
        )


def real_folder(path: Path, what: str) -> bool:
    """Make the folder ``path`` unless it is there; refuse a symbolic link or a file there.

    Parameters
    ----------
    path : Path
    what : str
        What the store writes in it, for the message (``the run's staging``).

    Returns
    -------
    bool
        Whether it was made.

    Raises
    ------
    UserError
        When ``path`` is a symbolic link (to a folder or dangling), or not a folder;
        nothing is written.
    OSError
        When it cannot be made.
    """
    from ehcli.errors import UserError

    try:
        path.mkdir()
        made = True
    except FileExistsError:
        made = False
    refuse_link(path, what)
    if not stat.S_ISDIR(os.lstat(path).st_mode):
        raise UserError(f"{path}: is a file, where ehcli writes {what} in a folder; move it away")
    return made


def _check_destination(destination: Path, marker: str, kind: str) -> None:
    """Refuse a destination that a folder of ``kind`` must not replace (UserError)."""
    from ehcli.errors import UserError

    where = destination.resolve()
    here = Path.cwd().resolve()
    if where == here or where in here.parents or where.parent == where:
        raise UserError(
            f"--out {destination}: is the current folder or one above it; give a folder "
            "to create, e.g. results/my-run"
        )
    if os.path.ismount(where):  # it cannot be renamed (EBUSY)
        raise UserError(f"--out {destination}: is a mount point; give a folder inside it")
    if destination.is_dir() and not (destination / marker).exists():
        if any(destination.iterdir()):
            other = next((k for m, k in KINDS.items() if (destination / m).exists()), None)
            what = (
                f"holds an ehcli {other}, not a {kind}"
                if other
                else (f"exists and is not an ehcli {kind} (no {marker})")
            )
            raise UserError(
                f"--out {destination}: {what}, so it would be replaced; give a new or empty folder"
            )


def _clear(staging: Path, keep: str | None) -> None:
    """Remove what ``staging`` holds, but the file named ``keep``."""
    for entry in staging.iterdir():
        if entry.name == keep:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def open_locked_staging(
    destination: Path, identity: str, resume: bool, made_by: str, marker: str, kind: str
) -> tuple[Path, RunLock]:
    """The hidden staging folder beside ``destination``, locked, kept only for a matching resume.

    ``.<name>.partial`` holds a ``meta.json`` with the identity of what is
    being built, and the lock file of the process building it
    (:class:`~ehcli.store.lock.RunLock`). The lock is taken before the
    staging folder is read or cleared, so nothing removes the staging
    folder of another live run or tuning. With ``resume`` a staging folder
    of another identity is a UserError (``made_by`` says what differs, for
    the message); without it, what one left behind is removed.

    Parameters
    ----------
    destination : Path
    identity : str
    resume : bool
    made_by : str
    marker : str
        A file every folder of this kind has (``cases.parquet``, ``tune.json``):
        an existing, non-empty ``destination`` without it is refused rather
        than replaced.
    kind : str
        What is being built, for the messages (``run``, ``tuning``).

    Returns
    -------
    staging : Path
        The staging folder (it exists).
    lock : RunLock
        Release it with :meth:`RunLock.release` (:func:`move_into_place`
        moves the lock file with the folder).

    Raises
    ------
    UserError
        On a resume of another identity; a destination that is the current
        folder, one above it, or a folder of something else; a staging or
        history folder that is a symbolic link (what it points to is untouched).
    ~ehcli.store.lock.FolderBusy
        When another live process holds the folder.
    """
    from ehcli.errors import UserError

    destination = Path(destination)
    _check_destination(destination, marker, kind)
    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = destination.parent / f".{destination.name}.partial"
    # the history a rerun moves the folder it replaces into: a link there, refused now,
    # before the run, not when its work is done
    refuse_link(history_folder(destination), f"the earlier {kind}s of {destination}")
    made = real_folder(staging, f"the {kind} it builds")
    try:
        held = RunLock(staging / LOCK)
    except BaseException:
        if made:  # refused or failed: leave nothing behind (only ever an empty folder)
            with contextlib.suppress(OSError):
                staging.rmdir()
        raise
    try:
        meta = staging / "meta.json"
        same = meta.is_file() and _identity(meta) == identity
        if resume and not same and _holds_more_than(staging, LOCK):
            raise UserError(
                f"--resume: {staging} was made from {made_by}; run without --resume to start afresh"
            )
        if not resume or not same:
            _clear(staging, LOCK)
        if not meta.is_file():
            atomic_write_bytes(meta, json.dumps({"identity": identity}).encode())
    except BaseException:
        held.release()
        raise
    return staging, held


def _identity(meta: Path) -> str | None:
    try:
        found = json.loads(meta.read_text())
    except (OSError, ValueError):
        return None
    return found.get("identity") if isinstance(found, dict) else None


def _holds_more_than(staging: Path, lock: str) -> bool:
    """Whether ``staging`` holds anything but the lock file (a run's work)."""
    return any(entry.name != lock for entry in staging.iterdir())


def move_into_place(staging: Path, destination: Path, keep_as: Path | None = None) -> Path:
    """Replace ``destination`` by the finished ``staging`` folder.

    Parameters
    ----------
    staging, destination : Path
    keep_as : Path, optional
        Where the folder ``destination`` held goes (made with its parents);
        None: it is removed once the new one is in place.
    """
    old = None
    if destination.exists():
        if keep_as is not None:
            keep_as.parent.parent.mkdir(parents=True, exist_ok=True)
            real_folder(keep_as.parent, f"the earlier folders of {destination}")
            os.replace(destination, keep_as)
        else:
            old = destination.parent / f".{destination.name}.old-{secrets.token_hex(8)}"
            os.replace(destination, old)
    os.replace(staging, destination)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return destination


def read_units(path: Path) -> dict[str, str]:
    """Column -> unit of a Parquet file written by :func:`write_parquet` (its field metadata)."""
    schema = pq.read_schema(path)
    return {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
