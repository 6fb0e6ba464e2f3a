"""The SIAC agent end to end on tiny settings: determinism, save/load, resume, failures."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from siac import SIAC, SIACConfig, preset
from siac.core.checkpoint import load_checkpoint
from siac.core.errors import CheckpointError, NonFiniteLossError, RunDirectoryError
from tests.platforms import AMD_AVX2, AMD_AVX512, INTEL_AVX512, current_platform

TINY = dict(mixed_exploration=False, width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16,
            buffer_size=1024)
TINY_ARGS = ["--preset", "l5-no-mixed", "--width", "16", "--warmup-steps", "64", "--round-steps", "50",
             "--iterations", "10", "--batch-size", "16", "--buffer-size", "1024"]
REPO = Path(__file__).resolve().parents[2]


def tiny_agent(run_dir=None, seed=0, **overrides) -> SIAC:
    return SIAC("Pendulum-v1", SIACConfig(**{**TINY, **overrides}), seed=seed, eval_every=100,
                eval_episodes=2, run_dir=run_dir, checkpoint_every=50, progress=False)


def params_of(agent: SIAC) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in agent.net.state_dict().items()}


def assert_same_state(a: SIAC, b: SIAC) -> None:
    for k, v in params_of(a).items():
        assert torch.equal(v, b.net.state_dict()[k]), k
    for k, v in a.learner.target_net.state_dict().items():
        assert torch.equal(v, b.learner.target_net.state_dict()[k]), k
    import dataclasses

    assert a.run.state == b.run.state
    # progress_rows counts a run directory's log rows (None in a checkpoint older than format 3), not the schedule
    assert (dataclasses.replace(a.ctx.clock, wall_time_s=0.0, progress_rows=None)
            == dataclasses.replace(b.ctx.clock, wall_time_s=0.0, progress_rows=None))
    assert torch.equal(a.learner.state.loss_average, b.learner.state.loss_average)
    assert torch.equal(a.learner.state.log_alpha, b.learner.state.log_alpha)
    n = len(a.buffer)
    assert n == len(b.buffer) and torch.equal(a.buffer.obs[:n], b.buffer.obs[:n])
    assert torch.equal(a.buffer.reward[:n], b.buffer.reward[:n])
    assert torch.equal(a.run.act_generator.get_state(), b.run.act_generator.get_state())
    assert torch.equal(a.run.update_generator.get_state(), b.run.update_generator.get_state())


def test_same_seed_same_actions_and_losses(tmp_path):
    a, b = tiny_agent(tmp_path / "a"), tiny_agent(tmp_path / "b")
    a.learn(264)
    b.learn(264)
    assert_same_state(a, b)
    import csv

    timings = {"steps_per_s", "updates_per_s", "wall_time_s"}

    def rows(run):
        with (tmp_path / run / "progress.csv").open() as handle:
            return [{k: v for k, v in r.items() if k not in timings} for r in csv.DictReader(handle)]

    assert rows("a") == rows("b") and len(rows("a")) == 4
    c = tiny_agent(tmp_path / "c", seed=1)
    c.learn(264)
    assert not torch.equal(params_of(a)["mean_head.2.weight"], params_of(c)["mean_head.2.weight"])


def test_run_directory_contents(tmp_path):
    agent = tiny_agent(tmp_path / "run")
    agent.learn(264)
    run = tmp_path / "run"
    for name in ("config.yaml", "evaluations.csv", "progress.csv", "summary.json", "learning_curve.png",
                 "checkpoints/last.pt"):
        assert (run / name).is_file(), name
    header = (run / "evaluations.csv").read_text().splitlines()[0]
    assert header == "env_steps,mean_return,std_return,n_episodes,wall_time_s,episode_returns"
    import json

    summary = json.loads((run / "summary.json").read_text())
    assert {"env_id", "algo", "seed", "target_return", "sample_complexity", "total_env_steps",
            "trainable_params", "wall_time_s", "commit"} <= set(summary)
    assert summary["total_env_steps"] == 264 and summary["target_return"] == -400.0
    # environment samplings: warm-up 64 + 4 rounds of 50, exactly the budget; K = floor((1 + B/M) K0)
    expected_updates = sum(int((1 + (64 + 50 * r) / 1024) * 10) for r in range(1, 5))
    state = agent.run.state
    assert state.env_steps == 264 and state.rounds == 4 and state.updates == expected_updates


def test_save_load_gives_identical_predict(tmp_path):
    agent = tiny_agent()
    agent.learn(164)
    path = agent.save(tmp_path / "agent.pt")
    loaded = SIAC.load(path, progress=False)
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict(obs), loaded.predict(obs))
    np.testing.assert_array_equal(agent.predict(obs[0]), loaded.predict(obs[0]))
    # the stochastic stream is restored too
    np.testing.assert_array_equal(agent.predict(obs, deterministic=False), loaded.predict(obs, deterministic=False))
    low, high = agent.env.action_space.low, agent.env.action_space.high
    actions = agent.predict(obs * 50, deterministic=False)
    assert np.all(actions >= low) and np.all(actions <= high)


def test_resume_at_a_round_boundary_is_bit_for_bit(tmp_path):
    # With the environment reset at every round start, a resumed run reproduces the uninterrupted one.
    full = tiny_agent(tmp_path / "full", reset_each_round=True)
    full.learn(364)
    part = tiny_agent(tmp_path / "part", reset_each_round=True)
    part.learn(214)
    resumed = tiny_agent(tmp_path / "part", reset_each_round=True)
    resumed.learn(364)
    assert_same_state(full, resumed)
    ev_full = (tmp_path / "full" / "evaluations.csv").read_text().splitlines()
    ev_resumed = (tmp_path / "part" / "evaluations.csv").read_text().splitlines()
    assert [r.split(",")[:3] for r in ev_full] == [r.split(",")[:3] for r in ev_resumed]


def _train_cmd(out: Path, total: int, extra: list[str] = ()) -> list[str]:
    return [sys.executable, "-m", "siac.cli", "train", "--env", "Pendulum-v1", "--seed", "3",
            "--total-steps", str(total), "--out", str(out), "--eval-every", "1000", "--eval-episodes", "1",
            "--checkpoint-every", "50", "--no-progress", "--reset-each-round", *TINY_ARGS, *extra]


def _wait_for(predicate, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError("timed out")


def test_sigkill_mid_round_then_resume_matches_uninterrupted(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    killed = tmp_path / "killed"
    proc = subprocess.Popen(_train_cmd(killed, 100_000), env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    ckpt = killed / "checkpoints" / "last.pt"
    _wait_for(lambda: ckpt.exists() and load_checkpoint(ckpt)["loop"]["rounds"] >= 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    rounds_at_kill = load_checkpoint(ckpt)["loop"]["rounds"]
    # the checkpoint survived the kill and resumes to the same state as an uninterrupted run
    total = 64 + 50 * (rounds_at_kill + 2)
    assert subprocess.run(_train_cmd(killed, total), env=env, capture_output=True).returncode == 0
    reference = tmp_path / "reference"
    assert subprocess.run(_train_cmd(reference, total), env=env, capture_output=True).returncode == 0
    a, b = load_checkpoint(killed / "checkpoints" / "last.pt"), load_checkpoint(reference / "checkpoints" / "last.pt")
    assert a["loop"]["env_steps"] == b["loop"]["env_steps"] == total
    for key in ("env_steps", "updates", "rounds", "batch_size", "iterations"):
        assert a["loop"][key] == b["loop"][key], key
    for key in ("exploration_reward", "best_exploration_reward"):
        assert a["hooks"][key] == b["hooks"][key], key
    for k, v in a["learner"]["net"].items():
        assert torch.equal(v, b["learner"]["net"][k]), k
    assert torch.equal(a["learner"]["loss_average"], b["learner"]["loss_average"])
    assert torch.equal(a["buffer"]["obs"], b["buffer"]["obs"])
    assert torch.equal(a["rng"]["update"], b["rng"]["update"])


def test_ctrl_c_saves_a_checkpoint_mid_round_and_resumes(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = tmp_path / "run"
    proc = subprocess.Popen(_train_cmd(out, 100_000), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ckpt = out / "checkpoints" / "last.pt"
    _wait_for(lambda: ckpt.exists())
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"checkpoint saved" in err
    state = load_checkpoint(ckpt)
    steps = state["loop"]["env_steps"]
    resumed = subprocess.run(_train_cmd(out, steps + 100), env=env, capture_output=True)
    assert resumed.returncode == 0, resumed.stderr.decode()
    assert load_checkpoint(ckpt)["loop"]["env_steps"] == steps + 100


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    agent = tiny_agent(tmp_path / "run")
    agent.learn(164)
    good = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    original = agent.learner.update

    def poisoned(batch, noise):
        return original(batch, noise)._replace(critic=torch.tensor(math.nan))

    monkeypatch.setattr(agent.learner, "update", poisoned)
    with pytest.raises(NonFiniteLossError, match="non-finite"):
        agent.learn(264)
    after = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert after["loop"]["env_steps"] == good["loop"]["env_steps"] == 164


def test_crash_during_checkpoint_write_keeps_the_previous_one(tmp_path, monkeypatch):
    agent = tiny_agent(tmp_path / "run")
    agent.learn(114)
    path = tmp_path / "run" / "checkpoints" / "last.pt"
    before = path.read_bytes()

    def broken_save(obj, handle, *args, **kwargs):
        handle.write(b"partial")
        raise OSError("disk full")

    files = sorted(path.parent.iterdir())
    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match=f"cannot write {path}: disk full; the previous checkpoint there is kept"):
        agent.save(path, include_buffer=True)
    assert path.read_bytes() == before
    assert sorted(path.parent.iterdir()) == files  # no temporary file left
    load_checkpoint(path)


def test_corrupt_and_foreign_checkpoints_are_clear_errors(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        SIAC.load(bad)
    torch.save({"hello": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a SIAC"):
        SIAC.load(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        SIAC.load(tmp_path / "missing.pt")
    agent = tiny_agent()
    path = agent.save(tmp_path / "pendulum.pt")
    with pytest.raises(CheckpointError, match="obs_dim"):
        SIAC.load(path, env="LunarLanderContinuous-v3")


def test_run_directory_of_a_different_run_is_refused(tmp_path):
    tiny_agent(tmp_path / "run").learn(114)
    with pytest.raises(RunDirectoryError, match="different run.*seed"):
        tiny_agent(tmp_path / "run", seed=5).learn(114)
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "file.txt").write_text("x")
    with pytest.raises(RunDirectoryError, match="not empty"):
        tiny_agent(tmp_path / "junk").learn(114)


def test_low_reliability_warning(tmp_path, capsys):
    agent = tiny_agent(lambda_warn_threshold=1.01, lambda_warn_rounds=2)
    agent.learn(214)
    assert "lambda has stayed below" in capsys.readouterr().err


def test_custom_env_through_module_form():
    agent = SIAC("tests.core._custom_env:CustomEnv-v0", SIACConfig(**TINY), eval_every=1000, eval_episodes=1,
                 progress=False)
    agent.learn(114)
    assert agent.env_steps == 114


#: The version-1 checkpoint of each platform (tests/platforms.py), written on it by the code before the shared
#: off-policy loop (commit c584685), since a fresh run only equals it bit for bit on the same platform.
VERSION_1_CHECKPOINTS = {INTEL_AVX512: "checkpoint-v1-siac-l5.pt", AMD_AVX512: "checkpoint-v1-siac-l5-amd.pt",
                         AMD_AVX2: "checkpoint-v1-siac-l5-amd-avx2.pt"}


def test_a_version_1_checkpoint_resumes_exactly_like_a_current_one(tmp_path):
    """tests/data/checkpoint-v1-siac-l5*.pt were written by the code before the shared off-policy loop (format
    version 1: R, R* and phi* in the loop state) after 264 samplings of this configuration:
    ``SIAC("Pendulum-v1", cfg, seed=3, eval_every=150, eval_episodes=1).learn(264)``, then
    ``save(path, include_buffer=True)``."""
    name = VERSION_1_CHECKPOINTS.get(current_platform())
    if name is None:
        pytest.skip(f"no version-1 checkpoint recorded on this platform {current_platform()}")
    cfg = preset("l5", width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16, buffer_size=2048,
                 kappa=1.0, helper_hidden_sizes=(16, 16), helper_fit_steps=10, helper_buffer_size=64)
    old = SIAC.load(REPO / "tests" / "data" / name, progress=False)
    assert old.config == cfg.validate() and old.ctx.clock.progress_rows is None
    fresh = SIAC("Pendulum-v1", cfg, seed=3, eval_every=150, eval_episodes=1, progress=False)
    fresh.learn(264)
    assert_same_state(old, fresh)
    assert old.rounds.state_dict()["exploration_reward"] == fresh.rounds.state_dict()["exploration_reward"]
    # Both resume from a checkpoint (a resumed run starts a fresh episode), so they go on identically.
    current = SIAC.load(fresh.save(tmp_path / "current.pt", include_buffer=True), progress=False)
    old.learn(500)
    current.learn(500)
    assert_same_state(old, current)
    assert old.helper.samples == current.helper.samples > 0
