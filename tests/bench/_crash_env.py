"""A task whose environment raises on its first step, for the bench's crash handling."""

import gymnasium
from gymnasium.envs.classic_control.pendulum import PendulumEnv


class CrashingPendulum(PendulumEnv):
    def step(self, action):
        raise RuntimeError("this environment always crashes")


if "CrashingPendulum-v0" not in gymnasium.registry:
    gymnasium.register("CrashingPendulum-v0", entry_point=CrashingPendulum, max_episode_steps=200)
