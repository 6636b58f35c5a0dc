"""ehcli from Python, for notebooks: run an experiment file, open a stored run.

The same store the CLI writes and reads, with nothing of the CLI's in
between::

    import ehcli

    run = ehcli.run_file("experiments/paper/fig14-c2.toml",
                         set={"controller.K3": 2e-11, "experiment.duration": 5.0},
                         out="results/k3")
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
    resume: bool = False,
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
        Local processes.
    resume : bool
        Keep what an interrupted run of the same experiment stored.

    Returns
    -------
    Run
    """
    from ehcli.config import load_experiment
    from ehcli.run.runner import run_experiment

    overrides = [_override(key, value) for key, value in (set or {}).items()]
    experiment = load_experiment(Path(path), overrides)
    folder = Path(out) if out is not None else Path("results") / experiment.config.experiment.name
    summary = run_experiment(experiment, folder, jobs=jobs, resume=resume)
    return Run(summary.run_dir)


def _override(key: str, value: Any) -> str:
    """``key=value`` in ``--set``'s syntax (a TOML value)."""
    import tomli_w

    if isinstance(value, Mapping):
        raise TypeError(f"set: {key}: give each key of a table on its own ({key}.name = value)")
    # tomli-w writes the value as TOML: strings quoted, floats exact, lists inline
    line = tomli_w.dumps({"v": value}).strip()
    return f"{key}={line.split('=', 1)[1].strip()}"
