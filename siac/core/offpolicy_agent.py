"""What every agent on the shared off-policy loop offers its users, written once: acting in the
environment's units, the evaluation protocol, training (alone or with other seeds), the summary, and
saving, restoring and loading.

An agent class provides ``algo``, ``config_class`` and ``progress_fields`` and, in its ``_build``
(:class:`~siac.core.agent.Agent`), the parts these methods use: ``learner`` (acting through ``act`` and
``explore``) and ``run`` (its :class:`~siac.core.offpolicy.OffPolicyRun`, from :func:`offpolicy_run`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch

from .agent import Agent
from .buffer import ReplayBuffer
from .checkpoint import save_checkpoint
from .context import AgentContext, load_agent, restoring
from .envs import TaskSpec
from .errors import ConfigError
from .loop import EnvRunner
from .offpolicy import LoopSettings, OffPolicyLearner, OffPolicyRun, RoundHooks, train_runs
from .session import TrainingSession


def offpolicy_run(ctx: AgentContext, config: Any, learner: OffPolicyLearner, buffer: ReplayBuffer,
                  hooks: RoundHooks, *, act_seed: int, update_seed: int, warmup_seed: int, env_seed: int,
                  reset_each_round: bool = False, log_every: int = 1) -> OffPolicyRun:
    """One seed's run on the shared loop: ``ctx``'s training environment and ``buffer``, the round structure
    of ``config`` (its ``warmup_steps``, ``round_steps``, ``iterations``, ``batch_size`` and ``reward_scale``),
    and explicit random streams for acting noise, update noise and sampling, warm-up actions and the
    environment's resets; a progress row every round, or at most every ``log_every`` samplings."""
    return OffPolicyRun(
        runner=EnvRunner(ctx.env, env_seed % 2**31, ctx.scaler),
        buffer=buffer,
        learner=learner,
        settings=LoopSettings(warmup_steps=config.warmup_steps, round_steps=config.round_steps,
                              iterations=config.iterations, batch_size=config.batch_size,
                              reward_scale=config.reward_scale, reset_each_round=reset_each_round,
                              log_every=log_every),
        act_generator=torch.Generator(device=ctx.device).manual_seed(act_seed),
        update_generator=torch.Generator(device=ctx.device).manual_seed(update_seed),
        warmup_rng=np.random.default_rng(warmup_seed),
        act_dim=ctx.act_dim,
        hooks=hooks,
    )


class OffPolicyAgent(Agent):
    progress_fields: ClassVar[list[str]]
    learner: Any
    run: OffPolicyRun

    @property
    def buffer(self) -> ReplayBuffer:
        return self.run.buffer

    @property
    def env_steps(self) -> int:
        """Environment samplings so far: warm-up included, evaluation excluded."""
        return self.run.state.env_steps

    # -- acting ------------------------------------------------------------------------------------
    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) in the environment's units for one observation (shape ``obs_spec.shape``) or a batch
        (n, ...). Stochastic actions draw their noise from this agent's acting stream."""
        batch, single = self.ctx.observations(obs)
        obs_t = torch.as_tensor(batch, device=self.ctx.device)
        if deterministic:
            action = self.learner.act(obs_t)
        else:
            noise = torch.randn((obs_t.shape[0], self.ctx.act_dim), generator=self.run.act_generator,
                                device=self.ctx.device)
            action = self.learner.explore(obs_t, noise)
        env_action = self.ctx.scaler.to_env(action.cpu().numpy())
        return env_action[0] if single else env_action

    # -- training ----------------------------------------------------------------------------------
    def session(self, total_steps: int) -> TrainingSession:
        """This agent's training session to ``total_steps``: run directory, schedule, progress, Ctrl-C."""
        return TrainingSession(self, total_steps, self.progress_fields)

    def learn(self, total_steps: int):
        """Train until ``total_steps`` environment samplings (warm-up included) have been taken.

        With a run directory, an existing checkpoint of the same run is resumed first.
        """
        learn_together([self], total_steps)
        return self

    # -- persistence -------------------------------------------------------------------------------
    def summary_extras(self) -> dict[str, Any]:
        return {"updates": self.run.state.updates}

    def save(self, path: str | Path, include_buffer: bool = False) -> Path:
        """Write the agent (and, for resuming training, the replay buffer) atomically to ``path``."""
        state = {"algo": self.algo, "config": self.config.to_dict(), **self.ctx.state(),
                 **self.run.state_dict(include_buffer)}
        return save_checkpoint(state, path)

    def restore(self, state: dict[str, Any], buffer: bool = True) -> None:
        """Continue from a checkpoint's state (see :meth:`save`)."""
        with restoring():
            self.ctx.restore(state)
            self.run.load_state_dict(state, buffer=buffer)

    @classmethod
    def load(cls, path: str | Path, env: str | TaskSpec | gym.Env | None = None, *, device: str = "cpu",
             run_dir: str | Path | None = None, progress: bool = True):
        """Re-create an agent from :meth:`save`'s file (its environment unless ``env`` is given)."""
        return load_agent(cls, cls.config_class, path, env, algos=(cls.algo,), device=device, run_dir=run_dir,
                          progress=progress)


def learn_together(agents: list[OffPolicyAgent], total_steps: int) -> None:
    """Train several seeds of one algorithm and configuration in one process, their acting and updates batched
    (each seed gets exactly what it would get alone; see :func:`siac.core.offpolicy.train_runs`)."""
    if total_steps < 1:
        raise ConfigError(f"total_steps must be >= 1, got {total_steps}")
    kinds = {(type(a), a.ctx.obs_spec, a.ctx.act_dim, str(a.ctx.device)) for a in agents}
    if not agents or len(kinds) != 1 or len({repr(a.config) for a in agents}) != 1:
        raise ValueError("the seeds trained together must share the algorithm, environment, configuration "
                         "and device")
    train_runs([a.run for a in agents], total_steps, lambda i: agents[i].session(total_steps))
