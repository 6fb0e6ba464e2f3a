"""The environment-facing parts every agent shares, as one object an agent holds (composition, not a base
class): the task and its training environment, spaces and action scaling, the device, explicit seeds,
the evaluation protocol, and the run directory with its schedule."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .box2d_shapes import own_fixture_shapes
from .checkpoint import load_checkpoint
from .envs import TaskSpec, env_spaces, make_env, resolve_task, task_from_file
from .errors import CheckpointError, ConfigError, ObservationError
from .evaluation import EvalResult, Evaluator
from .frame_buffer import make_replay_buffer, replay_memory
from .loop import ActionScaler
from .pixels import PIXEL_EVAL_PARALLEL, stacked_frames
from .rundir import RunDirectory
from .session import RunClock
from .spaces import ObservationSpec


def task_from(env: str | TaskSpec | gym.Env, target_return: float | None) -> TaskSpec:
    """The task of an env id, a TaskSpec or a gymnasium.Env instance (re-creatable from its spec)."""
    if isinstance(env, TaskSpec):
        return env if target_return is None else dataclasses.replace(env, target_return=target_return)
    if isinstance(env, str):
        return resolve_task(env, target=target_return)
    if isinstance(env, gym.Env):
        if env.spec is None:
            raise ConfigError("an environment instance without a spec cannot be re-created for evaluation; "
                              "pass its registered id instead")
        return TaskSpec(name=env.spec.id, gym_id=env.spec.id, make_kwargs=dict(env.spec.kwargs),
                        target_return=target_return)
    raise ConfigError(f"env must be an id, a TaskSpec or a gymnasium.Env, got {type(env).__name__}")


def seed_streams(seed: int, count: int) -> list[int]:
    """``count`` independent integer seeds derived from one run seed."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(count)]


class AgentContext:
    def __init__(
        self,
        env: str | TaskSpec | gym.Env,
        *,
        seed: int,
        device: str,
        target_return: float | None,
        eval_every: int,
        eval_episodes: int | None,
        run_dir: str | Path | None,
        checkpoint_every: int,
        progress: bool,
        tensorboard: bool,
    ):
        for name, value in (("eval_every", eval_every), ("checkpoint_every", checkpoint_every),
                            ("eval_episodes", 1 if eval_episodes is None else eval_episodes)):
            # eval_episodes 0 must not silently mean the task's default
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be at least 1, got {value!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
            raise ConfigError(f"seed must be an integer from 0 to 2**32 - 1, got {seed!r}")
        device = str(device) if isinstance(device, torch.device) else device
        if not isinstance(device, str) or not re.fullmatch(r"cpu|cuda(:\d+)?", device):
            raise ConfigError(f"device must be cpu, cuda or cuda:<index>, got {device!r}")
        if device.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for, but no CUDA GPU is available")
        self.task = task_from(env, target_return)
        self.seed = int(seed)
        self.device = torch.device(device)
        self.eval_every, self.checkpoint_every = int(eval_every), int(checkpoint_every)
        self.eval_episodes = int(eval_episodes or self.task.eval_episodes)
        self.progress_enabled, self.tensorboard = progress, tensorboard
        self.env = env if isinstance(env, gym.Env) else make_env(self.task)
        own_fixture_shapes()  # make_env did it for its own environments; a given one may be Box2D's too
        self.obs_spec, self.act_dim = env_spaces(self.env)
        self.scaler = ActionScaler(self.env.action_space)
        self.eval_seed = int(np.random.SeedSequence([self.seed, 7919]).generate_state(1)[0]) % 2**31
        self.run_dir = RunDirectory(run_dir) if run_dir is not None else None
        self.clock = RunClock(next_eval_at=self.eval_every)
        self.evaluations: list[dict[str, float]] = []
        self.commits: list[str] = []  # the code of every session of the run so far, oldest first
        #: Further entries of config.yaml from whoever set the run up (:func:`siac.run.train` records the
        #: run settings the agent does not know, such as the preset and the thread count).
        self.recorded: dict[str, Any] = {}
        self._evaluator: Evaluator | None = None

    @property
    def obs_dim(self) -> int:
        """The number of features of flat observations, for the networks that take a vector (an error for
        images)."""
        return self.obs_spec.flat_dim

    def observations(self, obs: Any) -> tuple[np.ndarray, bool]:
        """What ``predict`` was given as a batch in the dtype observations are stored in, and whether it was one
        observation (of the space's shape) rather than a batch of them. An observation of another shape, not
        a number, or (float observations) not finite is an :class:`ObservationError` saying so."""
        spec = self.obs_spec
        try:
            array = np.asarray(obs, dtype=spec.numpy_dtype)
        except (TypeError, ValueError) as exc:
            raise ObservationError(f"predict needs an observation of shape {spec.shape} or a batch (n, "
                                   f"{', '.join(map(str, spec.shape))}) of numbers; got {type(obs).__name__}: {exc}"
                                   ) from None
        rank = len(spec.shape)
        if array.shape[-rank:] != spec.shape or array.ndim not in (rank, rank + 1):
            raise ObservationError(f"predict was given an observation of shape {array.shape}; this agent's "
                                   f"environment has observations of shape {spec.shape} (a batch: (n, "
                                   f"{', '.join(map(str, spec.shape))}))")
        if spec.dtype == "float32" and not np.all(np.isfinite(array)):
            bad = np.argwhere(~np.isfinite(array))[0]
            raise ObservationError(f"predict was given a non-finite observation ({array[tuple(bad)]} at index "
                                   f"{tuple(int(i) for i in bad)})")
        single = array.ndim == rank
        return (array[None] if single else array), single

    def replay_buffer(self, capacity: int, extra_bytes: int = 0):
        """The replay buffer for this task's observations (:func:`~siac.core.frame_buffer.make_replay_buffer`).
        For images it first prints what the buffer (with ``extra_bytes`` more of the run) needs in memory and
        on disk, and refuses with :class:`ConfigError` a configuration that does not fit the available memory."""
        frames = stacked_frames(self.env)
        line = replay_memory(capacity, self.obs_spec, self.act_dim, frames, extra_bytes)
        if line and self.progress_enabled:
            print(line)
        return make_replay_buffer(capacity, self.obs_spec, self.act_dim, self.device, frames)

    @property
    def eval_parallel(self) -> int:
        """Environments the evaluator steps at once: the task's ``eval_parallel``, at most
        :data:`PIXEL_EVAL_PARALLEL` for images (each renders frames and holds a stack, and a batch of images
        through a CNN is large), also for an image environment the registry does not know."""
        if self.obs_spec.is_flat:
            return self.task.eval_parallel
        return min(self.task.eval_parallel, PIXEL_EVAL_PARALLEL)

    def evaluate(self, policy: Callable[[np.ndarray], np.ndarray], n_episodes: int | None = None) -> EvalResult:
        """The evaluation protocol: n episodes with ``policy`` (deterministic, env units) on separate
        environment instances, from the same initial states at every call."""
        if n_episodes is not None and n_episodes != self.eval_episodes:
            with Evaluator(self.task, n_episodes, self.eval_seed, self.eval_parallel) as evaluator:
                return evaluator.evaluate(policy)
        if self._evaluator is None:
            self._evaluator = Evaluator(self.task, self.eval_episodes, self.eval_seed, self.eval_parallel)
        return self._evaluator.evaluate(policy)

    def run_config(self, algo: str, total_steps: int | None, algo_config: dict[str, Any]) -> dict[str, Any]:
        """What config.yaml holds: everything needed to rerun the training."""
        return {
            "algo": algo, **self.recorded, "env_id": self.task.name, "gym_id": self.task.gym_id,
            "make_kwargs": dict(self.task.make_kwargs), "seed": self.seed, "device": str(self.device),
            "target_return": self.task.target_return, "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes, "checkpoint_every": self.checkpoint_every,
            "total_steps": total_steps, algo: algo_config,
        }

    def state(self) -> dict[str, Any]:
        """The context's part of a checkpoint."""
        return {
            "task": {"name": self.task.name, "gym_id": self.task.gym_id, "make_kwargs": dict(self.task.make_kwargs),
                     "target_return": self.task.target_return, "eval_episodes": self.task.eval_episodes},
            **self.obs_spec.state(), "act_dim": self.act_dim, "seed": self.seed,
            "eval_every": self.eval_every, "eval_episodes": self.eval_episodes,
            "checkpoint_every": self.checkpoint_every,
            "clock": dataclasses.asdict(self.clock), "evaluations": self.evaluations,
            "commits": list(self.commits),
        }

    def restore(self, state: dict[str, Any]) -> None:
        saved = ObservationSpec.from_state(state)
        if (saved, state["act_dim"]) != (self.obs_spec, self.act_dim):
            raise CheckpointError(
                f"checkpoint is for {saved.describe()}, act_dim={state['act_dim']}; this environment "
                f"has {self.obs_spec.describe()}, act_dim={self.act_dim}")
        self.clock = RunClock(**{**dataclasses.asdict(RunClock(next_eval_at=self.eval_every)), **state["clock"]})
        self.evaluations = list(state["evaluations"])
        self.commits = list(state.get("commits", []))  # none in a checkpoint from before they were kept

    @staticmethod
    def constructor_arguments(state: dict[str, Any], path: str | Path, *, check_task: bool = True
                              ) -> tuple[TaskSpec, dict[str, Any]]:
        """The task and keyword arguments that re-create an agent from a checkpoint's state. The task is
        data from a file: with ``check_task`` it must name an environment already known
        (:func:`~siac.core.envs.task_from_file`), so that building it imports nothing."""
        try:
            if not isinstance(state["task"], dict):
                raise TypeError(f"task is a {type(state['task']).__name__}")
            task = task_from_file(state["task"], f"checkpoint {path}") if check_task else TaskSpec(**state["task"])
            kwargs = {"seed": state["seed"], "eval_every": state["eval_every"],
                      "eval_episodes": state["eval_episodes"], "checkpoint_every": state["checkpoint_every"]}
        except (KeyError, TypeError) as exc:
            raise CheckpointError(f"{path} lacks agent fields: {exc}") from exc
        return task, kwargs

    def close(self) -> None:
        if self._evaluator is not None:
            self._evaluator.close()
        self.env.close()


@contextmanager
def restoring() -> Iterator[None]:
    """Around an agent's restore: a checkpoint whose state does not fit raises :class:`CheckpointError`."""
    try:
        yield
    except CheckpointError:
        raise
    except (KeyError, RuntimeError, ValueError, TypeError) as exc:
        raise CheckpointError(f"checkpoint does not fit this agent: {exc}") from exc


def load_agent(agent_class: type, config_class: type, path: str | Path, env: str | TaskSpec | gym.Env | None, *,
               algos: tuple[str, ...], device: str, run_dir: str | Path | None, progress: bool):
    """Re-create an agent from its checkpoint at ``path`` (on its own task unless ``env`` is given): the
    checkpoint must hold one of ``algos``; the agent is built from its configuration, then restored."""
    state = load_checkpoint(path)
    if state.get("algo") not in algos:
        raise CheckpointError(f"{path} holds a {state.get('algo')!r} agent, not {' or '.join(map(repr, algos))}")
    # The checkpoint's own environment id is checked unless the caller names the environment to use.
    task, kwargs = AgentContext.constructor_arguments(state, path, check_task=env is None)
    try:
        config = config_class.from_dict(state["config"])
    except KeyError as exc:
        raise CheckpointError(f"{path} lacks agent fields: {exc}") from exc
    agent = agent_class(env if env is not None else task, config, device=device,
                        target_return=task.target_return if env is None else None, run_dir=run_dir,
                        progress=progress, **kwargs)
    agent.restore(state)
    return agent
