"""The environment side of training: stepping one environment, episode bookkeeping, action scaling.

Nothing here computes a loss or knows an algorithm: a runner turns actions into transitions.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from .envs import env_spaces
from .errors import EnvironmentFaultError
from .spaces import ObservationSpec


def episode_seed(base_seed: int, episode_index: int) -> int:
    """The reset seed of the n-th episode, derived from the run seed so that a resumed run can reproduce
    the episodes it would have seen."""
    return int(np.random.SeedSequence([base_seed, episode_index]).generate_state(1)[0])


class ActionScaler:
    """Maps the policy's tanh range [-1, 1] onto a Box action space's bounds."""

    def __init__(self, space: gym.spaces.Box):
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)

    def to_env(self, action: np.ndarray) -> np.ndarray:
        return (self.low + (np.asarray(action, dtype=np.float64) + 1.0) * 0.5 * (self.high - self.low)).astype(
            np.float32)


@dataclass
class Transition:
    obs: np.ndarray
    action: np.ndarray  # in the policy's [-1, 1] range
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool


def checked_observation(obs: object, spec: ObservationSpec, what: str, where: str) -> np.ndarray:
    """``obs`` in ``spec``'s dtype, or :class:`EnvironmentFaultError` (naming ``where`` it came) if its shape is
    not the observation space's or (float observations) it holds NaN or infinity."""
    try:
        array = np.asarray(obs, dtype=spec.numpy_dtype)
    except (TypeError, ValueError) as exc:
        raise EnvironmentFaultError(f"the environment returned an unreadable {what} at {where}: {exc}") from exc
    if array.shape != spec.shape:
        raise EnvironmentFaultError(f"the environment returned a {what} of shape {array.shape} at {where}; its "
                                    f"observation space has shape {spec.shape}")
    if np.issubdtype(array.dtype, np.floating) and not np.isfinite(array).all():
        raise EnvironmentFaultError(f"the environment returned a non-finite {what} at {where}: "
                                    f"{array.tolist() if array.size <= 8 else 'NaN or inf among its values'}")
    return array


def checked_reward(reward: object, where: str) -> float:
    """``reward`` as a float, or :class:`EnvironmentFaultError` if it is not a finite number."""
    try:
        value = float(reward)
    except (TypeError, ValueError) as exc:
        raise EnvironmentFaultError(f"the environment returned a reward that is not a number ({reward!r}) "
                                    f"at {where}") from exc
    if not math.isfinite(value):
        raise EnvironmentFaultError(f"the environment returned a non-finite reward ({value}) at {where}")
    return value


def episode_position(step: int, episode: int, reset_seed: int | None) -> str:
    """Where in training an environment is, as the errors about it say: ``step t of episode i (reset seed s)``."""
    return f"step {step} of episode {episode} (reset seed {reset_seed})"


def environment_raised(method: str, exc: Exception, where: str) -> EnvironmentFaultError:
    """The error for an exception raised by the environment's own ``method`` (``reset`` or ``step``) ``where``."""
    return EnvironmentFaultError(f"the environment's {method} raised {type(exc).__name__}: {exc} ({where})")


class EnvRunner:
    """Steps one environment, resetting it when an episode ends, and records episode returns.

    Observations come out in the dtype of ``obs_spec`` (by default the environment's, see
    :func:`~siac.core.envs.env_spaces`): float32 for flat observations, uint8 for images.
    """

    def __init__(self, env: gym.Env, seed: int, scaler: ActionScaler, history: int = 100,
                 obs_spec: ObservationSpec | None = None):
        if obs_spec is None:
            obs_spec = env_spaces(env)[0]
        self.env, self.seed, self.scaler = env, seed, scaler
        self.obs_spec = obs_spec
        self.obs_dtype = obs_spec.numpy_dtype
        self.episodes_started = 0
        self.obs: np.ndarray | None = None
        self.episode_reset_seed: int | None = None  # the seed the current episode was reset with
        self.episode_return = 0.0
        self.recent_returns: deque[float] = deque(maxlen=history)
        self.completed_episodes = 0
        self.episode_step = 0  # steps taken in the current episode (not saved: a resumed run starts a new one)

    def _where(self) -> str:
        return episode_position(self.episode_step, self.episodes_started, self.episode_reset_seed)

    def _checked_obs(self, obs: object, what: str) -> np.ndarray:
        return checked_observation(obs, self.obs_spec, what, self._where())

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Start a new episode (also used to cut the running one, e.g. on resume or at a round start),
        from the given reset seed or the next of this runner's own."""
        self.episode_reset_seed = episode_seed(self.seed, self.episodes_started) if seed is None else int(seed)
        self.episode_step = 0
        try:
            obs, _ = self.env.reset(seed=self.episode_reset_seed)
        except Exception as exc:  # the environment's own code failed
            raise environment_raised("reset", exc, f"episode {self.episodes_started + 1}, reset seed "
                                     f"{self.episode_reset_seed}") from exc
        self.episodes_started += 1
        self.obs = self._checked_obs(obs, "first observation")
        self.episode_return = 0.0
        return self.obs

    def current_obs(self) -> np.ndarray:
        return self.reset() if self.obs is None else self.obs

    def step(self, action: np.ndarray) -> Transition:
        """Apply a policy-range action; the next call starts a new episode if this one ended."""
        obs = self.current_obs()
        self.episode_step += 1
        try:
            next_obs, reward, terminated, truncated, _ = self.env.step(self.scaler.to_env(action))
        except Exception as exc:  # the environment's own code failed
            raise environment_raised("step", exc, f"at {self._where()}") from exc
        next_obs = self._checked_obs(next_obs, "observation")
        reward = checked_reward(reward, self._where())
        self.episode_return += reward
        transition = Transition(obs, np.asarray(action, dtype=np.float32), float(reward), next_obs,
                                bool(terminated), bool(truncated))
        if terminated or truncated:
            self.recent_returns.append(self.episode_return)
            self.completed_episodes += 1
            self.obs = None
        else:
            self.obs = next_obs
        return transition

    def state_dict(self) -> dict:
        return {"episodes_started": self.episodes_started, "completed_episodes": self.completed_episodes,
                "recent_returns": list(self.recent_returns)}

    def load_state_dict(self, state: dict) -> None:
        """Restore the counters. The running episode cannot be restored (simulators do not save their
        state), so the next step starts a fresh episode; the cut transition was stored as non-terminal."""
        self.episodes_started = int(state["episodes_started"])
        self.completed_episodes = int(state["completed_episodes"])
        self.recent_returns = deque(state["recent_returns"], maxlen=self.recent_returns.maxlen)
        self.obs = None


class CheckedEnv(gym.Wrapper):
    """An environment that raises :class:`EnvironmentFaultError`, naming the step and the episode, where
    :class:`EnvRunner` would: on an observation of the wrong shape or with NaN or infinity, a reward that is not
    a finite number, or an exception inside its ``reset`` or ``step``. For loops that step an environment
    themselves (the Stable-Baselines3 anchors); what it returns is the environment's own, unchanged."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.obs_spec = env_spaces(env)[0]
        self.episodes_started = 0
        self.episode_step = 0
        self.episode_reset_seed: int | None = None

    def _where(self) -> str:
        return episode_position(self.episode_step, self.episodes_started, self.episode_reset_seed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.episode_reset_seed, self.episode_step = seed, 0
        try:
            obs, info = self.env.reset(seed=seed, options=options)
        except Exception as exc:  # the environment's own code failed
            raise environment_raised("reset", exc, f"episode {self.episodes_started + 1}, reset seed {seed}") from exc
        self.episodes_started += 1
        checked_observation(obs, self.obs_spec, "first observation", self._where())
        return obs, info

    def step(self, action):
        self.episode_step += 1
        try:
            obs, reward, terminated, truncated, info = self.env.step(action)
        except Exception as exc:  # the environment's own code failed
            raise environment_raised("step", exc, f"at {self._where()}") from exc
        checked_observation(obs, self.obs_spec, "observation", self._where())
        checked_reward(reward, self._where())
        return obs, reward, terminated, truncated, info
