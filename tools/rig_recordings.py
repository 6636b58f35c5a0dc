"""The rig recordings of experiments/identify/: data/synthetic-rig/, made by ehcli itself.

A "rig" is the paper's plant with values the identification does not know
(HIDDEN below: flow gains 10 % and 24 % below the preset's, the hydraulic
stiffness 9 % below, a slower valve, more leakage, and Karnopp-Stribeck
friction) and the paper's sensor noise. Three recordings of 10 s at 1 kHz,
each under a rich command of its own seed (steps, a chirp, band-limited
noise; ehcli.identify.excitation): rig-1 and rig-2 are fitted, rig-3 (a
smaller command) is held back to check the fitted plant on. Each is a
driven run exported by `ehcli export`'s code, its columns t, u, position
and p_load kept. Run `python tools/rig_recordings.py` to make them again
(the same bytes: every number is seeded); data/synthetic-rig/PROVENANCE.md
says the same and lists the hidden values.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
from pathlib import Path

from ehcli.testing.plant_rig import PAPER_NOISE, record_rig

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "synthetic-rig"

#: The rig's plant and friction: what `ehcli identify plant` is to find.
HIDDEN = {
    "plant.c_pos": 7.2e9,
    "plant.c_neg": 6.1e9,
    "plant.a": 1.38e10,
    "plant.tau": 3.6e-3,
    "plant.lam": 1.6,
    "friction.model": "karnopp-stribeck",
    "friction.Fs": 200.0,
    "friction.Fc": 131.0,
}

#: Recording -> (seed, command amplitude [V]).
RECORDINGS = {"rig-1": (1, 1.5), "rig-2": (2, 1.5), "rig-3": (3, 1.0)}


def main() -> int:
    DATA.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        for name, (seed, amplitude) in RECORDINGS.items():
            out = Path(work) / f"{name}.parquet"
            record_rig(
                out,
                HIDDEN,
                duration=10.0,
                seed=seed,
                sensors=PAPER_NOISE,
                amplitude=amplitude,
                columns=("t", "u", "position", "p_load"),
            )
            shutil.copyfile(out, DATA / f"{name}.parquet")
            print(f"{DATA / name}.parquet: seed {seed}, command amplitude {amplitude} V")
    return 0


if __name__ == "__main__":
    sys.exit(main())
