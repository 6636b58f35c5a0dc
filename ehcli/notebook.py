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

Errors are :class:`ehcli.errors.UserError` with the CLI's one-line message.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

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

        folder = self._folder()
        wanted = folder.stored_cases() if cases is None else list(cases)
        keep = None if columns is None else list(dict.fromkeys(["case", "t", *columns]))
        frames = [folder.read_case(case, keep)[0] for case in wanted]
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    def timeseries_units(self, case: int | None = None) -> dict[str, str]:
        """The unit of each time-series column (of ``case``, default the first stored)."""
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

        return make_figure([self.path, *(_path(o) for o in others)], **options)

    def compare(
        self, *others: Run | str | Path, baseline: Run | str | Path | None = None, **options: Any
    ) -> Comparison:
        """``ehcli compare`` of this run with ``others``: a Comparison (``.frame``, ``.units``,
        ``.warnings``); ``options`` are :func:`ehcli.analysis.compare.compare`'s."""
        from ehcli.analysis.compare import compare

        base = None if baseline is None else _path(baseline)
        return compare([self.path, *(_path(o) for o in others)], base, **options)

    def _folder(self) -> Any:
        from ehcli.store import RunFolder

        return RunFolder(self.path)


def _path(run: Run | str | Path) -> Path:
    return run.path if isinstance(run, Run) else Path(run)


def open_run(path: str | Path) -> Run:
    """The stored run at ``path`` (a UserError when it is not one)."""
    from ehcli.store import RunFolder

    folder = RunFolder(path)  # refuses a folder that holds no run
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
    from ehcli.errors import UserError
    from ehcli.run.options import RunOptions
    from ehcli.run.runner import run_experiment

    if executor not in ("local", "dask"):
        raise UserError(f"executor: {executor!r}; choose 'local' or 'dask'")
    if scheduler is not None and executor != "dask":
        raise UserError("scheduler goes with executor='dask'")
    if jobs < 1 or (batch_size is not None and batch_size < 1):
        raise UserError("jobs and batch_size: at least 1")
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


def _override(key: str, value: Any) -> str:
    """``key=value`` in ``--set``'s syntax (a TOML value)."""
    import tomli_w

    if isinstance(value, Mapping):
        raise TypeError(f"set: {key}: give each key of a table on its own ({key}.name = value)")
    # tomli-w writes the value as TOML: strings quoted, floats exact, lists inline
    line = tomli_w.dumps({"v": value}).strip()
    return f"{key}={line.split('=', 1)[1].strip()}"
