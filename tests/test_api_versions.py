"""Each plugin API version ships with a release a dependency can require, and the
package, CHANGELOG, docs and shipped plugins all say the same (issue 28, item 2)."""

import re
import tomllib
from importlib.metadata import EntryPoint

import pytest

import ehcli
from ehcli import API_VERSION
from ehcli.plugin.versions import API_RELEASES, api_version_problem, version_advice
from tests.conftest import REPO


def _release(text: str) -> tuple[int, ...]:
    return tuple(int(part) for part in text.split("."))


def _project(path) -> dict:
    return tomllib.loads(path.read_text())["project"]


def test_this_api_version_is_released_with_a_version_a_pin_can_require():
    released = _release(API_RELEASES[API_VERSION])
    assert _release(_project(REPO / "pyproject.toml")["version"]) >= released
    assert _release(ehcli.__version__) >= released, "reinstall: make setup"
    assert list(API_RELEASES) == sorted(API_RELEASES, key=_release), "in order"
    releases = [_release(r) for r in API_RELEASES.values()]
    assert releases == sorted(set(releases)), "one release per API version"


def test_the_changelog_and_the_docs_give_each_api_version_its_release():
    changelog = (REPO / "CHANGELOG.md").read_text()
    headings = dict(re.findall(r"^### (\d+\.\d+) \(ehcli (\d+\.\d+\.\d+)\)$", changelog, re.M))
    assert headings == API_RELEASES
    docs = (REPO / "docs" / "plugins.md").read_text()
    assert f"# Writing ehcli plugins (plugin API {API_VERSION})" in docs
    major = API_VERSION.split(".")[0]
    for api, release in API_RELEASES.items():
        if api.split(".")[0] == major:
            pin = "ehcli>=" + ".".join(release.split(".")[:2])
            row = rf'^\| `"{re.escape(api)}"`[^|]*\| ehcli {re.escape(release)} \| `{pin}` \|$'
            assert re.search(row, docs, re.M), (api, release)
            assert f'"{api}" ({pin})' in version_advice()


@pytest.mark.parametrize("distribution", ["ehcli-builtin", "ehcli-plugin-template"])
def test_each_shipped_plugin_requires_the_ehcli_of_the_api_it_declares(distribution, monkeypatch):
    """A plugin declaring 2.1 with `ehcli>=0.2` would install beside an ehcli that
    refuses it: the dependency must guarantee the declared API."""
    folder = REPO / "plugins" / distribution
    project = _project(folder / "pyproject.toml")
    (pin,) = [d for d in project["dependencies"] if d.startswith("ehcli")]
    minimum = _release(re.fullmatch(r"ehcli>=([\d.]+)", pin.replace(" ", ""))[1])
    monkeypatch.syspath_prepend(str(folder))
    declared = set()
    for group in project["entry-points"].values():
        for name, target in group.items():
            cls = EntryPoint(name, target, "ehcli").load()
            assert api_version_problem(cls.api_version) is None, (name, cls.api_version)
            assert minimum[:2] >= _release(API_RELEASES[cls.api_version])[:2], (name, pin)
            declared.add(cls.api_version)
    # the distribution asks no more than its plugins need: the highest they declare
    highest = max(declared, key=_release)
    assert minimum[:2] == _release(API_RELEASES[highest])[:2], (pin, declared)
