"""Robust tuning beats nominal tuning where it matters (issue 23): C2 with Karnopp friction,
tuned once at the nominal point and once over the corners of frequency 0.5-2 Hz x c_neg
5e9-8e9, then both checked on the same held-out random sample of that box (noise seeds
neither search drew). The robust best's worst held-out scenario is lower."""

import copy

import pandas as pd

from tests.conftest import base_experiment

KEYS = {
    "controller.K3": {"low": 5e-12, "high": 1e-10, "scale": "log"},
    "controller.rho_K": {"low": 1e-8, "high": 2e-6, "scale": "log"},
}
#: Held out: 8 random points of the box, two noise replicates each.
VALIDATION = {
    "replicates": 2,
    "random": {
        "n": 8,
        "seed": 11,
        "reference.frequency": {"dist": "uniform", "mean": 1.25, "spread": 0.75},
        "plant.c_neg": {"dist": "uniform", "mean": 6.5e9, "spread": 1.5e9},
    },
}


def _c2_with_friction() -> dict:
    doc = base_experiment(
        experiment={"duration": 4.0},
        sensors={"position_noise": 1e-6, "pressure_noise": 2e4},
        friction={"model": "karnopp-stribeck"},
    )
    doc["controller"]["friction_feedforward"] = True
    doc["metrics"] = {"start": 2.0}
    return doc


def test_the_robust_best_has_a_lower_worst_case_on_held_out_conditions(
    write_experiment, cli, tmp_path
):
    tune = {"keys": KEYS, "replicates": 2, "population": 8, "budget": 64, "seed": 1}
    nominal = _c2_with_friction()
    nominal["tune"] = {**tune, "name": "nominal", "validation": VALIDATION}
    robust = copy.deepcopy(nominal)
    robust["tune"].update(
        name="robust",
        aggregate="worst",
        conditions={"grid": {"reference.frequency": [0.5, 2.0], "plant.c_neg": [5e9, 8e9]}},
    )
    worst = {}
    for doc in (nominal, robust):
        name = doc["tune"]["name"]
        result = cli("tune", write_experiment(doc, f"{name}.toml"))
        assert result.exit_code == 0, result.output
        table = pd.read_parquet(tmp_path / "results" / name / "validation.parquet")
        best = table[table["candidate"] == "best"]
        assert len(best) == 8 and (best["status"] == "ok").all()
        # both checked on the same conditions: the held-out set does not depend on the search
        worst[name] = best.set_index("scenario")["objective"]
    pd.testing.assert_index_equal(worst["nominal"].index, worst["robust"].index)
    print(
        f"held-out worst scenario: nominal best {worst['nominal'].max():.1f} N, "
        f"robust best {worst['robust'].max():.1f} N"
    )
    assert worst["robust"].max() < worst["nominal"].max()
