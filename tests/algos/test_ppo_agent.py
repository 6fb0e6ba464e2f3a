"""PPO and A2C agents end to end on tiny settings."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from siac.algos.ppo import PPO, PPOConfig
from siac.cli import main

TINY = dict(hidden_sizes=(16, 16), rollout_steps=64, batch_size=32, epochs=2)


def tiny(run_dir=None, seed=0, **overrides) -> PPO:
    return PPO("Pendulum-v1", PPOConfig(**{**TINY, **overrides}), seed=seed, eval_every=128, eval_episodes=1,
               run_dir=run_dir, checkpoint_every=64, progress=False)


def test_learn_writes_the_run_directory_and_counts_steps(tmp_path):
    agent = tiny(tmp_path / "run")
    agent.learn(200)
    assert agent.env_steps == 200 and agent.loop.rollouts == 4  # 3 full rollouts and a partial one
    assert agent.loop.gradient_steps == 2 * (2 + 2 + 2 + 1)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["algo"] == "ppo" and summary["total_env_steps"] == 200
    assert (tmp_path / "run" / "learning_curve.png").is_file()


def test_same_seed_same_parameters(tmp_path):
    a, b = tiny(), tiny()
    a.learn(130)
    b.learn(130)
    for (name, x), y in zip(a.policy.state_dict().items(), b.policy.state_dict().values(), strict=True):
        assert torch.equal(x, y), name


def test_save_load_predict_and_a_partial_rollout(tmp_path):
    agent = tiny()
    agent.learn(100)
    rng = np.random.default_rng(1)
    for _ in range(36):  # a rollout interrupted part-way (Ctrl-C saves it like this)
        agent.rollout.add(rng.normal(size=3), rng.normal(size=1), -1.0, 0.5, 1.0, rng.normal(size=3), False, False)
    path = agent.save(tmp_path / "ppo.pt", include_buffer=True)
    loaded = PPO.load(path, progress=False)
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict(obs), loaded.predict(obs))
    assert loaded.rollout.size == agent.rollout.size == 36
    assert torch.equal(loaded.rollout.obs[:36], agent.rollout.obs[:36])


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_cli_trains_and_evaluates(algo, tmp_path, capsys):
    out = tmp_path / algo
    args = ["train", "--algo", algo, "--env", "Pendulum-v1", "--total-steps", "128", "--out", str(out),
            "--hidden-sizes", "16", "16", "--rollout-steps", "64", "--batch-size", "32", "--eval-every", "1000",
            "--eval-episodes", "1", "--no-progress"]
    assert main(args) == 0
    assert json.loads((out / "summary.json").read_text())["algo"] == algo
    assert main(["eval", str(out), "--episodes", "1"]) == 0
    assert "mean return" in capsys.readouterr().out


def test_cli_refuses_a_contradicting_algorithm(tmp_path, capsys):
    assert main(["train", "--algo", "ppo", "--algorithm", "a2c", "--env", "Pendulum-v1", "--out",
                 str(tmp_path / "x")]) == 2
    assert "contradicts" in capsys.readouterr().err


def test_tanh_gaussian_policy_with_state_log_std_acts_within_bounds():
    agent = tiny(policy="tanh-gaussian", log_std="state")
    agent.learn(70)
    actions = agent.predict(np.random.default_rng(0).normal(size=(10, 3)).astype(np.float32) * 10, False)
    assert np.all(np.abs(actions) <= 2.0)


def test_seeds_train_one_after_another_each_as_if_alone(tmp_path):
    common = ["train", "--algo", "ppo", "--env", "Pendulum-v1", "--total-steps", "128", "--hidden-sizes", "16", "16",
              "--rollout-steps", "64", "--batch-size", "32", "--eval-every", "1000", "--eval-episodes", "1",
              "--no-progress"]
    assert main([*common, "--seeds", "5,6", "--out", str(tmp_path / "group")]) == 0
    assert main([*common, "--seed", "6", "--out", str(tmp_path / "alone")]) == 0
    together = PPO.load(tmp_path / "group" / "seed6" / "checkpoints" / "last.pt")
    alone = PPO.load(tmp_path / "alone" / "checkpoints" / "last.pt")
    assert together.ctx.seed == 6
    for (name, x), y in zip(alone.policy.state_dict().items(), together.policy.state_dict().values(), strict=True):
        assert torch.equal(x, y), name
