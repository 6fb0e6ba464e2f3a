"""Faults and bad input: nothing non-finite is saved, a misbehaving environment is named with its episode and
step, a file never makes the loader import code."""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from siac import SIAC, SIACConfig
from siac.core.checkpoint import load_checkpoint, non_finite_entries
from siac.core.envs import TaskSpec
from siac.core.errors import EnvironmentFaultError, NonFiniteLossError, NonFiniteStateError
from siac.core.session import TrainingInterrupted

TINY = dict(mixed_exploration=False, width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16,
            buffer_size=1024)
FAULTY_ID = "ReliabilityFaulty-v0"


class FaultyEnv(gymnasium.Env):
    """A 3-feature environment that misbehaves (``fault``) at step ``at`` of its ``episode``-th episode."""

    def __init__(self, fault: str = "none", at: int = 5, episode: int = 1, render_mode=None):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.fault, self.at, self.episode = fault, at, episode
        self.episodes, self.t = 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episodes, self.t = self.episodes + 1, 0
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        obs, reward = np.full(3, 0.1 * self.t, dtype=np.float32), -float(np.square(action).sum())
        if self.episodes == self.episode and self.t == self.at:
            if self.fault == "nan-obs":
                obs[1] = np.nan
            elif self.fault == "inf-reward":
                reward = float("inf")
            elif self.fault == "shape":
                obs = np.zeros(4, dtype=np.float32)
            elif self.fault == "raise":
                raise RuntimeError("simulator exploded")
        return obs, reward, False, self.t >= 20, {}


if FAULTY_ID not in gymnasium.registry:
    gymnasium.register(FAULTY_ID, entry_point=FaultyEnv)


def faulty_task(fault: str, **kwargs) -> TaskSpec:
    return TaskSpec(name=FAULTY_ID, gym_id=FAULTY_ID, make_kwargs={"fault": fault, **kwargs})


def tiny_agent(env="Pendulum-v1", run_dir=None, **overrides) -> SIAC:
    return SIAC(env, SIACConfig(**{**TINY, **overrides}), seed=0, eval_every=100, eval_episodes=1,
                run_dir=run_dir, checkpoint_every=50, progress=False)


# -- misbehaving environments --------------------------------------------------------------------------
@pytest.mark.parametrize(("fault", "match"), [
    ("nan-obs", "non-finite observation at step 5 of episode 3"),
    ("inf-reward", r"non-finite reward \(inf\) at step 5 of episode 3"),
    ("shape", r"observation of shape \(4,\) at step 5 of episode 3.*shape \(3,\)"),
    ("raise", "step raised RuntimeError: simulator exploded .*step 5 of episode 3"),
])
def test_a_misbehaving_environment_stops_training_naming_episode_and_step(tmp_path, fault, match):
    """Episode 3 falls in the warm-up (20 steps an episode); the checkpoint taken at 50 samplings stays."""
    agent = tiny_agent(faulty_task(fault, episode=3), run_dir=tmp_path / "run", warmup_steps=40)
    try:
        with pytest.raises(EnvironmentFaultError, match=match):
            agent.learn(200)
    finally:
        agent.close()
    assert not agent.ctx.run_dir.checkpoint_path.exists()  # the fault came before the first checkpoint


def test_a_fault_after_a_checkpoint_keeps_that_checkpoint_loadable(tmp_path):
    agent = tiny_agent(faulty_task("nan-obs", episode=8), run_dir=tmp_path / "run")
    try:
        with pytest.raises(EnvironmentFaultError, match="episode 8"):
            agent.learn(300)
        path = agent.ctx.run_dir.checkpoint_path
    finally:
        agent.close()
    saved = load_checkpoint(path)
    assert 50 <= saved["loop"]["env_steps"] < 8 * 20
    assert non_finite_entries(saved["learner"]) == []
    assert non_finite_entries(saved["buffer"]) == []


# -- a policy that goes non-finite ---------------------------------------------------------------------
def poison_after(agent: SIAC, updates: int, interrupt: bool) -> None:
    """From the ``updates``-th update on, the network's parameters are NaN (as a diverged update leaves
    them); with ``interrupt``, Ctrl-C is pressed right after that update."""
    learner, calls = agent.run.learner, [0]
    original = learner.update

    def update(*args):
        terms = original(*args)
        calls[0] += 1
        if calls[0] == updates:
            with torch.no_grad():
                for p in agent.net.parameters():
                    p.fill_(float("nan"))
            if interrupt:
                agent.run.session._interrupt._flag.set()
        return terms

    learner.update = update


def test_ctrl_c_after_a_nan_mid_round_keeps_the_last_good_checkpoint(tmp_path):
    agent = tiny_agent(run_dir=tmp_path / "run")
    try:
        agent.learn(164)  # checkpoints at 164 samplings (the end of a session)
        good = load_checkpoint(agent.ctx.run_dir.checkpoint_path)
        poison_after(agent, 3, interrupt=True)  # the 3rd update of the next round
        with pytest.raises(TrainingInterrupted, match="non-finite") as info:
            agent.learn(400)
    finally:
        agent.close()
    assert info.value.checkpoint == agent.ctx.run_dir.checkpoint_path
    kept = load_checkpoint(info.value.checkpoint)
    assert kept["loop"]["env_steps"] == good["loop"]["env_steps"] == 164
    assert non_finite_entries(kept["learner"]) == []
    resumed = SIAC.load(info.value.checkpoint, progress=False)  # the run can go on from it
    resumed.close()


def test_a_policy_gone_non_finite_stops_the_run_without_saving_it(tmp_path):
    agent = tiny_agent(run_dir=tmp_path / "run")
    try:
        agent.learn(164)
        poison_after(agent, 3, interrupt=False)
        with pytest.raises(NonFiniteLossError, match="env step"):
            agent.learn(400)
    finally:
        agent.close()
    kept = load_checkpoint(agent.ctx.run_dir.checkpoint_path)
    assert kept["loop"]["env_steps"] == 164 and non_finite_entries(kept["learner"]) == []


def test_a_non_finite_action_or_reward_never_enters_the_buffer():
    agent = tiny_agent()
    try:
        agent.learn(64)
        run = agent.run
        transition = run.runner.step(np.zeros(1, dtype=np.float32))
        size, steps = len(run.buffer), run.state.env_steps
        with pytest.raises(NonFiniteStateError, match="non-finite action would enter the replay buffer at env step 65"):
            run.store(dataclasses.replace(transition, action=np.array([np.nan], dtype=np.float32)))
        with pytest.raises(NonFiniteStateError, match="non-finite reward"):
            run.store(dataclasses.replace(transition, reward=float("nan")))
        assert (len(run.buffer), run.state.env_steps) == (size, steps)
    finally:
        agent.close()


def test_ppo_stops_when_its_policy_goes_non_finite():
    from siac.algos.ppo.agent import PPO
    from siac.algos.ppo.config import PPOConfig

    agent = PPO("Pendulum-v1", PPOConfig(hidden_sizes=(16, 16), rollout_steps=64, batch_size=32, epochs=2), seed=0,
                eval_every=1000, eval_episodes=1, progress=False)
    try:
        with torch.no_grad():
            for p in agent.policy.parameters():
                p.fill_(float("nan"))
        with pytest.raises(NonFiniteStateError, match="episode 1"):
            agent.learn(64)
    finally:
        agent.close()


# -- files are data, never code ------------------------------------------------------------------------
EVIL = """import pathlib
pathlib.Path({marker!r}).write_text("ran")
import gymnasium
gymnasium.register("Env", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv")
"""


def plant(tmp_path, monkeypatch, **task) -> tuple:
    """A real checkpoint whose task is replaced by ``task``, and beside it (on sys.path) ``evil_module.py``,
    which writes a marker file when imported."""
    marker = tmp_path / "marker"
    (tmp_path / "evil_module.py").write_text(EVIL.format(marker=str(marker)))
    monkeypatch.syspath_prepend(str(tmp_path))
    agent = tiny_agent()
    try:
        path = agent.save(tmp_path / "planted.pt")
    finally:
        agent.close()
    document = torch.load(path, weights_only=True)
    document["task"].update(task)
    torch.save(document, path)
    return path, marker


@pytest.mark.parametrize("task", [{"gym_id": "evil_module:Env", "name": "evil_module:Env"},
                                  {"gym_id": "evil_module:Env", "name": "Pendulum-v1"}])
def test_a_planted_checkpoint_cannot_make_load_or_eval_import_its_module(tmp_path, monkeypatch, capsys, task):
    import sys

    from siac.cli import main
    from siac.core.errors import EnvironmentSpecError

    path, marker = plant(tmp_path, monkeypatch, **task)
    with pytest.raises(EnvironmentSpecError, match="never imported"):
        SIAC.load(path, progress=False)
    assert main(["eval", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evil_module:Env" in err and "--env" in err
    assert not marker.exists() and "evil_module" not in sys.modules
    # The same checkpoint on an environment the user names loads (its weights are data).
    SIAC.load(path, env="Pendulum-v1", progress=False).close()
    assert not marker.exists()


def test_make_kwargs_from_a_file_must_be_plain_data(tmp_path, monkeypatch):
    from siac.core.errors import EnvironmentSpecError

    path, _ = plant(tmp_path, monkeypatch, make_kwargs={"g": torch.tensor(1.0)})
    with pytest.raises(EnvironmentSpecError, match=r"make_kwargs.g is a Tensor"):
        SIAC.load(path, progress=False)


def test_a_checkpoint_of_a_module_form_env_loads_once_the_user_has_imported_it(tmp_path):
    import tests.core._custom_env  # noqa: F401  (registers CustomEnv-v0)

    agent = SIAC("tests.core._custom_env:CustomEnv-v0", SIACConfig(**TINY), eval_every=1000, eval_episodes=1,
                 progress=False)
    try:
        path = agent.save(tmp_path / "custom.pt")
    finally:
        agent.close()
    SIAC.load(path, progress=False).close()


# -- SIGTERM -------------------------------------------------------------------------------------------
def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    import os
    import signal

    agent = tiny_agent(run_dir=tmp_path / "run")
    learner, original = agent.run.learner, agent.run.learner.update
    calls = [0]

    def update(*args):
        calls[0] += 1
        if calls[0] == 3:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(*args)

    learner.update = update
    before = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(TrainingInterrupted, match="checkpoint saved") as info:
            agent.learn(400)
    finally:
        agent.close()
    assert signal.getsignal(signal.SIGTERM) == before
    saved = load_checkpoint(info.value.checkpoint)
    assert saved["loop"]["phase"] == "update" and saved["loop"]["round_update"] == 3


# -- bad command-line input ----------------------------------------------------------------------------
@pytest.mark.parametrize(("option", "match"), [
    (["--eval-episodes", "0"], "--eval-episodes must be a positive integer"),
    (["--eval-episodes", "-1"], "--eval-episodes must be a positive integer"),
    (["--seed", "-1"], "--seed must be an integer from 0"),
    (["--threads", "0"], "--threads must be a positive integer"),
    (["--device", "tpu"], "--device must be cpu, cuda"),
    (["--target", "nan"], "--target must be a finite number"),
    (["--target", "inf"], "--target must be a finite number"),
    (["--eval-every", "0"], "--eval-every must be a positive integer"),
    (["--total-steps", "0"], "--total-steps must be a positive integer"),
])
def test_a_bad_run_setting_is_one_line_and_exit_2_before_anything_is_built(tmp_path, monkeypatch, capsys, option,
                                                                           match):
    from siac.cli import main
    from siac.core import context

    def refuse(*args, **kwargs):
        raise AssertionError("an environment was built for an invalid input")

    monkeypatch.setattr(context, "make_env", refuse)
    assert main(["train", "--env", "Pendulum-v1", "--out", str(tmp_path / "run"), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("option", "match"), [(["--episodes", "0"], "--episodes must be at least 1"),
                                               (["--device", "tpu"], "--device must be cpu, cuda")])
def test_a_bad_eval_option_is_one_line_and_exit_2(tmp_path, capsys, option, match):
    from siac.cli import main

    assert main(["eval", str(tmp_path / "nothing.pt"), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_eval_episodes_0_in_the_python_api_is_an_error_not_the_default():
    from siac.core.errors import ConfigError

    with pytest.raises(ConfigError, match="eval_episodes must be at least 1"):
        SIAC("Pendulum-v1", SIACConfig(**TINY), eval_episodes=0, progress=False)
