"""The SB3 adapter: evaluation points at update boundaries in total samplings, our sample accounting
against SB3's, the run directory, resuming, and the presets' hyperparameters."""

from __future__ import annotations

import math
import tempfile

import numpy as np
import pytest

from siac.anchors.zoo import ZooError
from siac.core.rundir import RunDirectory, RunStatus
from siac.run import RunSpec, build_agents, train

from .conftest import need, need_zoo


def tiny(algo, tmp_path, n_envs, eval_every=90, total=300, **overrides):
    if algo in ("sb3-ppo", "sb3-a2c"):
        overrides = {"n_steps": 16, **({"batch_size": 16} if algo == "sb3-ppo" else {}), **overrides}
    else:
        overrides = {"learning_starts": 40, "net_arch": (16,), "batch_size": 16, **overrides}
    return RunSpec(env="Pendulum-v1", algo=algo, preset="sb3-defaults", overrides={"n_envs": n_envs, **overrides},
                   seed=100, total_steps=total, eval_every=eval_every, eval_episodes=2, checkpoint_every=100,
                   progress=False, out=tmp_path / f"{algo}-{n_envs}")


def boundaries(algo, n_envs, total):
    """The samplings after each update phase (one DummyVecEnv step of n_envs samplings for SAC with
    train_freq 1, a rollout of 16 steps of each environment for PPO) up to the budget, and the end: the
    budget rounded up to a whole DummyVecEnv step, where a rollout the budget cuts short ends the run."""
    phase = n_envs * (16 if algo == "sb3-ppo" else 1)
    end = math.ceil(total / n_envs) * n_envs
    return [b for b in range(phase, end, phase)] + [end]


def expected_points(algo, n_envs, eval_every, total):
    points, bounds = [], boundaries(algo, n_envs, total)
    end = bounds[-1]
    for k in range(1, total // eval_every + 1):
        point = next(b for b in bounds if b >= k * eval_every)
        if point not in points:
            points.append(point)
    if points[-1] != end:
        points.append(end)  # the session's evaluation at the end
    return points, end


@pytest.mark.parametrize("n_envs", [1, 4])
@pytest.mark.parametrize("algo", ["sb3-sac", "sb3-ppo"])
def test_evaluations_at_the_first_update_boundary_after_each_point(algo, n_envs, tmp_path):
    need("stable_baselines3")
    spec = tiny(algo, tmp_path, n_envs)
    agent = build_agents([spec])[0]
    try:
        agent.learn(spec.total_steps)
        sb3_steps = agent.model.num_timesteps
    finally:
        agent.close()
    record = RunDirectory(spec.out).load()
    points, end = expected_points(algo, n_envs, spec.eval_every, spec.total_steps)
    assert record.evaluations.env_steps.tolist() == points
    assert record.status is RunStatus.FINISHED
    assert record.summary["total_env_steps"] == sb3_steps == end
    assert all(r.size == 2 for r in record.evaluations.episode_returns)
    assert [int(r["env_steps"]) for r in record.progress][-1] == end


@pytest.mark.parametrize(("total", "rollouts"), [(40, 2), (48, 3)])
def test_an_on_policy_rollout_cut_short_by_the_budget_is_not_trained_on(total, rollouts, tmp_path):
    """PPO collects rollouts of 16 samplings here and makes 10 epochs of one minibatch on each: a budget of 40
    stops the third rollout at 40 untrained (SB3 alone would finish it, to 48); a budget of 48 completes it."""
    need("stable_baselines3")
    spec = tiny("sb3-ppo", tmp_path, 1, eval_every=20, total=total)
    agent = build_agents([spec])[0]
    try:
        agent.learn(spec.total_steps)
        assert agent.model.num_timesteps == total
        assert agent.model._n_updates == 10 * rollouts
        assert np.array_equal(agent.model._last_obs, agent.model.env._obs_from_buf())  # where the environment stands
        agent.learn(64)  # a longer budget on the same model goes on from where the environment stands
        assert agent.model.num_timesteps == 64 and agent.model._n_updates == 10 * (rollouts + 1)
    finally:
        agent.close()
    record = RunDirectory(spec.out).load()
    assert record.summary["gradient_steps"] == 10 * (rollouts + 1)
    assert record.evaluations.env_steps.tolist() == [32, total, 64]


def test_resume_continues_from_the_checkpoint(tmp_path):
    need("stable_baselines3")
    spec = tiny("sb3-sac", tmp_path, 4, eval_every=100, total=200)
    first = train(spec)
    assert first["total_env_steps"] == 200
    config = RunDirectory(spec.out).read_config()
    longer = RunSpec(**{**{k: getattr(spec, k) for k in spec.__dataclass_fields__}, "total_steps": 400})
    agents = build_agents([longer])
    agent = agents[0]
    try:
        agent.learn(longer.total_steps)
        assert agent.model.num_timesteps == 400
        assert agent.model.replay_buffer.size() == 400 // 4  # transitions of both sessions (4 per slot)
    finally:
        agent.close()
    record = RunDirectory(spec.out).load()
    assert record.status is RunStatus.FINISHED and record.summary["total_env_steps"] == 400
    assert record.evaluations.env_steps.tolist() == [100, 200, 300, 400]
    assert RunDirectory(spec.out).read_config()["sb3-sac"] == config["sb3-sac"]


def test_config_yaml_records_sb3_hyperparameters_and_versions(tmp_path):
    need("stable_baselines3")
    spec = tiny("sb3-td3", tmp_path, 1, total=60)
    train(spec)
    recorded = RunDirectory(spec.out).read_config()["sb3-td3"]
    assert recorded["sb3_class"] == "stable_baselines3.TD3" and recorded["preset"] == "sb3-defaults"
    assert recorded["hyperparameters"] == {"n_envs": 1, "learning_starts": 40, "batch_size": 16,
                                           "policy_kwargs": {"net_arch": [16]}}
    assert recorded["versions"]["stable-baselines3"] is not None and "rl_zoo3" in recorded["versions"]


def test_zoo_preset_uses_the_zoos_values_with_a_schedule_over_its_horizon(tmp_path):
    need("stable_baselines3")
    need_zoo()
    spec = RunSpec(env="LunarLanderContinuous-v3", algo="sb3-sac", preset="zoo", overrides={"buffer_size": 1000},
                   seed=100, total_steps=150_000, progress=False)
    agent = build_agents([spec])[0]
    try:
        model, hp = agent.model, agent.hyperparameters
        assert hp["learning_rate"] == "lin_7.3e-4" and hp["n_timesteps"] == 500_000
        assert (model.batch_size, model.tau, model.learning_starts, model.buffer_size) == (256, 0.01, 10_000, 1000)
        assert [m.out_features for m in model.actor.latent_pi if hasattr(m, "out_features")] == [400, 300]
        schedule = agent.schedules["learning_rate"]
        schedule.total_timesteps = spec.total_steps
        assert model.lr_schedule(0.0) == pytest.approx(7.3e-4 * (1 - 150_000 / 500_000))
    finally:
        agent.close()


def test_table_iv_presets(tmp_path):
    need("stable_baselines3")
    spec = RunSpec(env="Pendulum-v1", algo="sb3-sac", preset="table-iv-b", seed=100, total_steps=10, progress=False)
    agent = build_agents([spec])[0]
    try:
        model = agent.model
        assert (model.buffer_size, model.batch_size, model.learning_starts) == (2**17, 128, 1024)
        assert (model.train_freq.frequency, model.gradient_steps) == (1024, 1024)
        assert model.target_entropy == pytest.approx(math.log(1))
        assert model.lr_schedule(1.0) == 2e-4
    finally:
        agent.close()
    spec = RunSpec(env="Pendulum-v1", algo="sb3-td3", preset="table-iv-a", seed=100, total_steps=10, progress=False)
    agent = build_agents([spec])[0]
    try:
        assert agent.model.target_policy_noise == 0.2 and agent.model.action_noise._sigma.tolist() == [0.1]
        assert agent.hyperparameters["policy_kwargs"] == {"net_arch": [256, 256, 256], "activation_fn": "nn.ReLU"}
    finally:
        agent.close()


def test_an_unknown_task_of_the_zoo_is_a_clear_error():
    need("stable_baselines3")
    need_zoo()
    spec = RunSpec(env="BipedalWalkerHardcore-v3", algo="sb3-crossq", preset="zoo", seed=100, progress=False)
    with pytest.raises(ZooError, match="has no crossq hyperparameters for 'BipedalWalkerHardcore-v3'"):
        build_agents([spec])


@pytest.mark.parametrize("algo", ["sb3-sac", "sb3-ppo"])
@pytest.mark.parametrize(("fault", "match"), [
    ("nan-obs", "non-finite observation at step 5 of episode 3"),
    ("inf-reward", r"non-finite reward \(inf\) at step 5 of episode 3"),
    ("shape", r"observation of shape \(4,\) at step 5 of episode 3.*shape \(3,\)"),
    ("raise", "step raised RuntimeError: simulator exploded .*step 5 of episode 3"),
])
def test_a_misbehaving_environment_stops_an_anchor_naming_episode_and_step(tmp_path, algo, fault, match):
    """Episodes of 20 steps; the fault at step 5 of the third, inside SB3's own stepping."""
    from siac.core.errors import EnvironmentFaultError
    from tests.core.test_reliability import faulty_task

    need("stable_baselines3")
    spec = tiny(algo, tmp_path, n_envs=1)
    agent = spec.algorithm.agent_class(faulty_task(fault, episode=3), spec.config(), seed=100, eval_every=1000,
                                       eval_episodes=1, run_dir=tmp_path / "run", checkpoint_every=1000,
                                       progress=False)
    try:
        with pytest.raises(EnvironmentFaultError, match=match):
            agent.learn(200)
    finally:
        agent.close()


def test_training_and_resuming_leave_nothing_in_the_temporary_directory(tmp_path, monkeypatch):
    """SB3's default logger makes an SB3-<time> folder in the temporary directory at each learn()."""
    need("stable_baselines3")
    temporary = tmp_path / "tmp"
    temporary.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temporary))
    spec = tiny("sb3-sac", tmp_path, 1, eval_every=100, total=100)
    train(spec)
    train(RunSpec(**{**{k: getattr(spec, k) for k in spec.__dataclass_fields__}, "total_steps": 200}))
    assert RunDirectory(spec.out).load().summary["total_env_steps"] == 200
    assert list(temporary.iterdir()) == []
