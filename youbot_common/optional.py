"""Optional packages (the extras of the distribution), imported on first use with a clear
message when they are missing: what needs the package and the ``pip install`` that adds it.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from youbot_hil.common.errors import ConfigError

EXTRAS: dict[str, tuple[str, str]] = {
    "matplotlib": ("matplotlib", "plot"),
    "cantools": ("cantools", "dbc"),
    "pink": ("pin-pink", "bench"),
    "pysoem": ("pysoem", "ethercat"),
}
"""import name -> (distribution, extra of youbot-hil that installs it)."""


def require(module: str, purpose: str) -> ModuleType:
    """Import ``module`` (a key of :data:`EXTRAS`) or raise ConfigError naming ``purpose``
    and the install command, e.g. ``--plot needs matplotlib: pip install 'youbot-hil[plot]'``.
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        dist, extra = EXTRAS.get(module.split(".", maxsplit=1)[0], (module, "dev"))
        raise ConfigError(
            f"{purpose} needs the Python package {dist!r}, which is not installed "
            f"({exc}): pip install 'youbot-hil[{extra}]'"
        ) from exc
