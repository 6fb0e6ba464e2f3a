"""The evaluation protocol: complete episodes with a fixed policy, stepped in parallel.

:class:`Evaluator` keeps its own environments (separate from the training environments) and runs
``n_episodes`` complete episodes, up to ``max_parallel`` at once, calling the policy once per time step on
the stacked observations of the episodes still running. Episode ``i`` is always reset with seed
``seed + i``, so successive evaluations of a learning agent start from the same initial states.
:func:`record_video` renders one episode to an mp4 (or a gif if mp4 writing fails).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np

from siac.core.envs import TaskSpec, env_spaces, make_env
from siac.core.loop import checked_observation, checked_reward, environment_raised
from siac.core.spaces import ObservationSpec

__all__ = ["EvalResult", "Evaluator", "Policy", "record_video"]

log = logging.getLogger(__name__)

Policy = Callable[[np.ndarray], np.ndarray]
"""Maps observations of shape ``(k, *obs_shape)`` to actions of shape ``(k, act_dim)``. The observations
are in the dtype the data path stores them in (:func:`~siac.core.envs.env_spaces`): float32 for flat ones,
uint8 for images."""


@dataclass
class EvalResult:
    """Outcome of one evaluation.

    Attributes:
        mean_return: Mean undiscounted episode return.
        std_return: Standard deviation of the episode returns (population, ``ddof=0``).
        n_episodes: Number of episodes run.
        returns: Return of each episode, shape ``(n_episodes,)``, float64, in seed order.
        lengths: Number of steps of each episode, shape ``(n_episodes,)``, int64, in seed order.
        wall_time_s: Wall-clock seconds the evaluation took.
    """

    mean_return: float
    std_return: float
    n_episodes: int
    returns: np.ndarray
    lengths: np.ndarray
    wall_time_s: float


def _actions_for(policy: Policy, obs: np.ndarray, act_dim: int) -> np.ndarray:
    """Call ``policy`` on ``obs`` (shape ``(k, *obs_shape)``) and check the actions' shape."""
    actions = np.asarray(policy(obs))
    k = obs.shape[0]
    if actions.shape != (k, act_dim):
        if actions.ndim <= 1 and actions.size == k * act_dim:  # e.g. (k,) for act_dim 1
            actions = actions.reshape(k, act_dim)
        else:
            raise ValueError(
                f"policy returned actions of shape {actions.shape} for observations of shape {obs.shape}; "
                f"expected ({k}, {act_dim})"
            )
    if not np.all(np.isfinite(actions)):
        raise ValueError("policy returned non-finite actions")
    return actions


class Evaluator:
    """Runs the evaluation protocol of one task.

    Args:
        spec: The task to evaluate on.
        n_episodes: Number of complete episodes per evaluation.
        seed: Episode ``i`` is reset with seed ``seed + i`` at every call to :meth:`evaluate`.
        max_parallel: Most environments stepped at once; more episodes run in waves. None: the task's
            ``eval_parallel``.

    The environments are created on the first call to :meth:`evaluate` and reused afterwards. Episodes
    end on ``terminated`` or ``truncated``; environments without a time limit must terminate by
    themselves.
    """

    def __init__(self, spec: TaskSpec, n_episodes: int, seed: int, max_parallel: int | None = None) -> None:
        if max_parallel is None:
            max_parallel = spec.eval_parallel
        if n_episodes < 1:
            raise ValueError(f"n_episodes must be at least 1, got {n_episodes}")
        if max_parallel < 1:
            raise ValueError(f"max_parallel must be at least 1, got {max_parallel}")
        self.spec = spec
        self.n_episodes = int(n_episodes)
        self.seed = int(seed)
        self.max_parallel = int(max_parallel)
        self._envs: list[gymnasium.Env] = []
        self._act_dim = 0
        self._obs_spec = ObservationSpec.flat(1)

    def _ensure_envs(self) -> list[gymnasium.Env]:
        n = min(self.n_episodes, self.max_parallel)
        while len(self._envs) < n:
            env = make_env(self.spec)
            self._envs.append(env)
            self._obs_spec, self._act_dim = env_spaces(env)
        return self._envs

    def evaluate(self, policy: Policy) -> EvalResult:
        """Run ``n_episodes`` complete episodes with ``policy`` and return their returns and lengths.

        ``policy`` is called once per time step with the stacked observations of the episodes still
        running in the current wave, shape ``(k, *obs_shape)`` (float32, or uint8 for images), and must
        return actions of shape ``(k, act_dim)`` already within the action bounds (they are not clipped here).
        """
        start = time.perf_counter()
        envs = self._ensure_envs()
        returns = np.zeros(self.n_episodes, dtype=np.float64)
        lengths = np.zeros(self.n_episodes, dtype=np.int64)
        for first in range(0, self.n_episodes, len(envs)):
            episodes = list(range(first, min(first + len(envs), self.n_episodes)))
            self._run_wave(policy, envs[: len(episodes)], episodes, returns, lengths)
        return EvalResult(
            mean_return=float(returns.mean()),
            std_return=float(returns.std()),
            n_episodes=self.n_episodes,
            returns=returns,
            lengths=lengths,
            wall_time_s=time.perf_counter() - start,
        )

    def _run_wave(
        self,
        policy: Policy,
        envs: Sequence[gymnasium.Env],
        episodes: Sequence[int],
        returns: np.ndarray,
        lengths: np.ndarray,
    ) -> None:
        """Run one episode per env (episode ``episodes[j]`` in ``envs[j]``) until all have ended. An environment
        that misbehaves (an exception, an observation of another shape, NaN or infinity) stops the evaluation
        with :class:`EnvironmentFaultError` naming the evaluation episode and step."""
        def where(j: int) -> str:
            return (f"step {lengths[episodes[j]]} of evaluation episode {episodes[j] + 1} (reset seed "
                    f"{self.seed + episodes[j]})")

        def guarded(j: int, method: str, *args, **kwargs) -> tuple:
            """``envs[j].method(*args, **kwargs)``, an exception of the environment's own named with the step."""
            try:
                return getattr(envs[j], method)(*args, **kwargs)
            except Exception as exc:  # the environment's own code failed
                raise environment_raised(method, exc, f"at {where(j)}") from exc

        obs = [checked_observation(guarded(j, "reset", seed=self.seed + episodes[j])[0],
                                   self._obs_spec, "first observation", where(j)) for j in range(len(envs))]
        running = list(range(len(envs)))
        while running:
            batch = np.stack([obs[j] for j in running])
            actions = _actions_for(policy, batch, self._act_dim)
            still_running = []
            for row, j in enumerate(running):
                action = actions[row].astype(envs[j].action_space.dtype, copy=False)
                lengths[episodes[j]] += 1
                next_obs, reward, terminated, truncated, _ = guarded(j, "step", action)
                obs[j] = checked_observation(next_obs, self._obs_spec, "observation", where(j))
                returns[episodes[j]] += checked_reward(reward, where(j))
                if not (terminated or truncated):
                    still_running.append(j)
            running = still_running

    def close(self) -> None:
        """Close the environments; a later :meth:`evaluate` creates new ones."""
        for env in self._envs:
            env.close()
        self._envs = []

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _even_frame(frame: np.ndarray) -> np.ndarray:
    """Pad an ``(H, W, 3)`` frame with black to even height and width (needed by yuv420p H.264)."""
    h, w = frame.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return frame
    return np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)))


def _write_mp4(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v2 as imageio

    with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, macro_block_size=2) as writer:
        for frame in frames:
            writer.append_data(_even_frame(frame))


def _write_gif(path: Path, frames: list[np.ndarray], fps: int) -> None:
    import imageio.v3 as iio

    iio.imwrite(path, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)


def record_video(
    spec: TaskSpec,
    policy: Policy,
    path: Path,
    seed: int,
    max_steps: int | None = None,
    fps: int = 50,
) -> tuple[Path, float]:
    """Render one episode of ``policy`` on ``spec`` and write it as a video.

    The episode is reset with ``seed`` and runs until it ends or after ``max_steps`` steps. ``policy``
    gets observations of shape ``(1, *obs_shape)``, as :class:`Evaluator` gives them. The video is written
    as mp4 to ``path`` (or as gif, to ``path`` with suffix ``.gif``, if ``path`` ends in ``.gif`` or mp4
    writing fails).

    Returns:
        The path written and the return of the steps that were run.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    env = make_env(spec, render_mode="rgb_array")
    try:
        obs_spec, act_dim = env_spaces(env)
        obs, _ = env.reset(seed=seed)
        frames = [np.asarray(env.render())]
        episode_return = 0.0
        steps = 0
        while max_steps is None or steps < max_steps:
            batch = np.asarray(obs, dtype=obs_spec.numpy_dtype)[None]
            action = _actions_for(policy, batch, act_dim)[0].astype(env.action_space.dtype, copy=False)
            obs, reward, terminated, truncated, _ = env.step(action)
            episode_return += float(reward)
            steps += 1
            frames.append(np.asarray(env.render()))
            if terminated or truncated:
                break
    finally:
        env.close()

    if path.suffix.lower() != ".gif":
        try:
            _write_mp4(path, frames, fps)
            return path, episode_return
        except Exception as ex:  # missing ffmpeg, unsupported codec, ...
            log.warning("writing mp4 %s failed (%s: %s); writing a gif instead", path, type(ex).__name__, ex)
            path.unlink(missing_ok=True)
            path = path.with_suffix(".gif")
    _write_gif(path, frames, fps)
    return path, episode_return
