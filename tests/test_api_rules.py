"""Plugin API 2 as an experiment file meets it: the config rules, validation with
the experiment's context, needs, and signals with units and plot groups.

Each refusal is checked through the real CLI at ``ehcli validate`` (exit 2,
one line naming the file, table and key) and leaves nothing in results/.
"""

import json

import pandas as pd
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


@pytest.fixture
def two_viscous(tmp_path, monkeypatch):
    """`viscous` from two distributions, ehcli-extra and other-extra, installed in this
    process (their folder on sys.path, the registry's discovery redone)."""
    import ehcli.plugin.registry as registry
    from tests.fakes import VISCOUS, install

    root = tmp_path / "site"
    for dist in ("ehcli-extra", "other-extra"):
        module = dist.replace("-", "_")
        install(root, dist, {("friction", "viscous"): f"{module}:Viscous"}, {module: VISCOUS})
    monkeypatch.syspath_prepend(str(root))
    registry._forget()
    yield
    registry._forget()  # sys.path is put back after this: discover again without them


def test_dist_name_in_subtables_sweep_and_set_keys(two_viscous, cli, write_experiment, tmp_path):
    """`[friction."dist:name"]`, `[friction.name]` with model "dist:name", and the sweep
    and --set keys in either spelling all reach the chosen model (issue 28, item 3)."""

    def run(doc, *args, name="run"):
        ran = cli("run", write_experiment(doc), "--out", tmp_path / name, *args)
        assert ran.exit_code == 0, ran.output
        return pd.read_parquet(tmp_path / name / "cases.parquet")["rms_error"].to_numpy()

    model = "ehcli-extra:viscous"
    assert "offered by several" in refused(
        cli, write_experiment(base_experiment(friction={"model": "viscous"}))
    )
    swept = run(
        base_experiment(
            experiment={"duration": 0.3},
            friction={"model": model, model: {"b": 3000.0}},
            sweep={"grid": {f"friction.{model}.b": [0.0, 3000.0]}},
        ),
        name="swept",
    )
    assert swept[0] != pytest.approx(swept[1], rel=1e-3), "the swept b changes the run"
    # the bare spelling of the chosen model's subtable, though two distributions offer it
    doc = base_experiment(experiment={"duration": 0.3}, friction={"model": model})
    doc["friction"]["viscous"] = {"b": 3000.0}
    assert run(doc, name="bare")[0] == swept[1]
    # --set in the quoted spelling, onto a file without the subtable
    plain = base_experiment(experiment={"duration": 0.3}, friction={"model": model})
    assert run(plain, "--set", f'friction."{model}".b=3000.0', name="set")[0] == swept[1]

    # the same key in two spellings of one subtable is refused, naming both
    path = write_experiment(doc)
    result = cli("validate", path, "--set", f"friction.{model}.b=10.0")
    assert result.exit_code == 2
    assert '[friction.viscous] b and [friction."ehcli-extra:viscous"] b' in result.output
    # another distribution's model of that name is one no case selects
    result = cli("validate", path, "--set", "friction.other-extra:viscous.b=10.0")
    assert result.exit_code == 2
    assert (
        "friction.other-extra:viscous.b: sets a key of friction 'other-extra:viscous', which "
        "no case selects ([friction] model is 'ehcli-extra:viscous')"
    ) in result.output


def test_a_problem_with_a_subtable_key_names_the_subtable(cli, write_experiment):
    """The Nyquist and needs messages name the table the key was written in."""
    doc = base_experiment()
    del doc["controller"]["velocity_cutoff"]
    doc["controller"]["alleyne-c2"] = {"velocity_cutoff": 600.0}
    refused(cli, write_experiment(doc), "[controller.alleyne-c2] velocity_cutoff", "Nyquist")
    doc["controller"]["alleyne-c2"] = {"velocity": "kalman"}
    doc["estimator"] = {"model": "none"}
    refused(cli, write_experiment(doc), "[controller.alleyne-c2] velocity", "needs the estimator")
    doc["controller"] = {"model": "ehcli-builtin:alleyne-c2", "velocity": "kalman"}
    refused(cli, write_experiment(doc), "[controller] velocity", "needs the estimator")


def test_a_case_reads_a_plugin_key_in_every_spelling(write_experiment):
    """Case.value: what `ehcli tune` needs to read a [tune] key of a model's subtable."""
    from ehcli.config import load_experiment

    doc = base_experiment(controller={"model": "ehcli-builtin:alleyne-c2"})
    del doc["controller"]["K3"]
    doc["controller"]["alleyne-c2"] = {"K3": 3.0e-11}
    (case,) = load_experiment(write_experiment(doc)).cases
    for key in (
        "controller.K3",
        "controller.alleyne-c2.K3",
        'controller."ehcli-builtin:alleyne-c2".K3',
        "controller.ehcli-builtin:alleyne-c2.K3",
    ):
        assert case.value(key) == 3.0e-11, key
    assert case.value("controller.alleyne-c1.K3") is None  # not the case's model
    assert case.value("controller.no_such_key") is None
    assert case.value("experiment.duration") == 1.0
    assert case.value("friction.model") == "none"


def test_a_tune_key_of_a_models_subtable_validates(cli, write_experiment):
    doc = base_experiment(controller={"model": "ehcli-builtin:alleyne-c2"})
    doc["tune"] = {
        "budget": 4,
        "keys": {'controller."ehcli-builtin:alleyne-c2".K3': {"low": 1.0e-11, "high": 3.0e-11}},
    }
    del doc["controller"]["K3"]
    result = cli("validate", write_experiment(doc))
    assert result.exit_code == 0, result.output
