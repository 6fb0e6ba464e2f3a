"""siac bench training tiny grids: to completion, killed and resumed, two benches at once, a crashing run,
adopt."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from siac.bench.grid import Grid
from siac.bench.progress import settled
from siac.bench.runner import adopt, export, run_grid, status_text
from siac.bench.store import Store
from siac.core.errors import UserError
from siac.core.rundir import RunDirectory

REPO = Path(__file__).resolve().parents[2]
GRID = """envs: [Pendulum-v1]
seeds: 0-1
total_steps: {steps}
eval_every: 100
eval_episodes: 1
checkpoint_every: 100
arms:
  - {{algo: siac, preset: l5-no-mixed, name: siac-tiny, overrides: {{width: 16, warmup_steps: 64, round_steps: 50,
      iterations: 5, batch_size: 16, buffer_size: 1024}}}}
  - {{algo: ppo, name: ppo-tiny, overrides: {{hidden_sizes: [16], rollout_steps: 100, batch_size: 50, epochs: 1}}}}
"""
FAST = ["--heartbeat", "1", "--stale-after", "20"]


def _grid_file(tmp_path: Path, steps: int) -> Path:
    path = tmp_path / f"grid{steps}.yaml"
    path.write_text(GRID.format(steps=steps))
    return path


def _bench(*args: str, **kwargs) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    return subprocess.Popen([sys.executable, "-m", "siac.cli", "bench", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, **kwargs)


def _hashes(path: Path) -> dict[str, tuple[str, int]]:
    return {str(p.relative_to(path)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
            for p in sorted(path.rglob("*")) if p.is_file()}


def _rerun_to_completion(grid_file: Path, directory: Path) -> dict:
    """Run the bench again on ``directory`` until it ends (it must succeed); the store's rows by key."""
    rerun = _bench("--grid", str(grid_file), "--out", str(directory), "--workers", "2", *FAST)
    output, _ = rerun.communicate(timeout=400)
    assert rerun.returncode == 0, output
    with Store(directory) as store:
        return {r.key: r for r in store.rows()}


@pytest.fixture(scope="module")
def finished_grid(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("grid")
    grid = Grid.from_yaml(_grid_file(tmp, 300))
    assert run_grid(grid, tmp / "g", workers=2, heartbeat_s=1, stale_after_s=20, poll_s=0.5) == 0
    return grid, tmp / "g"


def test_a_tiny_grid_trains_to_completion_and_is_not_redone(finished_grid):
    grid, directory = finished_grid
    with Store(directory) as store:
        rows = store.rows()
    assert [r.status for r in rows] == ["finished"] * 4 and all(r.attempts == 1 for r in rows)
    for r in rows:
        record = RunDirectory(r.run_dir).load()
        assert record.status.value == "finished" and record.summary == r.summary
        assert record.config["total_steps"] == 300 and record.config["eval_every"] == 100
    before = _hashes(directory / "runs")
    assert run_grid(grid, directory, workers=2, heartbeat_s=1, stale_after_s=20, poll_s=0.5) == 0
    assert _hashes(directory / "runs") == before
    table = status_text(directory)
    assert "siac-tiny            Pendulum-v1                         2        0        0       0" in table


def test_adopt_takes_a_matching_run_and_names_the_field_of_a_mismatching_one(finished_grid, tmp_path, capsys):
    grid, directory = finished_grid
    run = directory / "runs" / "siac-tiny" / "Pendulum-v1" / "seed1"
    other = tmp_path / "other"
    with Store(other, create=True) as store:
        runs = grid.validate(other)
        store.initialise(grid.definition_json(), [r.store_row() for r in runs])
    assert adopt(other, [run]) == 0
    assert "as siac-tiny/Pendulum-v1/seed1 (finished)" in capsys.readouterr().out
    with Store(other) as store:
        row = store.row("siac-tiny/Pendulum-v1/seed1")
        assert (row.status, row.run_dir) == ("finished", str(run))
    mismatching = tmp_path / "mismatch"
    path = _grid_file(tmp_path, 300)
    path.write_text(path.read_text().replace("eval_every: 100", "eval_every: 50"))
    grid50 = Grid.from_yaml(path)
    with Store(mismatching, create=True) as store:
        store.initialise(grid50.definition_json(), [r.store_row() for r in grid50.validate(mismatching)])
    assert adopt(mismatching, [run]) == 2
    assert "refused" in (text := capsys.readouterr().out) and "eval_every: 100 != 50" in text


def test_adopt_refuses_a_longer_run_for_a_shorter_grid(finished_grid, tmp_path, capsys):
    _, directory = finished_grid
    shorter, grid200 = tmp_path / "shorter", Grid.from_yaml(_grid_file(tmp_path, 200))
    with Store(shorter, create=True) as store:
        store.initialise(grid200.definition_json(), [r.store_row() for r in grid200.validate(shorter)])
    assert adopt(shorter, [directory / "runs" / "siac-tiny" / "Pendulum-v1" / "seed0"]) == 2
    assert "siac-tiny/Pendulum-v1/seed0: total_steps: 300 != 200" in capsys.readouterr().out
    with Store(shorter) as store:
        assert store.row("siac-tiny/Pendulum-v1/seed0").status == "pending"


def test_exported_finished_runs_restore_into_a_fresh_directory_without_training(finished_grid, tmp_path, capsys):
    grid, directory = finished_grid
    kept = tmp_path / "kept"
    assert export(directory, kept) == 4
    assert "copied 4 finished run(s)" in capsys.readouterr().out
    for arm in ("siac-tiny", "ppo-tiny"):
        for seed in (0, 1):
            run = directory / "runs" / arm / "Pendulum-v1" / f"seed{seed}"
            copy = kept / arm / "Pendulum-v1" / f"seed{seed}"
            assert sorted(p.name for p in copy.iterdir()) == sorted(
                p.name for p in run.iterdir() if p.is_file())  # the record, no checkpoints/
            assert (run / "checkpoints").is_dir() and not (copy / "checkpoints").exists()
            assert RunDirectory(copy).load().summary == RunDirectory(run).load().summary
    fresh = tmp_path / "fresh"
    shutil.copytree(kept, fresh / "runs")
    restored = _hashes(fresh / "runs")
    assert run_grid(grid, fresh, workers=2, heartbeat_s=1, stale_after_s=20, poll_s=0.5) == 0
    assert _hashes(fresh / "runs") == restored  # reopened, not trained again
    # the bench found them finished before starting a worker: no worker log, the counts right at once
    assert "4 run(s) found finished in their run directories" in capsys.readouterr().err
    assert not any((fresh / "logs").glob("*.log"))
    with Store(fresh) as store, Store(directory) as original:
        assert [(r.status, r.summary) for r in store.rows()] == [(r.status, r.summary) for r in original.rows()]


def test_a_bench_given_arms_trains_only_them_and_ends(tmp_path):
    grid = Grid.from_yaml(_grid_file(tmp_path, 300))
    assert run_grid(grid, tmp_path / "g", workers=2, heartbeat_s=1, stale_after_s=20, poll_s=0.3,
                    arms=["ppo-tiny"]) == 0
    with Store(tmp_path / "g") as store:
        status = {r.key: r.status for r in store.rows()}
    assert status == {"siac-tiny/Pendulum-v1/seed0": "pending", "siac-tiny/Pendulum-v1/seed1": "pending",
                      "ppo-tiny/Pendulum-v1/seed0": "finished", "ppo-tiny/Pendulum-v1/seed1": "finished"}
    with pytest.raises(UserError, match="unknown arm sac-tiny; the grid's arms are siac-tiny, ppo-tiny"):
        run_grid(grid, tmp_path / "g", arms=["sac-tiny"])


def test_a_bench_is_settled_when_its_arms_runs_have_finished_or_failed():
    class Row:
        def __init__(self, arm, status):
            self.arm, self.status = arm, status

    rows = [Row("a", "finished"), Row("a", "failed"), Row("b", "running"), Row("c", "pending")]
    assert settled(rows, ["a"])
    assert not settled(rows, ["a", "b"]) and not settled(rows, ["c"]) and not settled(rows, None)
    assert settled(rows[:2], None)


def test_killed_mid_grid_resumes_unfinished_runs_from_checkpoints(tmp_path):
    grid_file, directory = _grid_file(tmp_path, 1200), tmp_path / "g"
    bench = _bench("--grid", str(grid_file), "--out", str(directory), "--workers", "2", *FAST,
                   start_new_session=True)
    deadline = time.monotonic() + 240
    # kill the bench and its workers at once when one run has finished and another has checkpointed mid-run
    while time.monotonic() < deadline:
        time.sleep(0.3)
        if not (directory / "grid.sqlite").exists():
            continue
        with Store(directory) as store:
            rows = store.rows()
        done = [r for r in rows if r.status == "finished"]
        mid = [r for r in rows if r.status == "running" and RunDirectory(r.run_dir).checkpoint_path.exists()]
        if done and mid:
            break
    else:
        pytest.fail("the grid never had a finished run beside one in progress")
    os.killpg(bench.pid, signal.SIGKILL)
    bench.wait()
    finished = {r.key: _hashes(Path(r.run_dir)) for r in done}
    evaluations = {r.key: RunDirectory(r.run_dir).read_evaluations().rows() for r in mid}
    rows = _rerun_to_completion(grid_file, directory)
    assert all(r.status == "finished" for r in rows.values())
    for key, hashes in finished.items():
        assert _hashes(Path(rows[key].run_dir)) == hashes  # untouched
        assert rows[key].attempts == 1
    for key, before in evaluations.items():
        after = RunDirectory(rows[key].run_dir).read_evaluations().rows()
        assert len(after) == 12
        # evaluations up to the checkpoint are kept as logged (wall times included): resumed, not restarted
        assert before and after[:len(before) - 1] == before[:-1] or after[:len(before)] == before


def test_sigterm_to_the_bench_alone_stops_its_workers_with_checkpoints_and_gives_the_claims_back(tmp_path):
    """``kill <bench>`` (not of its process group) as a batch scheduler sends it: the workers, which got no
    signal themselves, checkpoint and end; no claim is left behind and the next bench resumes both runs."""
    grid_file, directory = _grid_file(tmp_path, 1200), tmp_path / "g"
    grid_file.write_text(grid_file.read_text().split("  - {algo: ppo")[0])
    bench = _bench("--grid", str(grid_file), "--out", str(directory), "--workers", "2", *FAST,
                   start_new_session=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # both runs mid-run, past a checkpoint
        time.sleep(0.3)
        if not (directory / "grid.sqlite").exists():
            continue
        with Store(directory) as store:
            rows = store.rows()
        if len(rows) == 2 and all(r.status == "running" and RunDirectory(r.run_dir).checkpoint_path.exists()
                                  and len(RunDirectory(r.run_dir).read_evaluations()) < 8 for r in rows):
            break
    else:
        pytest.fail("the two runs were never seen mid-run together")
    workers = {r.pid for r in rows}
    bench.send_signal(signal.SIGTERM)
    output, _ = bench.communicate(timeout=180)
    assert bench.returncode == 130, output
    assert "interrupted: run `siac bench` again to continue" in output
    for pid in workers:  # no worker outlives its bench
        assert not Path(f"/proc/{pid}").exists() or "(Z)" in Path(f"/proc/{pid}/stat").read_text()
    with Store(directory) as store:
        stopped = {r.key: r for r in store.rows()}
    assert all((r.status, r.failures, r.pid) == ("pending", 0, None) for r in stopped.values())
    evaluations = {key: RunDirectory(r.run_dir).read_evaluations().rows() for key, r in stopped.items()}
    assert all(0 < len(rows) < 12 for rows in evaluations.values())
    rows = _rerun_to_completion(grid_file, directory)
    assert all(r.status == "finished" and r.attempts == 2 for r in rows.values())
    for key, before in evaluations.items():
        after = RunDirectory(rows[key].run_dir).read_evaluations().rows()
        assert len(after) == 12 and after[:len(before)] == before  # resumed where the stop saved it


def test_two_benches_on_one_directory_train_each_run_once(tmp_path):
    grid_file, directory = _grid_file(tmp_path, 300), tmp_path / "g"
    benches = [_bench("--grid", str(grid_file), "--out", str(directory), *FAST) for _ in range(2)]
    outputs = [b.communicate(timeout=400)[0] for b in benches]
    assert [b.returncode for b in benches] == [0, 0], outputs
    with Store(directory) as store:
        rows = store.rows()
    assert len(rows) == 4 and all(r.status == "finished" and r.attempts == 1 for r in rows)
    logs = sorted((directory / "logs").iterdir())
    assert len(logs) == 4 and all(p.read_text().count(" (pid ") == 1 for p in logs)


def test_a_crashing_run_is_retried_then_reported_failed(tmp_path, capsys):
    grid = Grid.from_dict({"arms": [{"algo": "ppo", "overrides": {"hidden_sizes": [16], "rollout_steps": 100,
                                                                  "batch_size": 50}}],
                           "envs": ["tests.bench._crash_env:CrashingPendulum-v0"], "seeds": "0",
                           "total_steps": 200, "eval_every": 100, "eval_episodes": 1})
    assert run_grid(grid, tmp_path / "g", retries=1, heartbeat_s=1, stale_after_s=20, poll_s=0.3) == 1
    with Store(tmp_path / "g") as store:
        (row,) = store.rows()
    assert (row.status, row.failures, row.attempts, row.summary) == ("failed", 2, 2, None)
    assert "this environment always crashes" in row.failure
    assert "failed: ppo/tests.bench._crash_env:CrashingPendulum-v0/seed0" in capsys.readouterr().err
    assert "1 failed" in status_text(tmp_path / "g")


def test_seeds_of_a_group_train_in_one_worker_and_resume_together_after_a_kill(tmp_path):
    grid_file, directory = tmp_path / "grouped.yaml", tmp_path / "g"
    grid_file.write_text(GRID.format(steps=1200).replace("seeds: 0-1", "seeds: 0-2").replace(
        "buffer_size: 1024}}", "buffer_size: 1024}, seeds_per_process: 2}").split("  - {algo: ppo")[0])
    bench = _bench("--grid", str(grid_file), "--out", str(directory), "--workers", "2", *FAST,
                   start_new_session=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # kill everything once both seeds of the group have checkpointed
        time.sleep(0.3)
        if not (directory / "grid.sqlite").exists():
            continue
        with Store(directory) as store:
            rows = {r.key: r for r in store.rows()}
        pair = [rows[f"siac-tiny/Pendulum-v1/seed{s}"] for s in (0, 1)]
        if all(r.status == "running" and RunDirectory(r.run_dir).checkpoint_path.exists() for r in pair):
            break
    else:
        pytest.fail("the group never checkpointed")
    assert len({r.pid for r in pair}) == 1 and pair[0].group == "siac-tiny/Pendulum-v1/seeds0,1"
    os.killpg(bench.pid, signal.SIGKILL)
    bench.wait()
    evaluations = {r.key: RunDirectory(r.run_dir).read_evaluations().rows() for r in pair}
    rows = _rerun_to_completion(grid_file, directory)
    assert [r.status for r in rows.values()] == ["finished"] * 3
    for key, before in evaluations.items():
        after = RunDirectory(rows[key].run_dir).read_evaluations().rows()
        assert len(after) == 12 and before and after[:len(before) - 1] == before[:-1]  # resumed, not restarted
    logs = {p.name: p.read_text() for p in (directory / "logs").iterdir()}
    assert sorted(logs) == ["siac-tiny__Pendulum-v1__seed2.log", "siac-tiny__Pendulum-v1__seeds0,1.log"]
    pair_log = logs["siac-tiny__Pendulum-v1__seeds0,1.log"]
    assert pair_log.count("training siac-tiny/Pendulum-v1/seed0, siac-tiny/Pendulum-v1/seed1 (pid ") == 2
    assert "seed(s) 0, 1," in pair_log  # one process trained both seeds, before the kill and after it
