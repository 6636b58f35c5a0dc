"""The identification's recovery and its intervals' coverage over noise seeds (issue 29).

On recordings made by ehcli itself (ehcli.testing.plant_rig: the plant with
hidden c+, c-, a and tau, driven by a rich command, exported in the replay
format), `ehcli identify plant`'s fit of those four keys:

- without sensor noise: the largest relative error (target: below 0.1 %);
- with the paper's noise, over SEEDS noise seeds (each seed its own command
  and noise): the largest relative error (target: below 2 %), and per key how
  many of the seeds' 95 % intervals hold the truth (target: 17 to 20 of 20),
  with the errors' z-scores (error / standard error: about N(0, 1)).

Run: `python tools/identify_coverage.py [SEEDS] [SECONDS]` (default 20 seeds of
10 s recordings); it prints one line per seed and the summary.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tomli_w

from ehcli.testing.plant_rig import HIDDEN_PLANT, PAPER_NOISE, fit_document, fit_file, record_rig

KEYS = ("plant.c_pos", "plant.c_neg", "plant.a", "plant.tau")


def fit_one(folder: Path, seed: int, seconds: float, noisy: bool):
    recording = record_rig(
        folder / f"rig-{seed}.parquet",
        HIDDEN_PLANT,
        duration=seconds,
        seed=seed,
        sensors=PAPER_NOISE if noisy else {},
    )
    path = folder / f"fit-{seed}.toml"
    path.write_text(tomli_w.dumps(fit_document(recording)), encoding="utf-8")
    frame = fit_file(path).set_index("key")
    return frame.loc[list(KEYS)], bool(frame.attrs["converged"])


def main() -> int:
    seeds = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    seconds = float(sys.argv[2]) if len(sys.argv) > 2 else 10.0
    truth = np.array([HIDDEN_PLANT[k] for k in KEYS])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as work:
        folder = Path(work)
        clean, converged = fit_one(folder, 0, seconds, noisy=False)
        error = np.abs(clean["value"].to_numpy() / truth - 1.0)
        print(
            f"no noise: converged {converged}, largest error {100 * error.max():.2e} % "
            f"({', '.join(f'{k} {100 * e:.1e} %' for k, e in zip(KEYS, error, strict=True))})"
        )
        covered = np.zeros(len(KEYS), dtype=int)
        worst = 0.0
        z_scores = []
        for seed in range(1, seeds + 1):
            frame, converged = fit_one(folder, seed, seconds, noisy=True)
            value = frame["value"].to_numpy()
            inside = (frame["low"].to_numpy() <= truth) & (truth <= frame["high"].to_numpy())
            covered += inside
            relative = np.abs(value / truth - 1.0)
            worst = max(worst, float(relative.max()))
            z = (value - truth) / frame["se"].to_numpy()
            z_scores.append(z)
            print(
                f"seed {seed:>2}: converged {converged}, errors "
                + ", ".join(f"{100 * r:.4f} %" for r in relative)
                + "  z "
                + " ".join(f"{v:+.2f}" for v in z)
                + "  covered "
                + "".join("y" if i else "n" for i in inside)
            )
    z_all = np.array(z_scores)
    print(f"with the paper's noise, {seeds} seeds of {seconds:g} s:")
    print(f"  largest relative error: {100 * worst:.4f} % (target below 2 %)")
    for j, key in enumerate(KEYS):
        print(
            f"  {key}: 95 % interval holds the truth in {covered[j]} of {seeds}; "
            f"z mean {z_all[:, j].mean():+.2f}, sd {z_all[:, j].std(ddof=1):.2f}"
        )
    print(f"  ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
