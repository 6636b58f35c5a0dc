"""The template's plugins, registered under their entry-point names for the tests.

``registered_plugins`` makes ehcli see the classes as if the distribution were
installed, in this process and in the ``ehcli`` processes the tests start, so
the tests run from a checkout without ``pip install``; installed, they run the
same (``test_installed_as_a_user_gets_it`` then checks the installed entry points).
"""

from collections.abc import Iterator

import pytest
from ehcli_plugin_template.controller import PressureFeedback
from ehcli_plugin_template.dahl import DahlFriction

from ehcli.api import Controller, FrictionModel, registered_plugins

#: What pyproject.toml's entry points register, by the names experiment files use.
PLUGINS: dict[str, type[Controller] | type[FrictionModel]] = {
    "template-pressure": PressureFeedback,
    "template-dahl": DahlFriction,
}


@pytest.fixture(scope="session")
def plugins() -> Iterator[dict[str, type[Controller] | type[FrictionModel]]]:
    """The template's plugins, registered by name for the test's duration."""
    with registered_plugins(PLUGINS):
        yield PLUGINS
