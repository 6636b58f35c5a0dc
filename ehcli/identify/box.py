"""From fit to robust gains: the identified intervals as the scenario box of a robust ``[tune]``.

``ehcli identify plant FIT.toml --tune TEMPLATE.toml --write-tune OUT.toml``
takes an experiment with a ``[tune]`` table (the closed loop whose gains are
to be tuned, or a tune file naming it) and writes OUT.toml: that experiment
with the identified values written into its ``[plant]`` and ``[friction]``
(the nominal plant), its ``[tune]`` with

- ``[tune.conditions]`` the box of the fitted keys' intervals: a ``grid`` of
  every corner (each key at its interval's low and high end, 2^p scenarios)
  or a ``random`` sample of ``n`` points drawn uniformly inside it;
- ``[tune.validation]`` a random sample of its own over the same box, on
  another seed (held out: the search never sees it);

comments kept (tomlkit). Held keys stay at their value. ``ehcli tune
OUT.toml`` then tunes the gains for the plant the recordings allow, not for
a guess. The box is the Jacobian intervals', widened to the bootstrap's
where one ran and gives a wider one, and by ``--box-widen`` (the intervals
of long, clean recordings are narrower than a rig drifts between days),
within each key's ``[identify.keys]`` bounds.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from ehcli.config import read_toml
from ehcli.errors import UserError
from ehcli.tune.spec import KeyRange

__all__ = ["MAX_CORNERS", "Box", "box_of", "robust_tune_text"]

#: A grid box of more corners than this is refused (``--box random`` samples it).
MAX_CORNERS = 64

Box = Literal["grid", "random"]


def _round(value: float) -> float:
    return float(f"{value:.6g}")


def box_of(
    frame: pd.DataFrame, bounds: Mapping[str, KeyRange], widen: float = 1.0
) -> dict[str, tuple[float, float]]:
    """Each fitted key's (low, high): its interval (widened to the bootstrap's if that is
    wider), each end ``widen`` times as far from the value, within the key's bounds (its
    ``[identify.keys]`` range: where it may be at all)."""
    box = {}
    for row in frame.to_dict("records"):
        finite = math.isfinite(row["low"]) and math.isfinite(row["high"])
        if row["status"] != "fitted" or not finite:
            continue
        low, high = row["low"], row["high"]
        if math.isfinite(row.get("boot_low", math.nan)):
            low, high = min(low, row["boot_low"]), max(high, row["boot_high"])
        value, key = row["value"], row["key"]
        box[key] = (
            max(value - widen * (value - low), bounds[key].low),
            min(value + widen * (high - value), bounds[key].high),
        )
    return box


def _conditions(
    box: dict[str, tuple[float, float]], kind: Box, n: int, seed: int
) -> dict[str, Any]:
    if kind == "grid":
        return {"grid": {key: [_round(low), _round(high)] for key, (low, high) in box.items()}}
    random: dict[str, Any] = {"n": n, "seed": seed}
    for key, (low, high) in box.items():
        random[key] = {
            "dist": "uniform",
            "mean": _round(0.5 * (low + high)),
            "spread": _round(0.5 * (high - low)),
        }
    return {"random": random}


def robust_tune_text(
    template: Path,
    values: dict[str, float],
    box: dict[str, tuple[float, float]],
    header: str,
    kind: Box = "random",
    n: int = 16,
    seed: int = 1,
) -> str:
    """The robust tuning's file: the template with the plant and the box written in.

    Parameters
    ----------
    template : Path
        An experiment file with a ``[tune]`` table, or a tune file with
        ``[tune] experiment``.
    values : dict
        Dotted key -> its identified value (fitted and held keys).
    box : dict
        Fitted key -> (low, high), the scenario box.
    header : str
        A comment put at the top.
    kind : {"random", "grid"}
    n : int
        Points of a random box, and of the validation's sample.
    seed : int
        Of the box's sample (the validation's is ``seed + 1``).

    Raises
    ------
    UserError
        When no key has a finite interval, or the grid has too many corners.
    """
    import tomlkit

    from ehcli.tune.output import set_dotted_toml

    tune = read_toml(template)["tune"]  # the command checked that there is one
    if not box:
        raise UserError("--write-tune: no fitted key has a finite interval to make a box of")
    if kind == "grid" and 2 ** len(box) > MAX_CORNERS:
        raise UserError(
            f"--box grid: {len(box)} keys make {2 ** len(box)} corners (at most "
            f"{MAX_CORNERS}); use --box random"
        )
    target = tune.get("experiment")
    if isinstance(target, str):  # a tune file: the experiment it names, with this [tune]
        experiment_path = template.parent / target
        document = tomlkit.parse(_text(experiment_path))
        table = tomlkit.parse(_text(template))["tune"]
        del table["experiment"]
        document["tune"] = table
    else:
        document = tomlkit.parse(_text(template))
    for key, value in values.items():
        set_dotted_toml(document, key, _round(value))
    table = document["tune"]
    table["conditions"] = _conditions(box, kind, n, seed)
    validation: dict[str, Any] = {}
    previous = table.get("validation")
    if isinstance(previous, dict) and "replicates" in previous:
        validation["replicates"] = previous["replicates"]
    validation.update(_conditions(box, "random", n, seed + 1))
    table["validation"] = validation
    text = tomlkit.dumps(document)
    return "".join(f"# {line}\n" for line in header.splitlines()) + text


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"--tune {path}: cannot read: {exc}") from None
