"""The anchors' tests need the optional packages of the ``anchors`` extra: without them they skip, except
under CI=true, where the test command installs every extra and a missing package is a failure."""

from __future__ import annotations

import importlib
import os

import pytest


def need(module: str):
    """``module`` imported; a skip where it is missing (an import error under CI=true)."""
    if os.environ.get("CI") == "true":
        return importlib.import_module(module)
    return pytest.importorskip(module)


def need_zoo() -> None:
    """rl_zoo3's files are present (read without importing the package)."""
    if os.environ.get("CI") == "true":
        return
    if importlib.util.find_spec("rl_zoo3") is None:
        pytest.skip("rl_zoo3 is not installed (pip install -e .[anchors])")
