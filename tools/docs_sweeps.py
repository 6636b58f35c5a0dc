"""`make docs` (third part): the sweep and Monte Carlo figures the README shows.

Runs the two experiments of experiments/sweeps/ and draws, with `ehcli
plot` from their cases.parquet alone (neither stores time series):

- docs/sweeps/k3-friction.png: rms_error against C2's K3, a line per
  friction model, mean ± sd over 4 noise replicates;
- docs/sweeps/plant-monte-carlo.png: the histogram of rms_error over 300
  drawn plants and its scatter against each drawn parameter.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
FIGURES = REPO / "docs" / "sweeps"
EHCLI = [sys.executable, "-m", "ehcli"]
#: The experiments of experiments/sweeps/ drawn, each with ehcli plot's defaults.
SWEEPS = ("k3-friction", "plant-monte-carlo")


def ehcli(*args: object) -> str:
    out = subprocess.run([*EHCLI, *map(str, args)], capture_output=True, text=True, cwd=REPO)
    if out.returncode != 0:
        raise SystemExit(f"ehcli {' '.join(map(str, args))} failed: {out.stderr.strip()}")
    return out.stdout


def main() -> int:
    FIGURES.mkdir(parents=True, exist_ok=True)
    for name in SWEEPS:
        ehcli("run", f"experiments/sweeps/{name}.toml", "--jobs", "2")
        figure = FIGURES / f"{name}.png"
        ehcli("plot", f"results/{name}", "-o", figure)
        print(f"wrote {figure.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
