"""A rig's recording made by ehcli itself: a plant with hidden values, a rich command, noise.

What ``ehcli identify plant`` is checked against (the tests, the coverage
study ``tools/identify_coverage.py``, the docs' rig recordings
``tools/rig_recordings.py``): the plant, with the parameter values the fit
must find, is driven by a rich command (:func:`ehcli.identify.excitation.rich_command`)
as ``ehcli run`` runs a driven experiment, its sensors reading it with the
given noise, and the case is written out by ``ehcli export``'s own code in
the replay format (``t, position, p_load, x_spool, u, force``).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import tomli_w

from ehcli.analysis.export import export_case
from ehcli.config import load_experiment
from ehcli.config.recording import SIGNALS
from ehcli.identify.excitation import rich_command
from ehcli.run.runner import run_experiment
from ehcli.store import write_parquet

__all__ = [
    "FIT_BOUNDS",
    "HIDDEN_PLANT",
    "PAPER_NOISE",
    "REPLAY_COLUMNS",
    "fit_document",
    "fit_file",
    "record_rig",
]

#: The paper's sensor noise (the fig14 experiment's [sensors]): 1 um, 0.2 bar, 0.1 um.
PAPER_NOISE: dict[str, float] = {
    "position_noise": 1.0e-6,
    "pressure_noise": 2.0e4,
    "spool_noise": 1.0e-7,
}

#: A [replay] table for a recording :func:`record_rig` writes (the path apart).
REPLAY_COLUMNS: dict[str, Any] = {
    "time": {"column": "t"},
    "u": {"column": "u"},
    "position": {"column": "position"},
    "p_load": {"column": "p_load"},
}


def record_rig(
    out: Path,
    hidden: Mapping[str, Any],
    duration: float = 10.0,
    seed: int = 0,
    sensors: Mapping[str, float] | None = None,
    amplitude: float = 1.5,
    command: np.ndarray | None = None,
    sample_rate: float = 1000.0,
    columns: tuple[str, ...] | None = None,
) -> Path:
    """Record the plant with ``hidden`` values under a rich command; returns ``out``.

    Parameters
    ----------
    out : Path
        The recording (``*.parquet``); its folder also gets the command and
        the driven run that made it (``<stem>-made/``).
    hidden : mapping
        Dotted keys -> values: the rig's plant and friction (e.g.
        ``{"plant.c_pos": 7.2e9, "friction.model": "karnopp-stribeck"}``).
    duration : float
        Of the recording [s].
    seed : int
        Of the command and of the sensors' noise.
    sensors : mapping, optional
        The ``[sensors]`` table (default: no noise).
    amplitude : float
        Of the rich command [V].
    command : ndarray, optional
        The valve command [V] instead of a rich one, one value a sample.
    sample_rate : float
        Of the recording [Hz].
    columns : tuple of str, optional
        Keep only these columns of the export (default: all).
    """
    made = out.parent / f"{out.stem}-made"
    made.mkdir(parents=True, exist_ok=True)
    if command is None:
        t, u = rich_command(duration, sample_rate, seed=seed, amplitude=amplitude)
    else:
        u = np.asarray(command, dtype=float)
        t = np.arange(u.size) / sample_rate
    pd.DataFrame({"t": t, "u": u}).to_parquet(made / "command.parquet", index=False)
    doc: dict[str, Any] = {
        "experiment": {
            "name": out.stem,
            "source": "driven",
            "sample_rate": sample_rate,
            "seed": seed,
        },
        "sensors": dict(sensors or {}),
        "replay": {"file": "command.parquet", "time": {"column": "t"}, "u": {"column": "u"}},
    }
    for key, value in hidden.items():
        table, name = key.split(".", 1)
        doc.setdefault(table, {})[name] = value
    (made / "rig.toml").write_text(tomli_w.dumps(doc), encoding="utf-8")
    run_experiment(load_experiment(made / "rig.toml"), made / "run")
    export_case(made / "run", 0, out)
    if columns is not None:
        frame = pd.read_parquet(out)
        write_parquet(frame[list(columns)], out, {"t": "s", **SIGNALS})
    return out


#: A rig whose plant differs from the preset in the four keys the issue names (the
#: flow gains, the hydraulic stiffness, the valve's time constant), no friction.
HIDDEN_PLANT: dict[str, Any] = {
    "plant.c_pos": 7.2e9,
    "plant.c_neg": 6.1e9,
    "plant.a": 1.38e10,
    "plant.tau": 3.6e-3,
    "friction.model": "none",
}

#: Bounds of those keys for a fit, as [identify.keys] (the preset inside, a decade wide).
FIT_BOUNDS: dict[str, dict[str, Any]] = {
    "plant.c_pos": {"low": 2.0e9, "high": 3.0e10, "scale": "log"},
    "plant.c_neg": {"low": 2.0e9, "high": 3.0e10, "scale": "log"},
    "plant.a": {"low": 5.0e9, "high": 5.0e10, "scale": "log"},
    "plant.tau": {"low": 1.0e-3, "high": 1.0e-2, "scale": "log"},
}


def fit_document(
    recording: Path,
    keys: Mapping[str, Mapping[str, Any]] | None = None,
    friction: str = "none",
    **identify: Any,
) -> dict[str, Any]:
    """An experiment file (as a dict) that fits ``keys`` to ``recording`` (x and p_load).

    ``identify`` adds or replaces keys of its ``[identify]`` table.
    """
    return {
        "experiment": {"name": recording.stem + "-fit", "source": "driven"},
        "friction": {"model": friction},
        "replay": {"file": str(recording), **REPLAY_COLUMNS},
        "identify": {"keys": dict(keys or FIT_BOUNDS), **identify},
    }


def fit_file(path: Path, overrides: tuple[str, ...] = ()) -> pd.DataFrame:
    """Fit an identification file in this process, storing nothing: its parameters table.

    :func:`ehcli.identify.output.parameters_frame` (key, value, se, low,
    high, status, ...), with the fit's ``converged`` as an attribute of the frame.
    """
    import tempfile

    from ehcli.identify.evaluate import Evaluator
    from ehcli.identify.output import parameters_frame
    from ehcli.identify.problem import load_problem
    from ehcli.identify.search import fit
    from ehcli.run.executors import open_executor

    problem = load_problem(path, overrides)
    runner = open_executor()
    with tempfile.TemporaryDirectory() as scratch:
        result = fit(problem, Evaluator(problem, runner, 1, Path(scratch)))
    runner.close()
    frame = parameters_frame(problem, result)
    frame.attrs["converged"] = result.converged
    return frame
