"""ehcli from Python, for notebooks: run an experiment file, open a stored run.

The same store the CLI writes and reads, with nothing of the CLI's in
between::

    import ehcli

    run = ehcli.run_file("experiments/paper/fig14-c2.toml",
                         set={"controller.K3": 2e-11, "experiment.duration": 5.0},
                         out="results/k3", jobs=2)     # a progress bar; in Jupyter a widget
    run.cases[["case", "rms_error", "u_rms"]]   # cases.parquet, a DataFrame
    run.timeseries(cases=[0], columns=["t", "force", "force_ref"])
    run.config["controller"]["K3"]              # experiment.toml as run
    run.plot(window=(4.0, 7.0))                 # a matplotlib Figure
    ehcli.open("results/fig14-c2").compare(run) # ehcli compare, as a Comparison

Errors are :class:`ehcli.errors.UserError` with the CLI's one-line message,
a bad argument's too (``columns="force"``, ``jobs=0``, ``set=[...]``): named,
with what it takes, before anything is read or run.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehcli.errors import UserError, did_you_mean

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.figure import Figure

    from ehcli.analysis.compare import Comparison

__all__ = ["Run", "open_run", "run_file"]


@dataclass(frozen=True)
class Run:
    """A stored run: its folder, cases, time series, configuration and provenance.

    Attributes
    ----------
    path : Path
        The run's folder (``cases.parquet``, ``timeseries/``, ``experiment.toml``,
        ``run.json``).
    """

    path: Path

    @property
    def cases(self) -> pd.DataFrame:
        """``cases.parquet``: one row per case, its swept values, status and metrics."""
        return self._folder().read_cases()[0]

    @property
    def units(self) -> dict[str, str]:
        """The unit of each column of :attr:`cases` (``""`` for none)."""
        return self._folder().read_cases()[1]

    @property
    def config(self) -> dict[str, Any]:
        """``experiment.toml``: the file as run, overrides applied."""
        return self._folder().experiment()

    @property
    def info(self) -> dict[str, Any]:
        """``run.json``: versions, plugins, hashes, timings."""
        return self._folder().info()

    def timeseries(
        self, cases: Sequence[int] | None = None, columns: Sequence[str] | None = None
    ) -> pd.DataFrame:
        """The stored time series, one row per (case, sample).

        Parameters
        ----------
        cases : list of int, optional
            Cases to read (default: every stored case).
        columns : list of str, optional
            Columns to read (default: all; ``case`` and ``t`` are always kept).

        Returns
        -------
        DataFrame
            Sorted by case and time; SI units (:meth:`timeseries_units`).
        """
        import pandas as pd

        wanted_cases = _case_ids("cases", cases)
        names = _names("columns", columns)
        folder = self._folder()
        wanted = folder.stored_cases() if wanted_cases is None else wanted_cases
        keep = None if names is None else list(dict.fromkeys(["case", "t", *names]))
        if keep is not None and wanted:
            _check_columns(folder, wanted[0], keep)
        frames = [folder.read_case(case, keep)[0] for case in wanted]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    def timeseries_units(self, case: int | None = None) -> dict[str, str]:
        """The unit of each time-series column (of ``case``, default the first stored)."""
        if case is not None:
            case = _whole("case", case, 0)
        folder = self._folder()
        stored = folder.stored_cases()
        if not stored:
            return {}
        return folder.read_case(stored[0] if case is None else case, ["t"])[1]

    def plot(self, *others: Run | str | Path, **options: Any) -> Figure:
        """This run (and ``others`` overlaid) in the layout of ``ehcli plot``.

        ``options`` are :func:`ehcli.analysis.plot.make_figure`'s: ``cases``,
        ``signals``, ``window`` (t0, t1) [s], ``panels``.
        """
        from ehcli.analysis.plot import make_figure

        runs = [self.path, *(_path(o) for o in others)]
        for key, check in (("cases", _case_ids), ("signals", _names)):
            if key in options:
                options[key] = check(key, options[key])
        return make_figure(runs, **options)

    def compare(
        self, *others: Run | str | Path, baseline: Run | str | Path | None = None, **options: Any
    ) -> Comparison:
        """``ehcli compare`` of this run with ``others``: a Comparison (``.frame``, ``.units``,
        ``.warnings``); ``options`` are :func:`ehcli.analysis.compare.compare`'s."""
        from ehcli.analysis.compare import compare

        base = None if baseline is None else _path(baseline, "baseline")
        return compare([self.path, *(_path(o) for o in others)], base, **options)

    def _folder(self) -> Any:
        from ehcli.store import RunFolder

        return RunFolder(self.path)


def _path(run: Run | str | Path, name: str = "a run") -> Path:
    """A run's folder: a :class:`Run`'s, or a path (a UserError for anything else)."""
    if isinstance(run, Run):
        return run.path
    return _file_path(name, run)


def _kind(value: Any) -> str:
    """``a str ('force')``: what a bad argument was, for its line."""
    from ehcli.config.limits import clip

    shown = f" ({clip(repr(value))})" if isinstance(value, str | int | float) else ""
    return f"{type(value).__name__}{shown}"


def _file_path(name: str, value: Any) -> Path:
    """``value`` as a path: a str or os.PathLike, not empty, without a NUL."""
    if not isinstance(value, str | os.PathLike) or isinstance(value, bytes):
        raise UserError(f"{name}: give a path (a str or Path), not a {_kind(value)}")
    text = os.fspath(value)
    if not isinstance(text, str) or not text or "\0" in text:
        raise UserError(f"{name}: {value!r} is no path; give a file or folder's name")
    return Path(text)


def _whole(name: str, value: Any, low: int) -> int:
    """``value`` as an integer of at least ``low`` (a numpy integer too; not a bool)."""
    import numbers

    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise UserError(f"{name}: give a whole number, at least {low}, not a {_kind(value)}")
    if value < low:
        raise UserError(f"{name}: at least {low} (got {int(value)})")
    return int(value)


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """``value``, one of ``choices``."""
    from ehcli.config.limits import clip

    if not isinstance(value, str) or value not in choices:
        shown = " or ".join(map(repr, choices))
        raise UserError(f"{name}: {clip(repr(value))}; choose {shown}")
    return value


def _flag(name: str, value: Any) -> bool:
    """A bool argument (a numpy bool too): ``"no"`` or ``0`` would be read as a choice."""
    import numpy as np

    if not isinstance(value, bool | np.bool_):
        raise UserError(f"{name}: give True or False, not a {_kind(value)}")
    return bool(value)


def _listed(name: str, value: Any, example: str) -> list[Any] | None:
    """``value`` as a list (None stays None): a list, tuple, array, Series...; a string or
    a mapping is no list of them (``columns="force"`` is no list of characters)."""
    if value is None:
        return None
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Iterable):
        raise UserError(f"{name}: give a list, e.g. {name}={example}, not a {_kind(value)}")
    return list(value)


def _case_ids(name: str, value: Any) -> list[int] | None:
    """Case ids: a list of whole numbers >= 0 (``cases=[0, 2]``), or None for every one."""
    ids = _listed(name, value, "[0, 1]")
    return None if ids is None else [_whole(f"{name}[{i}]", c, 0) for i, c in enumerate(ids)]


def _names(name: str, value: Any) -> list[str] | None:
    """Column or signal names: a list of str (``columns=["force"]``), or None for all."""
    names = _listed(name, value, '["force"]')
    if names is None:
        return None
    for i, item in enumerate(names):
        if not isinstance(item, str):
            raise UserError(f"{name}[{i}]: give a column's name (a str), not a {_kind(item)}")
    return names


def _check_columns(folder: Any, case: int, columns: list[str]) -> None:
    """Every one of ``columns`` is in the stored time series (of ``case``; the parts share
    one schema), else a UserError naming the first that is not and a few that are."""
    from ehcli.config.limits import clip

    stored = list(folder.signal_info(case))
    for column in columns:
        if column not in stored:
            shown = clip(", ".join(stored), 200)
            raise UserError(
                f"{folder.path}: no time-series column {clip(repr(column))}"
                f"{did_you_mean(column, stored)}; the columns are {shown}"
            )


def open_run(path: str | Path) -> Run:
    """The stored run at ``path`` (a UserError when it is not one)."""
    from ehcli.store import RunFolder

    folder = RunFolder(_file_path("path", path))  # refuses a folder that holds no run
    return Run(folder.path)


def run_file(
    path: str | Path,
    set: Mapping[str, Any] | None = None,  # noqa: A002 -- the CLI's --set, by name
    out: str | Path | None = None,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
    resume: bool = False,
    batch_size: int | None = None,
    progress: bool = True,
) -> Run:
    """Run an experiment file as ``ehcli run`` does and return the stored run.

    Parameters
    ----------
    path : path
        The experiment file.
    set : mapping, optional
        Dotted keys and values to override, as ``--set key=value``
        (``{"controller.K3": 2e-11}``); values are Python values.
    out : path, optional
        The run's folder (default: ``results/<experiment name>`` in the
        current directory, as the CLI's).
    jobs : int
        Local processes (or workers of a local Dask cluster), as ``--jobs``.
    executor : {"local", "dask"}
        ``"dask"``: batches on a Dask cluster, as ``--executor dask``.
    scheduler : str, optional
        A Dask scheduler's address (``tcp://host:8786``); default a local cluster.
    resume : bool
        Keep what an interrupted run of the same experiment stored.
    batch_size : int, optional
        At most this many cases a batch (default ``[sweep] batch_size``).
    progress : bool
        Show the progress: tqdm's notebook bar in Jupyter (with ipywidgets),
        else the CLI's bar on a terminal or its plain lines on stderr; and
        the line saying what numba compiles on a first run.

    Returns
    -------
    Run

    Notes
    -----
    run.json's ``ehcli_command`` is the ``ehcli run`` command that does
    the same (not the Python process's own command line, a kernel's).
    """
    from ehcli.config import load_experiment
    from ehcli.run.options import RunOptions
    from ehcli.run.runner import run_experiment

    _check_run_arguments(path, set, out, jobs, executor, scheduler, resume, batch_size, progress)
    overrides = [_override(key, value) for key, value in (set or {}).items()]
    experiment = load_experiment(Path(path), overrides)
    folder = Path(out) if out is not None else Path("results") / experiment.config.experiment.name
    options = RunOptions(
        Path(path), folder, overrides, jobs, executor, scheduler, resume, batch_size
    )
    shown = _progress(len(experiment.cases)) if progress else None
    if progress and executor == "local":
        _compile_line(experiment, batch_size)
    try:
        # run.json records the ehcli run command that does what this call does
        summary = run_experiment(
            experiment, folder, options, progress=shown, command=options.words()
        )
    finally:
        if shown is not None:
            shown.close()
    return Run(summary.run_dir)


def _check_run_arguments(
    path: Any,
    overrides: Any,
    out: Any,
    jobs: Any,
    executor: Any,
    scheduler: Any,
    resume: Any,
    batch_size: Any,
    progress: Any,
) -> None:
    """:func:`run_file`'s arguments, each of its type and range, or a UserError naming it.

    (The values a ``set`` maps to are :func:`_override`'s to check.)
    """
    _file_path("path", path)
    if overrides is not None and not isinstance(overrides, Mapping):
        raise UserError(
            "set: give a mapping of dotted keys to values, e.g. "
            f'set={{"controller.K3": 2e-11}}, not a {_kind(overrides)}'
        )
    if out is not None:
        _file_path("out", out)
    _whole("jobs", jobs, 1)
    _choice("executor", executor, ("local", "dask"))
    if scheduler is not None:
        if executor != "dask":
            raise UserError("scheduler goes with executor='dask'")
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise UserError(
                f"scheduler: give a Dask scheduler's address, e.g. 'tcp://host:8786', not a "
                f"{_kind(scheduler)}"
            )
    _flag("resume", resume)
    if batch_size is not None:
        _whole("batch_size", batch_size, 1)
    _flag("progress", progress)


def _compile_line(experiment: Any, batch_size: int | None) -> None:
    """What numba compiles on a first run, before it does (on stderr, as the CLI)."""
    import sys

    from ehcli.engine.loop import compile_note

    per_batch = min(len(experiment.cases), batch_size or experiment.config.sweep.batch_size)
    line = compile_note(experiment.cases[0], per_batch, experiment.recording)
    if line is not None:
        print(f"note: {line}", file=sys.stderr)


def _in_jupyter() -> bool:
    """Whether this is a Jupyter kernel with ipywidgets, where tqdm draws a notebook bar
    (the test tqdm.autonotebook makes)."""
    import sys

    if "ipykernel.zmqshell" not in sys.modules:
        return False
    try:
        from tqdm.notebook import IProgress
    except ImportError:
        return False
    return IProgress is not None


def _progress(total: int) -> Any:
    """The progress a run shows: tqdm's notebook bar in Jupyter, else the CLI's."""
    from ehcli.run.progress import Progress

    if not _in_jupyter():
        return Progress(total)

    class NotebookProgress(Progress):
        """The CLI's progress, drawn as tqdm's notebook widget (``tqdm.notebook``)."""

        def _new_bar(self, total_samples: int, done_samples: int) -> Any:
            from tqdm.notebook import tqdm as notebook_tqdm

            return notebook_tqdm(
                total=total_samples,
                initial=done_samples,
                desc=self._cases(),
                unit=" samples",
                unit_scale=True,
                leave=True,
            )

        def _line(self, text: str) -> None:
            print(text)  # a notebook cell's output, under the bar

    return NotebookProgress(total, stream=None)


def _override(key: Any, value: Any) -> str:
    """``key=value`` in ``--set``'s syntax, on one line; a UserError for a key that is no
    dotted key or a value TOML cannot hold. A numpy scalar or array is taken as its
    Python value (``np.float64(2e-11)``, ``np.linspace(...)``)."""
    from ehcli.config.limits import clip

    if not isinstance(key, str) or not key.strip():
        raise UserError(
            f"set: a key must be a dotted key (a str such as 'controller.K3'), not a {_kind(key)}"
        )
    if "=" in key or not key.isprintable():
        raise UserError(
            f"set: {clip(repr(key))}: a dotted key holds no '=' and no line break or control "
            "character"
        )
    return f"{key}={_literal(key, _python_value(value))}"


def _literal(key: str, value: Any) -> str:
    """``value`` as a one-line TOML literal (tomli-w writes an array over several lines,
    which a ``--set`` refuses); a UserError naming ``key`` for what TOML cannot hold."""
    import tomli_w

    if value is None:
        raise UserError(f"set: {key}: None has no TOML form; leave the key out to keep the file's")
    if isinstance(value, Mapping):
        raise UserError(f"set: {key}: give each key of a table on its own ({key}.name = value)")
    if isinstance(value, list):
        return "[" + ", ".join(_literal(key, item) for item in value) + "]"
    try:
        # tomli-w writes a scalar as TOML: strings quoted and escaped, floats exact
        line = tomli_w.dumps({"v": value}).strip()
    except (TypeError, ValueError):
        raise UserError(
            f"set: {key}: a {_kind(value)} has no TOML form; give a number, a string, a "
            "boolean or a list of them"
        ) from None
    return line.split("=", 1)[1].strip()


def _python_value(value: Any) -> Any:
    """``value`` with numpy scalars and arrays (in lists too) as Python's numbers and lists."""
    import numpy as np

    if isinstance(value, np.ndarray | np.generic):
        return value.tolist()
    if isinstance(value, list | tuple):
        return [_python_value(v) for v in value]
    return value
