"""A tiny continuous environment that registers itself as ``CustomEnv-v0`` when imported.

Used to test gymnasium's ``module:EnvId`` form (``tests.core._custom_env:CustomEnv-v0``). A point on a
line starts at a seeded position in [-1, 1]; each action in [-1, 1] moves it by ``0.1 * action``; the
reward is ``-x**2`` and the episode terminates once ``|x| < 0.05`` (or is truncated after 10 steps).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

ENV_ID = "CustomEnv-v0"
MAX_EPISODE_STEPS = 10


class CustomEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """1-D point that should be steered to the origin."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._x = 0.0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._x = float(self.np_random.uniform(-1.0, 1.0))
        return np.array([self._x], dtype=np.float32), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self._x += 0.1 * float(np.clip(action, -1.0, 1.0)[0])
        terminated = abs(self._x) < 0.05
        return np.array([self._x], dtype=np.float32), -(self._x**2), terminated, False, {}

    def render(self) -> np.ndarray:
        frame = np.zeros((32, 64, 3), dtype=np.uint8)
        col = int(np.clip((self._x + 1.0) / 2.0 * 63, 0, 63))
        frame[:, col] = 255
        return frame


if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point=CustomEnv, max_episode_steps=MAX_EPISODE_STEPS)
