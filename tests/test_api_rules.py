"""Plugin API 2 as an experiment file meets it: the config rules, validation with
the experiment's context, needs, and signals with units and plot groups.

Each refusal is checked through the real CLI at ``ehcli validate`` (exit 2,
one line naming the file, table and key) and leaves nothing in results/.
"""

import json

import pyarrow.parquet as pq
import pytest

from ehcli.analysis.plot import default_panels
from ehcli.store import RunFolder
from tests.conftest import REPO, base_experiment


def refused(cli, path, *fragments):
    result = cli("validate", path)
    assert result.exit_code == 2, result.output
    line = result.output.strip()
    assert "\n" not in line and "Traceback" not in line
    for fragment in fragments:
        assert fragment in line, line
    return line


def test_a_key_in_the_table_and_in_the_models_subtable_is_an_error(cli, write_experiment):
    doc = base_experiment()
    doc["controller"]["alleyne-c2"] = {"K3": 3.0e-11}
    refused(
        cli,
        write_experiment(doc),
        "[controller] K3",
        "[controller.alleyne-c2] K3",
        "the same key twice",
    )


def test_subtables_for_every_model_of_a_sweep_are_fine(cli, write_experiment):
    doc = base_experiment(
        friction={"model": "coulomb", "coulomb": {"Fc": 50.0}, "lugre": {"Fc": 60.0, "Fs": 90.0}},
        sweep={"grid": {"friction.model": ["coulomb", "lugre"]}},
    )
    result = cli("validate", write_experiment(doc))
    assert result.exit_code == 0, result.output
    assert "2 case(s)" in result.output


@pytest.mark.parametrize("how", ["sweep", "set"])
def test_a_key_for_a_model_no_case_selects_is_an_error(cli, write_experiment, how):
    doc = base_experiment(friction={"model": "karnopp-stribeck"})
    args = []
    if how == "sweep":
        doc["sweep"] = {"grid": {"friction.lugre.sigma0": [1.0e5, 1.0e6]}}
    else:
        args = ["--set", "friction.lugre.sigma0=1e5"]
    result = cli("validate", write_experiment(doc), *args)
    assert result.exit_code == 2, result.output
    assert "friction.lugre.sigma0" in result.output and "no case selects" in result.output


def test_a_swept_key_still_has_its_file_value_validated(cli, write_experiment):
    # the sweep replaces K3 in every case, but K3 = -1 in the file is still wrong
    doc = base_experiment(sweep={"grid": {"controller.K3": [1.0e-11, 2.0e-11]}})
    doc["controller"]["K3"] = -1.0
    refused(cli, write_experiment(doc), "[controller] K3", "greater than 0")


@pytest.mark.parametrize(
    "table, key",
    [
        ("controller", "velocity_cutoff"),
        ("controller", "force_estimate_cutoff"),
        ("controller", "pressure_cutoff"),
    ],
)
def test_a_cutoff_at_or_above_nyquist_is_exit_2_at_validate(
    cli, write_experiment, tmp_path, table, key
):
    doc = base_experiment()
    doc[table][key] = 600.0  # sample rate 1 kHz: Nyquist 500 Hz
    refused(cli, write_experiment(doc), f"[{table}] {key}", "Nyquist", "500 Hz")
    assert cli("run", write_experiment(doc)).exit_code == 2
    assert not (tmp_path / "results").exists(), "a refused run writes nothing"


def test_the_pi_and_c1_cutoffs_and_the_butterworth_estimator_are_checked(cli, write_experiment):
    doc = base_experiment(experiment={"sample_rate": 250.0})
    doc["controller"] = {"model": "pi", "pressure_cutoff": 125.0}
    refused(cli, write_experiment(doc), "[controller] pressure_cutoff", "125 Hz")
    doc["controller"] = {"model": "alleyne-c1", "velocity_cutoff": 50.0, "derivative_cutoff": 200.0}
    refused(cli, write_experiment(doc), "[controller] derivative_cutoff")
    doc = base_experiment(estimator={"model": "butterworth", "cutoff": 500.0})
    refused(cli, write_experiment(doc), "[estimator] cutoff", "Nyquist")


def test_needs_the_estimator_and_the_true_state(cli, write_experiment):
    refused(
        cli,
        write_experiment(
            base_experiment(controller={"velocity": "kalman"}, estimator={"model": "none"})
        ),
        "[controller] velocity",
        "estimator",
        '[estimator] model is "none"',
    )
    replay = REPO / "experiments/replay/vtnsi-act5.toml"
    result = cli("validate", replay, "--set", 'controller.velocity="true"')
    assert result.exit_code == 2, result.output
    assert "[controller] velocity" in result.output and "replay has no true state" in (
        result.output
    )


def test_a_true_velocity_run_carries_the_note_from_needs(cli, write_experiment, tmp_path):
    result = cli(
        "run",
        write_experiment(base_experiment(controller={"velocity": "true"})),
        "--out",
        tmp_path / "run",
    )
    assert result.exit_code == 0, result.output
    assert "note: analysis only" in result.output and "velocity = 'true'" in result.output
    info = RunFolder(tmp_path / "run").info()
    assert info["notes"] and "true state" in info["notes"][0]


def test_signals_are_stored_with_units_groups_and_labels(cli, write_experiment, tmp_path):
    doc = base_experiment(friction={"model": "lugre"})
    assert cli("run", write_experiment(doc), "--out", tmp_path / "run").exit_code == 0
    folder = RunFolder(tmp_path / "run")
    schema = pq.read_schema(folder.part(0))
    ka = schema.field("ctrl.Ka_pos").metadata
    assert ka[b"unit"] == b"s" and ka[b"group"] == b"adaptation"
    assert ka[b"label"].decode() == "K̂a+"
    assert schema.field("ctrl.x3d").metadata[b"unit"] == b"Pa"
    # LuGre's bristle deflection, declared in STATES, is recorded as friction.z [m]
    z = schema.field("friction.z")
    assert z.metadata[b"unit"] == b"m"
    frame, _ = folder.read_case(0)
    assert frame["friction.z"].abs().max() > 0.0, "the bristles deflect under load"
    # the plot puts each group on its own axis: K̂a+ and K̂a- together
    panels = default_panels(list(frame.columns), folder.signal_info(0))
    assert ["ctrl.Ka_pos", "ctrl.Ka_neg"] in panels and ["friction.z"] in panels
    info = json.loads((tmp_path / "run" / "run.json").read_text())
    ran = info["plugins"]["controller:alleyne-c2"]
    assert ran["distribution"] == "ehcli-builtin" and ran["class"].endswith(":AlleyneC2")
    assert info["plugins"]["friction:lugre"]["api_version"] == "2.1"


def test_the_plot_labels_a_group_axis_with_symbols_and_unit(cli, write_experiment, tmp_path):
    from ehcli.analysis.plot import make_figure

    assert (
        cli(
            "run",
            write_experiment(base_experiment()),
            "--out",
            tmp_path / "run",
        ).exit_code
        == 0
    )
    figure = make_figure([tmp_path / "run"])
    labels = [ax.get_ylabel() for ax in figure.axes]
    assert "K̂a+, K̂a- [s]" in labels, labels


def test_a_dist_name_model_takes_its_subtable_and_prefer_is_a_key(cli, write_experiment, tmp_path):
    doc = base_experiment(
        friction={"model": "ehcli-builtin:lugre", "lugre": {"sigma0": 5.0e5}},
        plugins={"prefer": ["ehcli-builtin"]},
    )
    assert cli("run", write_experiment(doc), "--out", tmp_path / "run").exit_code == 0
    ran = RunFolder(tmp_path / "run").experiment()
    assert ran["friction"]["lugre"]["sigma0"] == 5.0e5
    info = RunFolder(tmp_path / "run").info()
    assert info["plugins"]["friction:ehcli-builtin:lugre"]["distribution"] == "ehcli-builtin"
    # the subtable is the chosen model's: a key in both is refused
    doc["friction"]["sigma0"] = 1.0e6
    refused(cli, write_experiment(doc), "[friction] sigma0", "[friction.lugre] sigma0")
    doc = base_experiment(plugins={"prefer": "ehcli"})
    refused(cli, write_experiment(doc), "[plugins] prefer")
