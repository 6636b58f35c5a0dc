"""Compile into numba's cache what the shipped experiments run (``make setup`` calls it).

Numba compiles ehcli's kernels the first time a process needs them (the
compiled loop about 30 s, the plant a few seconds, each estimator and law of
its own) and keeps them in its on-disk cache; without this, the first
``ehcli run`` after set-up, and the test suite on a fresh clone, pay for it.
Every experiment under ``experiments/`` is loaded and one sample of its first
case run, alone and as a batch of ``PARALLEL_MIN_CASES`` (the plant's parallel
dispatcher), as ``ehcli run`` loads them (:func:`ehcli.engine.loop.load_compiled_code`);
also fig14 with the estimators no shipped file uses. Prints what it loaded and
how long it took; a file that cannot load is skipped (``ehcli validate`` says why).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ehcli.config import load_experiment
from ehcli.engine.loop import load_compiled_code
from ehcli.engine.plant import PARALLEL_MIN_CASES
from ehcli.errors import UserError

REPO = Path(__file__).resolve().parents[1]
#: Variants of a shipped file that reach kernels no shipped file does.
VARIANTS = {
    "experiments/paper/fig14-c2.toml": [
        ['estimator.model="hydraulic"'],
        ['estimator.model="constant-jerk"'],
    ],
}


def main() -> int:
    t0 = time.perf_counter()
    loaded = 0
    for path in sorted(REPO.glob("experiments/**/*.toml")):
        name = str(path.relative_to(REPO))
        for overrides in [[], *VARIANTS.get(name, [])]:
            try:
                experiment = load_experiment(path, overrides)
            except UserError:
                continue  # a [tune]-only file, or one this machine cannot run
            case = experiment.cases[0]
            for size in (1, PARALLEL_MIN_CASES):
                load_compiled_code([case] * size, experiment.recording)
            loaded += 1
    print(f"numba's cache: {loaded} experiment(s) loaded in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
