"""The committed grid files (benchmarks/grids/*.yaml) pass every check a bench makes before its first run."""

from __future__ import annotations

from pathlib import Path

import pytest

from siac.bench.grid import Grid
from tests.anchors.conftest import need, need_zoo

GRIDS = sorted((Path(__file__).resolve().parents[2] / "benchmarks" / "grids").glob("*.yaml"))


@pytest.mark.parametrize("path", GRIDS, ids=[p.stem for p in GRIDS])
def test_a_committed_grid_validates(path, tmp_path):
    need("stable_baselines3")  # the grids' SB3 arms (the anchors extra; a failure under CI=true)
    need_zoo()
    runs = Grid.from_yaml(path).validate(tmp_path / "grid")
    assert runs and len({r.key for r in runs}) == len(runs)
