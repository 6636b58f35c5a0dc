"""Help for every command (issue 15 item 7): text for every option, an example per
command, -h, and the exit codes and shell completion in `ehcli --help`."""

import os
import re
import subprocess
import sys
from pathlib import Path

import click
import pytest

from ehcli.cli import main


def _commands(group: click.Group, prefix: tuple[str, ...] = ()):
    # list_commands and get_command: ehcli's group loads its commands when asked
    context = click.Context(group)
    for name in group.list_commands(context):
        command = group.get_command(context, name)
        assert command is not None, name
        yield (*prefix, name), command
        if isinstance(command, click.Group):
            yield from _commands(command, (*prefix, name))


COMMANDS = list(_commands(main))


@pytest.mark.parametrize("path, command", COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_every_command_has_examples_and_every_option_help(path, command, cli):
    result = cli(*path, "-h")
    assert result.exit_code == 0, result.output
    assert "Examples:" in result.output and "ehcli " in result.output.split("Examples:")[1]
    for parameter in command.params:
        if isinstance(parameter, click.Option) and parameter.name != "help":
            assert parameter.help, f"ehcli {' '.join(path)} {parameter.opts[0]} has no help"
    # the summary in `ehcli -h` is the whole first sentence, not cut short (identify's
    # was "Fit a friction model by eq.")
    summary = command.get_short_help_str(limit=200)
    assert len(summary.split()) >= 4 and not summary.endswith(("...", "eq.")), summary


def test_validate_loads_no_other_command():
    # `ehcli validate` starts fast: the plotting, comparing, plugin-listing and
    # identifying commands' modules stay unimported
    code = (
        "import sys; from ehcli.cli import main\n"
        "try:\n    main(['validate', sys.argv[1]])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('ehcli.cli.')))"
    )
    experiment = Path(__file__).parents[1] / "experiments/paper/fig14-c2.toml"
    out = subprocess.run(
        [sys.executable, "-c", code, str(experiment)], capture_output=True, text=True, check=True
    ).stdout.splitlines()[-1]
    assert out == "['ehcli.cli.running']", out


def test_main_help_says_exit_codes_and_completion(cli):
    text = cli("-h").output
    assert "Exit status:" in text and "130" in text and "_EHCLI_COMPLETE=bash_source" in text


def test_shell_completion_script_is_generated():
    env = {**os.environ, "_EHCLI_COMPLETE": "bash_source"}
    script = Path(sys.executable).parent / "ehcli"  # the installed command, as a shell runs it
    out = subprocess.run([str(script)], env=env, capture_output=True, text=True, check=True)
    assert "complete" in out.stdout and "_ehcli_completion" in out.stdout


def _shipped_run_names() -> set[str]:
    import tomllib

    names = set()
    for path in (Path(__file__).parents[1] / "experiments").rglob("*.toml"):
        name = tomllib.loads(path.read_text(encoding="utf-8")).get("experiment", {}).get("name")
        if name:
            names.add(name)
    return names


@pytest.mark.parametrize(
    "path, command", [((), main), *COMMANDS], ids=["ehcli", *(" ".join(p) for p, _ in COMMANDS)]
)
def test_help_examples_name_shipped_files_and_the_runs_they_make(path, command, cli):
    # issue 27: examples used results/fig15-c2ff and sweep.toml, which nothing shipped makes
    repo = Path(__file__).parents[1]
    examples = cli(*path, "-h").output.split("Examples:")[1]
    made = set(re.findall(r"--out (results/[\w.-]+)", examples))
    made |= {f"results/{n}" for n in _shipped_run_names()}
    for run in re.findall(r"results/[\w.+-]+", examples):
        assert run.split(".history")[0] in made, f"{run} in `ehcli {' '.join(path)} -h`"
    written = set(re.findall(r"ehcli new (\S+)", examples))
    for toml in re.findall(r"(?<![\w/-])([\w./-]+\.toml)", examples):
        shipped = (repo / toml).is_file()
        output = toml in written or re.search(
            rf"(-o|--write-toml|--write-tune|>) {re.escape(toml)}", examples
        )
        assert shipped or output, f"{toml} in `ehcli {' '.join(path)} -h` is not shipped"
