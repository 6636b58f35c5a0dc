"""Fake third-party distributions for the plugin-loading tests.

:func:`install` writes a distribution (a ``.dist-info`` folder with its
``entry_points.txt``, and its modules) into a folder that a subprocess then
gets on its ``PYTHONPATH``: importlib.metadata finds it as if pip had
installed it. Each fake plugin imports ``ehcli.api`` only, like a real one.
"""

from __future__ import annotations

import os
import subprocess
import textwrap
from pathlib import Path

from tests.conftest import EHCLI

__all__ = ["BROKEN", "LEGACY", "VISCOUS", "install", "install_broken", "run_ehcli"]

GROUPS = {"controller": "ehcli.controllers", "friction": "ehcli.friction"}


def install(
    root: Path,
    distribution: str,
    plugins: dict[tuple[str, str], str],
    modules: dict[str, str],
    version: str = "0.1",
) -> None:
    """Write distribution ``distribution`` into ``root``.

    Parameters
    ----------
    plugins : dict
        ``(kind, name) -> "module:Class"``.
    modules : dict
        Module name -> its source (dedented).
    """
    info = root / f"{distribution.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        f"Metadata-Version: 2.1\nName: {distribution}\nVersion: {version}\n"
    )
    lines = []
    for kind, group in GROUPS.items():
        entries = [f"{name} = {target}" for (k, name), target in plugins.items() if k == kind]
        if entries:
            lines += [f"[{group}]", *entries, ""]
    (info / "entry_points.txt").write_text("\n".join(lines))
    # the modules it holds, as setuptools writes them (importlib's packages_distributions)
    (info / "top_level.txt").write_text("".join(f"{module}\n" for module in modules))
    for module, source in modules.items():
        (root / f"{module}.py").write_text(textwrap.dedent(source))


def run_ehcli(root: Path, *args, cwd: Path) -> subprocess.CompletedProcess:
    """``ehcli ARGS`` as a process, with the fake distributions of ``root`` installed."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [*EHCLI, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd, timeout=300
    )


_HEADER = """
import numpy as np
from ehcli.api import Controller, FrictionModel, PluginParams, friction_kernel


@friction_kernel
def zero_kernel(v, f_other, z, params, out):
    out[0] = 0.0
    out[1] = 0.0
"""

#: One broken contract each: name -> (kind, class source, what ``ehcli plugins`` must say).
BROKEN: dict[str, tuple[str, str, str]] = {
    "kernel-plain": (
        "friction",
        """
        def plain(v, f_other, z, params, out):
            out[0] = 0.0

        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = plain
        """,
        "kernel is a plain Python function, not a numba cfunc",
    ),
    "kernel-signature": (
        "friction",
        """
        from numba import cfunc, types

        @cfunc(types.float64(types.float64, types.float64))
        def other(v, f_other):
            return 0.0

        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = other
        """,
        "kernel is a cfunc of signature (float64, float64) -> float64, not the contract's",
    ),
    "no-step": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"
        """,
        "does not override step(t, meas, ref)",
    ),
    "step-arity": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas):
                return np.zeros(self.n)
        """,
        "step(t, meas) does not take the contract's (t, meas, ref)",
    ),
    "wrong-shape": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas, ref):
                return np.zeros(self.n + 1)
        """,
        "smoke step on 2 cases: step() returned shape (3,) for n = 2; expected (2,)",
    ),
    "not-float": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas, ref):
                return ["open", "shut"]
        """,
        "smoke step on 2 cases: step() returned list, not an array of floats",
    ),
    "non-finite": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas, ref):
                return meas.p_load / 0.0 * 0.0
        """,
        "step() returned a non-finite command on nominal inputs",
    ),
    "raises": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas, ref):
                raise KeyError("gain")
        """,
        "smoke step on 2 cases raised KeyError: 'gain'",
    ),
    "no-api-version": (
        "controller",
        """
        class Plugin(Controller):
            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        "declares no api_version (required since plugin API 2.0): declare api_version = "
        '"2.0" (ehcli>=0.2) or "2.1" (ehcli>=0.3), the lowest with what the plugin uses',
    ),
    "api-1": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "1.0"
            kernel = zero_kernel
        """,
        "written for plugin API 1.x, this ehcli 0.3.0 has plugin API 2.1; port it by "
        'CHANGELOG.md, Plugin API 2.0, "To port one"',
    ),
    "api-newer": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.9"

            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        "api_version '2.9' is newer than this ehcli's plugin API 2.1 (ehcli 0.3.0): "
        'upgrade ehcli, or declare api_version = "2.0" (ehcli>=0.2) or "2.1" (ehcli>=0.3)',
    ),
    "api-major-only": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2"

            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        "api_version '2' is not MAJOR.MINOR: declare api_version =",
    ),
    "api-3": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "3.0"
            kernel = zero_kernel
        """,
        "api_version '3.0': written for plugin API 3.x, this ehcli 0.3.0 has plugin API 2.1",
    ),
    "api-number": (
        "controller",
        """
        class Plugin(Controller):
            api_version = 2.0

            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        'api_version must be a string, not 2.0: declare api_version = "2.0"',
    ),
    "not-subclass": (
        "controller",
        """
        class Plugin:
            api_version = "2.0"

            class Params(PluginParams):
                pass

            def step(self, t, meas, ref):
                return 0.0
        """,
        "is not a subclass of ehcli.api.Controller",
    ),
    "friction-not-subclass": (
        "friction",
        """
        class Plugin(Controller):
            api_version = "2.0"

            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        "is not a subclass of ehcli.api.FrictionModel",
    ),
    "states-negative": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel
            n_states = -1
        """,
        "n_states must be a non-negative int, not -1",
    ),
    "states-fraction": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel
            n_states = 1.5
        """,
        "n_states must be a non-negative int, not 1.5",
    ),
    "states-bool": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel
            n_states = True
        """,
        "n_states must be a non-negative int, not True",
    ),
    "states-undeclared-type": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel
            n_states = 1
            STATES = {"z": ("m", "", "z")}
        """,
        "STATES['z'] is tuple, not an ehcli.api.Signal",
    ),
    "params-not-pydantic": (
        "controller",
        """
        class Plugin(Controller):
            api_version = "2.0"
            Params = dict

            def step(self, t, meas, ref):
                return np.zeros(self.n)
        """,
        "has no Params (a pydantic model",
    ),
    "bad-estimate": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel

            def estimate(self, v):
                return np.zeros(3)
        """,
        "smoke step on 2 cases: estimate(v) must return 2 finite forces",
    ),
    "bad-kernel-params": (
        "friction",
        """
        class Plugin(FrictionModel):
            api_version = "2.0"
            kernel = zero_kernel

            def kernel_params(self):
                return np.full((self.n, 2), np.inf)
        """,
        "smoke step on 2 cases: kernel_params() is not finite",
    ),
}


#: A working controller that prints (at import and in step) and warns: the loader keeps
#: the listing clean.
CHATTY = """
import warnings

print("chatty imported")


class Plugin(Controller):
    api_version = "2.0"

    def step(self, t, meas, ref):
        print("stepping at", t)
        warnings.warn("chatty plugin")
        return np.zeros(self.n)
"""


#: Plugins written for API 1.x as they were: importing a 1.x module. Name -> (kind, source).
LEGACY: dict[str, tuple[str, str]] = {
    "legacy-contracts": (
        "friction",
        """
        import numpy as np
        from ehcli.contracts import FrictionModel, PluginParams, friction_kernel


        class Plugin(FrictionModel):
            api_version = "1.0"
        """,
    ),
    "legacy-control": (
        "controller",
        """
        from ehcli.api import Controller
        from ehcli.control import VelocitySource


        class Plugin(Controller):
            api_version = "1.0"
        """,
    ),
    "legacy-plugins": (
        "controller",
        """
        from ehcli.plugins import load_plugin
        """,
    ),
}


def install_broken(root: Path) -> None:
    """Every plugin of :data:`BROKEN` and :data:`LEGACY`, each in a distribution of its
    own (``fake-<name>``), and :data:`CHATTY` as ``fake-chatty``."""
    for name, (kind, source, _) in BROKEN.items():
        module = "fake_" + name.replace("-", "_")
        install(
            root,
            f"fake-{name}",
            {(kind, name): f"{module}:Plugin"},
            {module: _HEADER + textwrap.dedent(source)},
        )
    for name, (kind, source) in LEGACY.items():
        module = "fake_" + name.replace("-", "_")
        install(root, f"fake-{name}", {(kind, name): f"{module}:Plugin"}, {module: source})
    install(
        root,
        "fake-chatty",
        {("controller", "chatty"): "fake_chatty:Plugin"},
        {"fake_chatty": _HEADER + CHATTY},
    )


#: Viscous friction b v (b = 3000 N s/m by default), so that a run shows which model ran:
#: what a second distribution offers under a name another has too.
VISCOUS = """
import numpy as np
from pydantic import Field
from ehcli.api import FrictionModel, PluginParams, friction_kernel


@friction_kernel
def viscous(v, f_other, z, params, out):
    out[0] = params[0] * v
    out[1] = 0.0


class Viscous(FrictionModel):
    \"\"\"Another distribution's `none`: strong viscous friction, so a run shows which ran.\"\"\"

    api_version = "2.0"

    class Params(PluginParams):
        b: float = Field(3000.0, ge=0.0, description="viscous coefficient, N s/m")

    kernel = viscous

    def kernel_params(self):
        return np.column_stack([self.params.b])

    def estimate(self, v):
        return self.params.b * np.asarray(v)
"""
