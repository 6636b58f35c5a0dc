"""Candidate plants run as batches through the runner: their costs and their residuals.

Every candidate runs on every fitted recording as one case of a driven run;
a call's cases go to the executor as batches (:func:`ehcli.run.planning.plan_batches`,
:class:`ehcli.run.batch.BatchJob`), split over ``jobs`` processes, or sent to
Dask, as ``ehcli tune``'s generations are. Two things come back:

- the **cost** of each candidate, from the cases' rows alone: a driven run's
  fit metrics (:mod:`ehcli.analysis.fit`) give each channel's rms residual,
  so the weighted sum of squares is ``sum_ch N_ch rmse_ch^2 / w_ch^2`` and no
  time series is written (CMA-ES's generations);
- the **residuals**, ``(simulated - recorded) / w`` sample by sample, from the
  cases' time series (the least-squares refinement and its Jacobian): kept in
  memory when the batches run in this process (``--jobs 1``), else written
  by the workers to a scratch folder and read back.

Both run over the same samples (:func:`ehcli.analysis.fit.channel_window`),
so the two agree on a candidate's cost to rounding.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ehcli.analysis.fit import FIT_CHANNELS, channel_window
from ehcli.config.identify import CHANNELS
from ehcli.identify.problem import IdentifyProblem, Recorded
from ehcli.run.batch import BatchJob, run_batch
from ehcli.run.executors import Executor
from ehcli.run.planning import plan_batches
from ehcli.store import part_name

__all__ = ["PENALTY_RESIDUAL", "ChannelData", "Evaluator"]

#: The weighted residual that stands for a sample a candidate could not simulate
#: (it diverged, or failed): far beyond any noise, but finite for least squares.
PENALTY_RESIDUAL = 1.0e3


@dataclass
class ChannelData:
    """One channel of one recording: the samples compared and their recorded values."""

    recorded: Recorded
    channel: str
    window: np.ndarray  # bool (samples,)
    values: np.ndarray  # the recorded values in the window (SI)

    @property
    def count(self) -> int:
        """Samples compared."""
        return int(self.values.size)


@dataclass
class Evaluator:
    """Runs candidates (dicts of the keys' values) on every fitted recording.

    Parameters
    ----------
    problem : IdentifyProblem
    executor : Executor
        Open (:func:`ehcli.run.executors.open_executor`).
    jobs : int
        Local processes: a call's cases are split into at least so many batches.
    scratch : Path
        A folder for the candidates' time series (read back and removed).
    weights : dict
        Channel -> its residuals' divisor (SI), set by the caller.
    """

    problem: IdentifyProblem
    executor: Executor
    jobs: int
    scratch: Path
    weights: dict[str, float] = field(default_factory=dict)
    simulations: int = 0  # cases run so far
    simulated_seconds: float = 0.0  # of recording, over every case run
    seconds: float = 0.0  # wall time in the executor

    def __post_init__(self) -> None:
        #: per fitted recording, its compared channels, in the residual vector's order
        self.by_recording = [
            [self._channel(recorded, channel) for channel in self.problem.channels]
            for recorded in self.problem.fitted
        ]
        self.blocks = [block for blocks in self.by_recording for block in blocks]
        #: time series of the last call run in this process, by case (not written)
        self._frames: dict[int, pd.DataFrame] = {}

    def _channel(self, recorded: Recorded, channel: str) -> ChannelData:
        values = recorded.recording.signals[CHANNELS[channel]]
        # the driven run's own clock (ehcli.engine.driven), so that the window is the metrics'
        t = np.arange(values.size) * (1.0 / self.problem.config.experiment.sample_rate)
        window = channel_window(t, values, self.problem.table.start)
        return ChannelData(recorded, channel, window, values[window])

    @property
    def samples(self) -> int:
        """Length of a residual vector: every compared sample of every fitted recording."""
        return sum(block.count for block in self.blocks)

    def scale(self) -> np.ndarray:
        """Each residual's ``1 / w`` (shape ``(samples,)``), in the residual vector's order."""
        return np.concatenate(
            [np.full(block.count, 1.0 / self.weights[block.channel]) for block in self.blocks]
        )

    def channel_of(self) -> np.ndarray:
        """Each residual's channel name, in the residual vector's order."""
        return np.concatenate([np.full(block.count, block.channel) for block in self.blocks])

    def _run(
        self,
        candidates: Sequence[dict[str, float]],
        recordings: Sequence[Recorded],
        store: bool,
        folder: Path | None = None,
    ) -> dict[tuple[int, int], dict]:
        """Every candidate on every recording: (candidate, recording) -> the case's row."""
        t0 = time.perf_counter()
        n = len(candidates)
        job_list = []
        for r, recorded in enumerate(recordings):
            cases = self.problem.cases(candidates, recorded, r * n)
            size = (
                math.ceil(len(cases) / self.jobs)
                if self.jobs > 1
                else self.problem.config.sweep.batch_size
            )
            for batch in plan_batches(cases, size):
                job_list.append(
                    BatchJob(
                        batch,
                        recorded.recording,
                        folder or self.scratch,
                        [store] * len(batch),
                        1,
                        [],
                    )
                )
        rows: dict[tuple[int, int], dict] = {}
        if self.executor.kind == "inline" and folder is None:
            # what the inline executor does (ehcli.run.batch.execute), the time series kept
            # in memory rather than written and read back
            results = (run_batch(job) for job in job_list)
        else:
            results = ((batch_rows, []) for batch_rows in self.executor.run(job_list))
        for batch_rows, parts in results:
            self._frames.update((part.case, part.frame) for part in parts)
            for row in batch_rows:
                r, c = divmod(int(row["case"]), n)  # case r * n + c: candidate c on recording r
                rows[(c, r)] = row
        self.simulations += n * len(recordings)
        self.simulated_seconds += (
            n
            * sum(r.recording.t.size for r in recordings)
            / (self.problem.config.experiment.sample_rate)
        )
        self.seconds += time.perf_counter() - t0
        return rows

    def costs(
        self,
        candidates: Sequence[dict[str, float]],
        recordings: Sequence[Recorded] | None = None,
    ) -> list[float]:
        """Each candidate's weighted sum of squared residuals (inf: it did not run ok).

        From the rows' fit metrics alone: no time series is stored.
        ``recordings`` (default: the fitted ones) must record what they do
        where they do (e.g. the same with the command reversed,
        :func:`ehcli.identify.problem.negated`).
        """
        chosen = self.problem.fitted if recordings is None else recordings
        rows = self._run(candidates, chosen, store=False)
        out = []
        for c in range(len(candidates)):
            total = 0.0
            for r, blocks in enumerate(self.by_recording):
                row = rows[(c, r)]
                if row["status"] != "ok":
                    total = math.inf
                    break
                for block in blocks:
                    rmse = float(row.get(f"rmse_{block.channel}", math.nan))
                    total += block.count * (rmse / self.weights[block.channel]) ** 2
            out.append(total if math.isfinite(total) else math.inf)
        return out

    def residuals(self, candidates: Sequence[dict[str, float]]) -> list[np.ndarray]:
        """Each candidate's raw residuals ``simulated - recorded`` [SI], shape ``(samples,)``.

        In the order of :attr:`blocks`; a sample a candidate could not simulate
        (it diverged, or failed) is NaN (the caller penalizes it).
        """
        rows = self._run(candidates, self.problem.fitted, store=True)
        n = len(candidates)
        out = []
        for c in range(n):
            pieces = []
            for r, blocks in enumerate(self.by_recording):
                row = rows[(c, r)]
                frame = self._read(r * n + c) if row["status"] != "failed" else None
                for block in blocks:
                    if frame is None:
                        pieces.append(np.full(block.count, np.nan))
                        continue
                    simulated = frame[FIT_CHANNELS[block.channel][0]].to_numpy()
                    pieces.append(simulated[block.window] - block.values)
            out.append(np.concatenate(pieces))
        return out

    def _read(self, case: int) -> pd.DataFrame | None:
        """A candidate case's simulated channels, then let go (its part removed)."""
        frame = self._frames.pop(case, None)
        if frame is not None:
            return frame
        part = self.scratch / part_name(case)
        if not part.is_file():
            return None
        columns = sorted({FIT_CHANNELS[c][0] for c in self.problem.channels})
        frame = pd.read_parquet(part, columns=columns)
        part.unlink()
        return frame

    def run_on(
        self,
        values: dict[str, float],
        recordings: Sequence[Recorded],
        folder: Path | None = None,
    ) -> list[dict]:
        """Run ``values`` on ``recordings``; their time series kept in ``folder`` when given.

        Returns the rows, case ``i`` the ``i``-th recording.
        """
        rows = self._run([values], recordings, store=folder is not None, folder=folder)
        return [rows[(0, r)] for r in range(len(recordings))]
