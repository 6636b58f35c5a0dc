"""The sampled-data loop for one batch of cases.

At each sample ``t_k = k / sample_rate``: the sensors read the plant, the
controller computes the command, the command is recorded and held (zero-order
hold) while the compiled plant integrates one period::

    plant -> sensors -> controller -> hold -> plant ...
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ehcli.config import Case, resolved_plant
from ehcli.config.recording import Recording
from ehcli.engine.compiled_loop import LOOP_DISPATCHER, run_compiled_blocks
from ehcli.engine.driven import load_driven_code, simulate_driven
from ehcli.engine.estimator import (
    ButterworthEstimator,
    Estimator,
    KalmanBank,
    build_estimator,
)
from ehcli.engine.hydraulic_estimator import HYDRAULIC_OUTPUTS
from ehcli.engine.kernels import is_cached
from ehcli.engine.plant import PARALLEL_MIN_CASES, advance, advance_parallel
from ehcli.engine.replay import ReplaySource
from ehcli.engine.source import (
    COMPILED,
    NUMPY,
    PROGRESS_INTERVAL,
    STATE_COLUMNS,
    BatchResult,
    ProgressHook,
    RefArgs,
    ReferenceBlocks,
    SimulatedSource,
)
from ehcli.plugin.compiled import CompiledStep
from ehcli.plugin.contracts import Controller, ReferenceSample, stack_params
from ehcli.plugin.motion import force_from_motion
from ehcli.plugin.plant_params import PlantParams
from ehcli.plugin.waveforms import evaluate_waveform

__all__ = [
    "BatchResult",
    "COMPILED",
    "NUMPY",
    "PROGRESS_INTERVAL",
    "ProgressHook",
    "ReferenceBlocks",
    "SimulatedSource",
    "StepError",
    "TIMESERIES_UNITS",
    "compile_note",
    "load_compiled_code",
    "loop_of",
    "runs_compiled",
    "simulate_batch",
]

#: Units of the recorded columns (``ctrl.*`` columns take the plugin's own).
TIMESERIES_UNITS: dict[str, str] = {
    "case": "",
    "t": "s",
    "x": "m",
    "v": "m/s",
    "p_load": "Pa",
    "x_spool": "m",
    "u": "V",
    "force": "N",
    "force_ref": "N",
    "friction": "N",
    "u_recorded": "V",
    "meas.x": "m",
    "meas.p_load": "Pa",
    "meas.x_spool": "m",
    "x_hat": "m",
    "v_hat": "m/s",
    "a_hat": "m/s^2",
    "force_hat": "N",
    "force_hat_smooth": "N",
    # the hydraulic estimator's own (ehcli.engine.hydraulic_estimator)
    **{
        name: unit
        for name, unit in HYDRAULIC_OUTPUTS.items()
        if name not in ("x_hat", "v_hat", "a_hat")
    },
    # a driven run's (ehcli.engine.driven): the chambers, the recorded channels
    "p1": "Pa",
    "p2": "Pa",
    "x_recorded": "m",
    "p_load_recorded": "Pa",
    "p1_recorded": "Pa",
    "p2_recorded": "Pa",
    "x_spool_recorded": "m",
    "force_recorded": "N",
}


class StepError(RuntimeError):
    """A plugin raised, or returned something unusable, during the loop."""


def _estimate_columns(estimates: np.ndarray, plant: PlantParams) -> dict[str, np.ndarray]:
    """x_hat, v_hat, a_hat and force_hat = m a_hat + k x_hat + b v_hat from (samples, n, 3),
    and the hydraulic estimator's own columns from (samples, n, 6) (HYDRAULIC_OUTPUTS)."""
    x, v, a = estimates[:, :, 0], estimates[:, :, 1], estimates[:, :, 2]
    out = {"x_hat": x, "v_hat": v, "a_hat": a, "force_hat": force_from_motion(plant, x, v, a)}
    if estimates.shape[2] > 3:
        for j, name in enumerate(HYDRAULIC_OUTPUTS):
            if j >= 3:
                out[name] = estimates[:, :, j]
    return out


def _recorded_command(source: SimulatedSource | ReplaySource, n: int) -> np.ndarray | None:
    """A replay's recorded command per sample, shape (samples, n), each missing value
    the last one before it (0 V before the first); None in a simulation or without ``u``."""
    if not isinstance(source, ReplaySource) or "u" not in source.recording.signals:
        return None
    recorded = source.recording.signals["u"].astype(np.float64)
    finite = np.isfinite(recorded)
    last = np.maximum.accumulate(np.where(finite, np.arange(recorded.size), -1))
    held = np.where(last >= 0, recorded[np.maximum(last, 0)], 0.0)
    return np.repeat(held[:, None], n, axis=1)


@dataclass
class _Loop:
    """Everything one batch's loop runs with (built by :func:`_build_loop`)."""

    cases: list[Case]
    n: int
    dt: float
    samples: int
    plant: PlantParams
    ref_args: RefArgs
    source: SimulatedSource | ReplaySource
    estimator: Estimator | None
    controller: Controller
    record_all: bool


@dataclass
class _LoopRun:
    """What :func:`_run_loop` recorded, shape ``(samples, n)`` unless said."""

    t: np.ndarray  # (samples,)
    u: np.ndarray
    force_ref: np.ndarray
    #: the estimator's states (samples, n, 3), or force_hat alone (samples, n)
    #: when not recording everything; None without an estimator
    estimates: np.ndarray | None
    signals: dict[str, np.ndarray]  # the controller's, by name
    loop: str = COMPILED  # BatchResult.loop
    loop_reason: str = ""  # BatchResult.loop_reason


def _build_loop(cases: list[Case], recording: Recording | None, record_all: bool) -> _Loop:
    """Plant, source, friction, estimator and controller for a batch."""
    first = cases[0].config
    n = len(cases)
    rate = first.experiment.sample_rate
    dt = 1.0 / rate
    plant = PlantParams.from_cases([resolved_plant(case.config.plant) for case in cases])
    reference = stack_params([case.config.reference for case in cases])
    ref_args: RefArgs = (
        reference.kind,
        reference.offset,
        reference.amplitude,
        reference.frequency,
        reference.start,
    )
    source: SimulatedSource | ReplaySource
    try:
        if recording is None:
            duration = first.experiment.duration
            assert duration is not None  # validated: a simulation has one
            samples = int(round(duration * rate))
            force0 = evaluate_waveform(*ref_args, 0.0)[0]
            source = SimulatedSource(cases, plant, dt, samples, force0, record_all)
        else:
            source = ReplaySource(recording, n, cases)
            samples = source.samples
    except Exception as exc:  # a friction plugin that breaks fails its batch, not the run
        raise StepError(
            f"friction model {first.friction.model!r} failed to start: {type(exc).__name__}: {exc}"
        ) from exc
    try:
        estimator = build_estimator(
            [case.config.estimator for case in cases],
            [case.config.sensors for case in cases],
            plant,
            dt,
            samples,
            first.experiment.substeps,
        )
    except Exception as exc:  # e.g. a cut-off the filter design refuses: its batch fails
        raise StepError(
            f"estimator {first.estimator.model!r} failed to start: {type(exc).__name__}: {exc}"
        ) from exc
    try:
        controller = cases[0].controller_cls(
            stack_params([case.controller_params for case in cases]), plant, source.friction, n, dt
        )
    except Exception as exc:
        raise StepError(
            f"controller {first.controller.model!r} failed to start: {type(exc).__name__}: {exc}"
        ) from exc
    return _Loop(cases, n, dt, samples, plant, ref_args, source, estimator, controller, record_all)


def _numpy_reason(loop: _Loop) -> str:
    """Why the batch cannot run compiled whatever its controller ("" when it can)."""
    if not isinstance(loop.source, SimulatedSource):
        return "replay: a recording is played on the numpy loop"
    return ""


def _compiled_step(loop: _Loop) -> tuple[CompiledStep | None, str]:
    """The controller's compiled step when the whole loop can run compiled, else None and why.

    A simulation (a replay runs in Python), and a controller whose own class (not
    only a parent) defines :meth:`~ehcli.api.Controller.compiled`, which
    returns a step for these settings.
    """
    reason = _numpy_reason(loop)
    if reason:
        return None, reason
    model = loop.cases[0].config.controller.model
    if "compiled" not in vars(type(loop.controller)):
        # a subclass may change step() without its parent's kernel knowing: it runs
        # compiled only when it declares compiled() itself
        return None, f"controller {model!r} has no compiled step"
    try:
        step = loop.controller.compiled()
    except Exception as exc:
        raise StepError(
            f"controller {model!r} failed to start its compiled step: {type(exc).__name__}: {exc}"
        ) from exc
    if step is None:
        friction = loop.cases[0].config.friction.model
        return None, (
            f"controller {model!r} has no compiled step for these settings "
            f"(with friction {friction!r})"
        )
    return step, ""


def _run_loop(loop: _Loop, progress: ProgressHook | None = None, compiled: bool = True) -> _LoopRun:
    """The sampled loop; returns the command, reference, estimates and controller signals.

    Compiled whole (:mod:`ehcli.engine.compiled_loop`) when ``compiled`` and
    the controller offers a compiled step; else a Python loop over samples.
    """
    n, samples, source, estimator = loop.n, loop.samples, loop.source, loop.estimator
    model = loop.cases[0].config.controller.model
    t_axis = np.arange(samples) * loop.dt
    step, reason = _compiled_step(loop) if compiled else (None, "the numpy loop was asked for")
    if step is not None:
        assert isinstance(source, SimulatedSource)  # _compiled_step checked it
        run = run_compiled_blocks(
            source,
            estimator,
            step,
            ReferenceBlocks(loop.ref_args, t_axis),
            samples,
            loop.record_all,
            progress,
            PROGRESS_INTERVAL,
        )
        return _LoopRun(t_axis, run.commands, run.references, run.estimates, run.signals)
    assert reason  # the numpy loop runs only for a reason it can tell
    commands = np.empty((samples, n))
    references = np.empty((samples, n))
    estimates: np.ndarray
    if estimator is None:
        estimates = np.empty((0, n))  # never written: the loop writes it with an estimator only
    elif loop.record_all:
        estimates = np.empty((samples, n, estimator.width))
    else:
        estimates = np.empty((samples, n))
    signal_columns: dict[str, np.ndarray] = {}
    reference_blocks = ReferenceBlocks(loop.ref_args, t_axis)
    # a replayed sample with a missing reading: the command is held, the controller not stepped
    missing = source.missing if isinstance(source, ReplaySource) else np.zeros(samples, bool)
    u = np.zeros(n)
    # the command the valve got over the last period (the hydraulic estimator's input):
    # the loop's own in a simulation, the recorded one in a replay
    applied = u
    recorded_u = _recorded_command(source, n)
    told = time.monotonic()
    for k in range(samples):
        if progress is not None and k % 64 == 0 and time.monotonic() - told >= PROGRESS_INTERVAL:
            progress(k)
            told = time.monotonic()
        t = t_axis[k]
        F_d, dF_d = reference_blocks.at(k)
        meas = source.measure(k, t)
        if estimator is not None:
            if recorded_u is not None:
                applied = recorded_u[k - 1] if k > 0 else applied
            s = estimator.update(meas, applied)
            meas.x_hat, meas.v_hat, meas.a_hat = s[:, 0], s[:, 1], s[:, 2]
            meas.force_hat = force_from_motion(loop.plant, s[:, 0], s[:, 1], s[:, 2])
            estimates[k] = s if loop.record_all else meas.force_hat
        if missing[k]:
            commands[k] = u
            references[k] = F_d
            continue
        try:
            u = loop.controller.step(t, meas, ReferenceSample(F_d, dF_d))
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (n,):
                raise ValueError(f"returned a command of shape {u.shape}, expected ({n},)")
            signals = loop.controller.signals() if loop.record_all else {}
        except Exception as exc:
            raise StepError(
                f"controller {model!r} raised at t={t:.4g} s: {type(exc).__name__}: {exc}"
            ) from exc
        commands[k] = u
        references[k] = F_d
        applied = u
        for name, value in signals.items():
            buffer = signal_columns.get(name)
            if buffer is None:
                buffer = signal_columns[name] = np.full((samples, n), np.nan)
            buffer[k] = value
        source.apply(k, u, t)
    if progress is not None:
        progress(samples)
    recorded_estimates = estimates if estimator is not None else None
    return _LoopRun(t_axis, commands, references, recorded_estimates, signal_columns, NUMPY, reason)


def _assemble(loop: _Loop, run: _LoopRun) -> BatchResult:
    """The recorded columns in their stored order."""
    recorded = loop.source.columns()
    ordered = {name: recorded[name] for name in STATE_COLUMNS if name in recorded}
    ordered["u"] = run.u
    if "u_recorded" in recorded:
        ordered["u_recorded"] = recorded["u_recorded"]
    ordered["force"] = recorded["force"]
    ordered["force_ref"] = run.force_ref
    for name in ("friction", "meas.x", "meas.p_load", "meas.x_spool"):
        if name in recorded:
            ordered[name] = recorded[name]
    if loop.estimator is not None and run.estimates is not None:
        estimates = run.estimates
        ordered.update(
            _estimate_columns(estimates, loop.plant)
            if loop.record_all
            else {"force_hat": estimates}
        )
        if any(case.config.estimator.smooth for case in loop.cases):
            # validated: the hydraulic estimator has no smoother
            assert isinstance(loop.estimator, KalmanBank | ButterworthEstimator)
            smoothed = loop.estimator.smooth()
            ordered["force_hat_smooth"] = _estimate_columns(smoothed[:, :, :3], loop.plant)[
                "force_hat"
            ]
    ordered.update({f"ctrl.{name}": buffer for name, buffer in run.signals.items()})
    ordered.update(
        {name: values for name, values in recorded.items() if name.startswith("friction.")}
    )
    ids = [case.index for case in loop.cases]
    return BatchResult(ids, run.t, ordered, loop.source.diverged_at, run.loop, run.loop_reason)


def loop_of(cases: list[Case], recording: Recording | None = None) -> tuple[str, str]:
    """The loop a batch of ``cases`` runs on and why: :attr:`BatchResult.loop` and
    :attr:`BatchResult.loop_reason`, without running it (see :func:`simulate_batch`)."""
    if _driven(cases, recording):
        return COMPILED, ""
    step, reason = _compiled_step(_build_loop(cases, recording, record_all=False))
    return (COMPILED, "") if step is not None else (NUMPY, reason)


def runs_compiled(cases: list[Case], recording: Recording | None = None) -> bool:
    """Whether a batch of ``cases`` runs on the compiled loop (see :func:`simulate_batch`)."""
    return loop_of(cases, recording)[0] == COMPILED


#: What numba compiles on a first run, and about how long it takes [s] (2 idle cores).
_FIRST_COMPILE = {"the compiled loop": 30, "the plant": 6}


def compile_note(case: Case, batch_cases: int, recording: Recording | None = None) -> str | None:
    """``compiling the compiled loop once (numba), about 30 s, ...``: what a run of
    cases like ``case`` (``batch_cases`` a batch) will compile first, or None.

    None when numba's cache holds it (every later run: loaded in about a
    second), for a replay (no plant), or when the case's plugins fail to
    start (its batch says so).
    """
    if recording is not None:
        return None
    try:
        compiled = runs_compiled([case], recording)
    except Exception:  # noqa: BLE001 -- a plugin that fails: its batch reports it
        return None
    if compiled:
        what, dispatcher = "the compiled loop", LOOP_DISPATCHER
    else:
        parallel = batch_cases >= PARALLEL_MIN_CASES
        what, dispatcher = "the plant", advance_parallel if parallel else advance
    if is_cached(dispatcher):
        return None
    return (
        f"compiling {what} once (numba), about {_FIRST_COMPILE[what]} s; "
        "later runs load it from numba's cache"
    )


def load_compiled_code(cases: list[Case], recording: Recording | None = None) -> None:
    """Load what a batch of ``cases`` runs on from numba's cache (compiling what is not there).

    The first compiled call in a process pays for numba's start-up and cache
    loads (about half a second), whatever the batch; run one sample of the
    batch here so that a batch's timing is its own computation. Up to
    ``PARALLEL_MIN_CASES`` of its cases, not only its first: the plant's
    dispatcher depends on the batch's size (the parallel one from that many
    cases). Changes nothing: the sample is run on objects of its own.
    """
    if _driven(cases, recording):
        assert recording is not None  # _driven checked it
        load_driven_code(cases, recording)
        return
    loop = _build_loop(cases[:PARALLEL_MIN_CASES], recording, record_all=False)
    loop.samples = min(loop.samples, 1)
    _run_loop(loop)


def _driven(cases: list[Case], recording: Recording | None) -> bool:
    """Whether a batch runs the plant driven by a recorded command (ehcli.engine.driven)."""
    return recording is not None and cases[0].config.experiment.source == "driven"


def simulate_batch(
    cases: list[Case],
    recording: Recording | None = None,
    record_all: bool = True,
    progress: ProgressHook | None = None,
    compiled: bool = True,
) -> BatchResult:
    """Run one batch of cases that share their plugins and structural settings.

    Parameters
    ----------
    cases : list of Case
        Grouped by :func:`ehcli.run.planning.batch_key`.
    recording : ehcli.config.recording.Recording, optional
        Replay this recording (open loop) instead of simulating the plant; or,
        for ``source = "driven"``, drive the plant with its command
        (:func:`ehcli.engine.driven.simulate_driven`).
    record_all : bool
        Record every column; else only what the metrics need (``u``,
        ``force``, ``force_ref``, ``force_hat``, ``p_load``, ``friction``), a
        third of the memory, for batches that store no time series.
    progress : callable, optional
        Called with the samples done so far (of every case of the batch at
        once) at least every :data:`PROGRESS_INTERVAL` seconds while the
        batch runs, and with the total at its end.
    compiled : bool
        Run the loop compiled when the controller offers a compiled step
        (the same numbers, many times faster); False: always the numpy ``step``.

    Returns
    -------
    BatchResult

    Raises
    ------
    StepError
        When a plugin fails to start, or the controller raises or returns a
        command of the wrong shape.
    """
    if _driven(cases, recording):  # open loop on a recorded command: no controller, no estimator
        assert recording is not None  # _driven checked it
        return simulate_driven(cases, recording, record_all, progress)
    loop = _build_loop(cases, recording, record_all)
    return _assemble(loop, _run_loop(loop, progress, compiled))
