"""``benchmarks/fig8.sh`` on a tiny grid: it trains, keeps the finished runs' records without checkpoints, and
a fresh directory restored from them trains nothing again and reports the same numbers."""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

from siac.bench.store import Store
from tests.bench.test_bench_runs import GRID

REPO = Path(__file__).resolve().parents[2]
TINY = GRID.format(steps=200).split("  - {algo: ppo")[0]  # its SIAC arm alone


def _fig8(tmp_path: Path, *args: str) -> str:
    env = {**os.environ, "VENV": str(Path(sys.executable).parents[1]), "GRID": str(tmp_path / "tiny.yaml"),
           "PPO_GRID": "", "KEEP": str(tmp_path / "kept"), "WORKERS": "2"}
    done = subprocess.run(["bash", str(REPO / "benchmarks" / "fig8.sh"), *args], env=env, capture_output=True,
                          text=True, timeout=500)
    assert done.returncode == 0, done.stdout + done.stderr
    return done.stdout + done.stderr


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_fresh_directory_restored_from_the_kept_runs_trains_nothing_again(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    first, report = tmp_path / "a" / "fig8", tmp_path / "report"
    _fig8(tmp_path, str(first), str(report))
    kept = tmp_path / "kept" / "siac-tiny" / "Pendulum-v1"
    assert sorted(p.name for p in kept.iterdir()) == ["seed0", "seed1"]
    assert not list((tmp_path / "kept").rglob("*.pt")) and list(first.rglob("*.pt"))
    report_before = _digests(report)
    shutil.rmtree(report)

    second = tmp_path / "b" / "fig8"  # a machine that kept nothing but the records (same name: the title)
    output = _fig8(tmp_path, str(second), str(report))
    assert "training" not in "".join(p.read_text() for p in (second / "logs").iterdir())
    assert not list(second.rglob("*.pt"))  # nothing trained, so no checkpoint was written
    with Store(second) as store:
        assert [r.status for r in store.rows()] == ["finished", "finished"], output
    assert _digests(second / "runs") == _digests(tmp_path / "kept")
    assert _digests(report) == report_before
