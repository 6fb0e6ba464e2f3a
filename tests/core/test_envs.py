"""Tests for siac.core.envs: the task registry, id resolution and space checks."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from siac.core.envs import TASKS, TaskSpec, check_spaces, make_env, register_task, resolve_task
from siac.core.errors import ConfigError, EnvironmentSpecError, UserError


@pytest.mark.parametrize(
    ("name", "gym_id", "kwargs", "target", "episodes"),
    [
        ("LunarLanderContinuous-v3", "LunarLander-v3", {"continuous": True}, 200.0, 100),
        ("BipedalWalker-v3", "BipedalWalker-v3", {}, 300.0, 100),
        ("BipedalWalkerHardcore-v3", "BipedalWalker-v3", {"hardcore": True}, 300.0, 500),
        ("Pendulum-v1", "Pendulum-v1", {}, -400.0, 100),
    ],
)
def test_known_tasks_have_table_i_targets(name, gym_id, kwargs, target, episodes):
    spec = resolve_task(name)
    assert spec.name == name
    assert spec.gym_id == gym_id
    assert spec.make_kwargs == kwargs
    assert spec.target_return == target
    assert spec.eval_episodes == episodes
    assert spec.description


def test_pendulum_description_says_not_a_paper_task():
    assert "not a paper task" in TASKS["Pendulum-v1"].description


def test_overrides_do_not_change_the_registry():
    spec = resolve_task("BipedalWalker-v3", target=250.0, eval_episodes=10)
    assert (spec.target_return, spec.eval_episodes) == (250.0, 10)
    assert TASKS["BipedalWalker-v3"].target_return == 300.0
    assert TASKS["BipedalWalker-v3"].eval_episodes == 100


def test_task_spec_is_hashable_and_copies_kwargs():
    kwargs = {"continuous": True}
    spec = TaskSpec(name="x", gym_id="LunarLander-v3", make_kwargs=kwargs)
    kwargs["continuous"] = False
    assert spec.make_kwargs == {"continuous": True}
    hash(spec)


def test_register_task_refuses_duplicates():
    with pytest.raises(ValueError, match="already registered"):
        register_task(TaskSpec(name="Pendulum-v1", gym_id="Pendulum-v1"))


def test_plain_gymnasium_id_without_target():
    spec = resolve_task("MountainCarContinuous-v0")
    assert spec.gym_id == "MountainCarContinuous-v0"
    assert spec.target_return is None
    assert spec.eval_episodes == 100
    spec = resolve_task("MountainCarContinuous-v0", target=90, eval_episodes=3)
    assert (spec.target_return, spec.eval_episodes) == (90.0, 3)


def test_unknown_id_suggests_close_matches():
    with pytest.raises(EnvironmentSpecError) as info:
        resolve_task("LunarLanderContinous-v3")
    msg = str(info.value)
    assert "\n" not in msg
    assert "'LunarLanderContinous-v3'" in msg
    assert "did you mean" in msg and "LunarLanderContinuous-v3" in msg
    assert isinstance(info.value, UserError)


def test_unknown_id_case_insensitive_suggestion():
    with pytest.raises(EnvironmentSpecError, match="'Pendulum-v1'"):
        resolve_task("pendulum-v1")


def test_bad_overrides():
    with pytest.raises(ConfigError):
        resolve_task("Pendulum-v1", eval_episodes=0)
    with pytest.raises(ConfigError):
        resolve_task("Pendulum-v1", target=float("nan"))


def test_discrete_action_space_is_rejected():
    spec = resolve_task("CartPole-v1")
    with pytest.raises(EnvironmentSpecError, match="continuous Box action space.*Discrete"):
        make_env(spec)


def test_image_observation_space_is_rejected():
    class ImageObs(gymnasium.Env):
        observation_space = spaces.Box(0, 255, shape=(8, 8, 3), dtype=np.uint8)
        action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    with pytest.raises(EnvironmentSpecError, match="pixel"):
        check_spaces(ImageObs())


def test_unbounded_action_space_is_rejected():
    class Unbounded(gymnasium.Env):
        observation_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        action_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)

    with pytest.raises(EnvironmentSpecError, match="finite action bounds"):
        check_spaces(Unbounded())


def test_make_env_lunar_lander_continuous():
    env = make_env(resolve_task("LunarLanderContinuous-v3"))
    try:
        assert check_spaces(env) == (8, 2)
        assert env.spec is not None and env.spec.id == "LunarLander-v3"
    finally:
        env.close()


def test_module_env_id_form():
    spec = resolve_task("tests.core._custom_env:CustomEnv-v0", target=-0.1)
    assert spec.gym_id == "tests.core._custom_env:CustomEnv-v0"
    assert spec.target_return == -0.1
    env = make_env(spec)
    try:
        assert check_spaces(env) == (1, 1)
        obs, _ = env.reset(seed=0)
        assert obs.shape == (1,)
    finally:
        env.close()


def test_module_that_cannot_be_imported():
    with pytest.raises(EnvironmentSpecError, match="cannot import module 'tests.core._no_such_module'"):
        resolve_task("tests.core._no_such_module:Foo-v0")


def test_module_that_does_not_register_the_id():
    with pytest.raises(EnvironmentSpecError, match="did not register"):
        resolve_task("tests.core._custom_env:OtherEnv-v0")
