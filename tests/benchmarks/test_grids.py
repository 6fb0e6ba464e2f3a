"""The committed grid files (benchmarks/grids/*.yaml) pass every check a bench makes before its first run."""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

from siac.bench.grid import Grid

GRIDS = sorted((Path(__file__).resolve().parents[2] / "benchmarks" / "grids").glob("*.yaml"))


@pytest.mark.parametrize("path", GRIDS, ids=[p.stem for p in GRIDS])
def test_a_committed_grid_validates(path, tmp_path):
    missing = [m for m in ("stable_baselines3", "rl_zoo3") if importlib.util.find_spec(m) is None]
    if missing and os.environ.get("CI") == "true":
        pytest.fail(f"the anchors extra ({', '.join(missing)}) is missing, which CI installs")
    if missing:
        pytest.skip(f"the grids' SB3 arms need the anchors extra: pip install -e .[anchors] ({', '.join(missing)})")
    runs = Grid.from_yaml(path).validate(tmp_path / "grid")
    assert runs and len({r.key for r in runs}) == len(runs)
