"""siac bench --backend ray: bad input before any run starts (fast), and a real local Ray cluster started with
`ray start --head` on which a killed worker's run is retried (marker `ray`: scripts/test.sh runs it under
CI=true; by hand: pytest -m ray tests/bench/test_ray_backend.py)."""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from siac.bench.ray_backend import parse_address
from siac.bench.store import STORE_NAME, Store
from siac.cli import main
from siac.core.errors import UserError
from siac.core.rundir import RunDirectory
from tests.anchors.conftest import need

REPO = Path(__file__).resolve().parents[2]
BASE = ["bench", "--algos", "siac", "--envs", "Pendulum-v1", "--seeds", "0-1", "--total-steps", "5000"]


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@pytest.mark.parametrize(("argv", "message"), [
    (["--backend", "ray"], "--backend ray needs --address HOST:PORT"),
    (["--address", "127.0.0.1:6379"], "--address is the Ray cluster's: give it with --backend ray"),
    (["--backend", "ray", "--address", "localhost"], "expected HOST:PORT"),
    (["--backend", "ray", "--address", "host:99999"], "expected HOST:PORT"),
    (["--backend", "spark"], "invalid choice: 'spark'"),
])
def test_bad_backend_options_are_one_line_before_any_run(tmp_path, capsys, argv, message):
    out = tmp_path / "grid"
    assert main([*BASE, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


def test_an_address_where_nothing_answers_is_one_line_before_the_store_exists(tmp_path, capsys):
    need("ray")  # without it, the missing extra is the one line (the next test)
    out, port = tmp_path / "grid", free_port()
    started = time.monotonic()
    assert main([*BASE, "--backend", "ray", "--address", f"127.0.0.1:{port}", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--address 127.0.0.1:{port}: no Ray cluster answers there" in err and len(err.splitlines()) == 1, err
    assert f"ray start --head --port {port}" in err
    assert time.monotonic() - started < 30 and not (out / STORE_NAME).exists()


def test_ray_missing_is_one_line_naming_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where ray is not installed
    assert main([*BASE, "--backend", "ray", "--address", "127.0.0.1:6379", "--out", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "error: ray is not installed; --backend ray needs the 'ray' extra: pip install -e .[ray]"


def test_parse_address():
    assert parse_address("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert parse_address("ray://head:10001") == ("head", 10001)
    with pytest.raises(UserError):
        parse_address(":6379")


GRID = """envs: [Pendulum-v1]
seeds: 0-1
total_steps: 2000
eval_every: 100
eval_episodes: 1
checkpoint_every: 100
arms:
  - {algo: siac, preset: l5-no-mixed, name: siac-tiny, overrides: {width: 16, warmup_steps: 64, round_steps: 50,
      iterations: 5, batch_size: 16, buffer_size: 1024}}
  - {algo: siac, preset: l5-no-mixed, name: siac-pair, seeds: 2-3, seeds_per_process: 2, overrides: {width: 16,
      warmup_steps: 64, round_steps: 50, iterations: 5, batch_size: 16, buffer_size: 1024}}
"""


@pytest.fixture
def ray_cluster(tmp_path):
    """A real Ray head node on a free port, started as `ray start` would be by hand, in its own working
    directory (where its workers run); stopped with `ray stop` afterwards."""
    pytest.importorskip("ray")
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or "ray"
    port, head = free_port(), tmp_path / "head"
    head.mkdir()
    # Ray >= 2.61 turns token authentication on for local clusters by default; this throwaway cluster on the
    # loopback address goes without it (the driver's environment says the same). Ray runs its workers at
    # nice 15, so beside any other CPU-bound process they get a few percent of a core and the test's tiny
    # runs take minutes instead of seconds; the test's workers run at normal priority.
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "RAY_USAGE_STATS_ENABLED": "0",
           "RAY_AUTH_MODE": "disabled", "RAY_worker_niceness": "0"}
    started = subprocess.run([ray, "start", "--head", "--num-cpus", "2", "--port", str(port),
                              "--include-dashboard=false", "--disable-usage-stats"], cwd=head, env=env,
                             capture_output=True, text=True, timeout=180)
    assert started.returncode == 0, f"ray start failed:\n{started.stdout}\n{started.stderr}"
    try:
        yield f"127.0.0.1:{port}", head
    finally:
        subprocess.run([ray, "stop", "--force"], env=env, capture_output=True, timeout=180)


@pytest.mark.ray
def test_a_grid_on_a_ray_cluster_retries_the_run_of_a_killed_worker(tmp_path, ray_cluster):
    address, head = ray_cluster
    driver_dir, directory = tmp_path / "driver", tmp_path / "g"
    driver_dir.mkdir()
    (driver_dir / "grid.yaml").write_text(GRID)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "RAY_AUTH_MODE": "disabled"}
    bench = subprocess.Popen([sys.executable, "-m", "siac.cli", "bench", "--grid", "grid.yaml", "--out", str(directory),
                              "--backend", "ray", "--address", address, "--heartbeat", "1", "--stale-after", "20"],
                             cwd=driver_dir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    key, log = "siac-tiny/Pendulum-v1/seed0", directory / "logs" / "siac-tiny__Pendulum-v1__seed0.log"
    run = RunDirectory(directory / "runs" / "siac-tiny" / "Pendulum-v1" / "seed0")
    deadline, victim = time.monotonic() + 240, None
    while time.monotonic() < deadline and victim is None:  # a worker mid-run, past its first checkpoint
        time.sleep(0.2)
        found = re.findall(r"training \S+ \(pid (\d+)", log.read_text()) if log.exists() else []
        if found and run.checkpoint_path.exists() and len(run.read_evaluations()) < 15:
            victim = int(found[0])
    assert victim is not None, "no worker was seen mid-run"
    assert Path(f"/proc/{victim}/cwd").resolve() == head.resolve()  # the worker's own working directory
    os.kill(victim, signal.SIGKILL)
    output, _ = bench.communicate(timeout=400)
    assert bench.returncode == 0, output
    with Store(directory) as store:
        rows = {r.key: r for r in store.rows()}
    assert all(r.status == "finished" for r in rows.values()), output
    killed = rows[key]
    assert (killed.attempts, killed.failures) == (2, 1)  # the crash counted once, then retried
    other = rows["siac-tiny/Pendulum-v1/seed1"]
    assert (other.attempts, other.failures) == (1, 0)
    pids = [int(p) for p in re.findall(r"training \S+ \(pid (\d+)", log.read_text())]
    assert len(pids) == 2 and pids[0] == victim and pids[1] != victim  # retried by another worker process
    record = run.load()
    assert record.status.value == "finished" and record.summary == killed.summary
    steps = [int(s) for s in record.evaluations.env_steps]  # resumed: each evaluation logged once
    assert len(steps) == 20 and steps == sorted(set(steps)) and steps[-1] == 2000
    pair = [rows[f"siac-pair/Pendulum-v1/seed{s}"] for s in (2, 3)]  # one task trained both seeds
    assert [(r.attempts, r.failures) for r in pair] == [(1, 0), (1, 0)]
    pair_log = (directory / "logs" / "siac-pair__Pendulum-v1__seeds2,3.log").read_text()
    assert pair_log.count("training siac-pair/Pendulum-v1/seed2, siac-pair/Pendulum-v1/seed3 (pid ") == 1
    assert all(len(RunDirectory(r.run_dir).load().evaluations.env_steps) == 20 for r in pair)


@pytest.mark.ray
def test_sigterm_to_the_driver_cancels_its_tasks_with_checkpoints_and_gives_the_claims_back(tmp_path, ray_cluster):
    address, _ = ray_cluster
    driver_dir, directory = tmp_path / "driver", tmp_path / "g"
    driver_dir.mkdir()
    (driver_dir / "grid.yaml").write_text(GRID.split("  - {algo: siac, preset: l5-no-mixed, name: siac-pair")[0])
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "RAY_AUTH_MODE": "disabled"}
    bench = subprocess.Popen([sys.executable, "-m", "siac.cli", "bench", "--grid", "grid.yaml", "--out", str(directory),
                              "--backend", "ray", "--address", address, "--heartbeat", "1", "--stale-after", "20"],
                             cwd=driver_dir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    runs = [RunDirectory(directory / "runs" / "siac-tiny" / "Pendulum-v1" / f"seed{s}") for s in (0, 1)]
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # both runs mid-run, past a checkpoint
        time.sleep(0.2)
        if all(r.checkpoint_path.exists() and 0 < len(r.read_evaluations()) < 15 for r in runs):
            break
    else:
        pytest.fail("the two runs were never seen mid-run together")
    bench.send_signal(signal.SIGTERM)
    output, _ = bench.communicate(timeout=180)
    assert bench.returncode == 130, output
    with Store(directory) as store:
        rows = store.rows()
    assert [(r.status, r.failures, r.pid) for r in rows] == [("pending", 0, None)] * 2
    assert all(0 < len(r.read_evaluations()) < 20 for r in runs)  # stopped mid-run, evaluations kept
