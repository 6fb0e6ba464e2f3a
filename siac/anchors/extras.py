"""The optional packages of the anchors (the ``anchors`` extra): imported on first use, with one clear
message where one is missing."""

from __future__ import annotations

import importlib
from importlib import metadata
from types import ModuleType

from siac.core.errors import UserError

#: Import name -> distribution name of each optional package the anchors use.
PACKAGES = {"stable_baselines3": "stable-baselines3", "sb3_contrib": "sb3-contrib", "rl_zoo3": "rl_zoo3"}
INSTALL_HINT = "pip install -e .[anchors]"


class MissingExtraError(UserError):
    """An optional package of the ``anchors`` extra is not installed."""


def require(module: str) -> ModuleType:
    """Import ``module``, one of :data:`PACKAGES`; a :class:`MissingExtraError` naming the extra if absent."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.split(".")[0] != module.split(".")[0]:
            raise
        raise MissingExtraError(f"{PACKAGES.get(module, module)} is not installed; the SB3 anchors need the "
                                f"'anchors' extra: {INSTALL_HINT}") from None


def version(distribution: str) -> str | None:
    """The installed version of ``distribution``, or None."""
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, str | None]:
    """The installed versions of the packages an anchor run depends on (what config.yaml records)."""
    return {name: version(name) for name in ("stable-baselines3", "sb3-contrib", "rl_zoo3", "torch", "gymnasium")}
