"""IAC wired together: the deterministic integrated network and its learner, the replay buffer and the
rounds (SIAC's batch and iteration growth when enabled) on the shared off-policy loop.

Usage::

    agent = IAC("LunarLanderContinuous-v3", preset("iac"), seed=100, run_dir="runs/ll-iac")
    agent.learn(150_000)
    agent.save("agent.pt"); agent = IAC.load("agent.pt")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from siac.algos.siac.schedule import growth_schedule
from siac.core.buffer import ReplayBuffer
from siac.core.checkpoint import save_checkpoint
from siac.core.context import AgentContext, load_agent, restoring, seed_streams
from siac.core.envs import TaskSpec
from siac.core.errors import ConfigError
from siac.core.evaluation import EvalResult
from siac.core.loop import EnvRunner
from siac.core.nn import count_parameters
from siac.core.offpolicy import LoopSettings, OffPolicyRun, RoundHooks, train_runs
from siac.core.session import TrainingSession, summarise

from .config import IACConfig
from .learner import IACHyper, IACLearner
from .networks import DeterministicIntegratedNetwork

ALGO = "iac"
PROGRESS_FIELDS = [
    "env_steps", "updates", "rounds", "critic_loss", "actor_objective", "regulariser", "objective", "reliability",
    "reliability_mean", "loss_average", "q_mean", "actor_update_share", "batch_size", "iterations", "rho",
    "train_episode_return", "steps_per_s", "updates_per_s", "wall_time_s",
]


class IACRounds(RoundHooks):
    """K and N of each round (SIAC's growth rho = 1 + B/M when enabled) and the progress columns."""

    def __init__(self, config: IACConfig, learner: IACLearner):
        self.config, self.learner, self.rho = config, learner, 1.0

    def end_exploration(self, run: OffPolicyRun) -> tuple[int, int]:
        cfg = self.config
        self.rho, iterations, batch_size = growth_schedule(len(run.buffer), run.buffer.capacity, cfg.iterations,
                                                           cfg.batch_size, cfg.batch_growth)
        return iterations, batch_size

    def round_row(self, run: OffPolicyRun, means: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        reliability = self.learner.reliability
        row = {"critic_loss": means.get("critic"), "actor_objective": means.get("actor"),
               "regulariser": means.get("regulariser"), "objective": means.get("objective"),
               "reliability": reliability, "reliability_mean": means.get("reliability"),
               "loss_average": float(self.learner.state.loss_average), "q_mean": means.get("q"),
               "actor_update_share": means.get("actor_included"), "rho": self.rho}
        return row, {"lam": f"{reliability:.3f}"}

    def state_dict(self) -> dict:
        return {"rho": self.rho}

    def load_state_dict(self, state: dict) -> None:
        self.rho = float(state["rho"])


class IAC:
    """An IAC agent on one Box-action environment."""

    algo = ALGO
    config_class = IACConfig

    def __init__(
        self,
        env: str | TaskSpec | gym.Env,
        config: IACConfig | None = None,
        *,
        seed: int = 0,
        device: str = "cpu",
        target_return: float | None = None,
        eval_every: int = 10_000,
        eval_episodes: int | None = None,
        run_dir: str | Path | None = None,
        checkpoint_every: int = 10_000,
        progress: bool = True,
        tensorboard: bool = False,
    ):
        self.config = cfg = (config or IACConfig()).validate()
        self.ctx = ctx = AgentContext(
            env, seed=seed, device=device, target_return=target_return, eval_every=eval_every,
            eval_episodes=eval_episodes, run_dir=run_dir, checkpoint_every=checkpoint_every, progress=progress,
            tensorboard=tensorboard)
        self.task, self.env, self.device = ctx.task, ctx.env, ctx.device
        self.obs_spec, self.act_dim, self.scaler = ctx.obs_spec, ctx.act_dim, ctx.scaler
        init_seed, act_seed, update_seed, warmup_seed, env_seed = seed_streams(ctx.seed, 5)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(init_seed)
            net = DeterministicIntegratedNetwork(
                self.obs_spec, self.act_dim, width=cfg.width, internal_layers=cfg.internal_layers,
                internal=cfg.internal, activation=cfg.activation, combine=cfg.combine, layout=cfg.layout,
                init=cfg.init).to(self.device)
        self.learner = IACLearner(
            net, lr=cfg.lr, shared_lr_scale=cfg.shared_lr_scale,
            hp=IACHyper(gamma=cfg.gamma, tau=cfg.tau, polyak=cfg.polyak, policy_noise=cfg.policy_noise,
                        noise_clip=cfg.noise_clip, policy_delay=cfg.policy_delay,
                        reliability_override=cfg.reliability_override),
            exploration_noise=cfg.exploration_noise, compile=cfg.compile_update)
        self.rounds = IACRounds(cfg, self.learner)
        self.run = OffPolicyRun(
            runner=EnvRunner(self.env, env_seed % 2**31, self.scaler),
            buffer=ReplayBuffer(cfg.buffer_size, self.obs_spec, self.act_dim, self.device),
            learner=self.learner,
            settings=LoopSettings(warmup_steps=cfg.warmup_steps, round_steps=cfg.round_steps,
                                  iterations=cfg.iterations, batch_size=cfg.batch_size,
                                  reward_scale=cfg.reward_scale, reset_each_round=cfg.reset_each_round),
            act_generator=torch.Generator(device=self.device).manual_seed(act_seed),
            update_generator=torch.Generator(device=self.device).manual_seed(update_seed),
            warmup_rng=np.random.default_rng(warmup_seed),
            act_dim=self.act_dim,
            hooks=self.rounds,
        )

    @property
    def obs_dim(self) -> int:
        return self.obs_spec.flat_dim

    @property
    def seed(self) -> int:
        return self.ctx.seed

    @property
    def net(self) -> DeterministicIntegratedNetwork:
        return self.learner.net

    @property
    def buffer(self) -> ReplayBuffer:
        return self.run.buffer

    @property
    def trainable_params(self) -> int:
        return count_parameters(self.net)

    @property
    def env_steps(self) -> int:
        """Environment samplings so far: warm-up included, evaluation excluded."""
        return self.run.state.env_steps

    def run_config(self, total_steps: int | None = None) -> dict[str, Any]:
        return self.ctx.run_config(ALGO, total_steps, self.config.to_dict())

    # -- acting ------------------------------------------------------------------------------------
    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) in the environment's units for one observation or a batch; exploration actions draw
        their noise from this agent's acting stream."""
        spec = self.obs_spec
        obs = np.asarray(obs, dtype=spec.numpy_dtype)
        single = obs.ndim == len(spec.shape)
        if obs.shape[-len(spec.shape):] != spec.shape:
            raise ValueError(f"observation of shape {obs.shape}; the agent expects {spec.shape} or a batch of them")
        obs_t = torch.as_tensor(obs[None] if single else obs, device=self.device)
        if deterministic:
            action = self.learner.act(obs_t)
        else:
            noise = torch.randn((obs_t.shape[0], self.act_dim), generator=self.run.act_generator, device=self.device)
            action = self.learner.explore(obs_t, noise)
        env_action = self.scaler.to_env(action.cpu().numpy())
        return env_action[0] if single else env_action

    def evaluate(self, n_episodes: int | None = None) -> EvalResult:
        """The evaluation protocol: n episodes with deterministic actions on separate env instances."""
        return self.ctx.evaluate(lambda o: self.predict(o, deterministic=True), n_episodes)

    # -- training ----------------------------------------------------------------------------------
    def session(self, total_steps: int) -> TrainingSession:
        return TrainingSession(self, total_steps, PROGRESS_FIELDS)

    def learn(self, total_steps: int) -> IAC:
        """Train until ``total_steps`` environment samplings (warm-up included); a run directory's
        checkpoint of the same run is resumed first."""
        learn_together([self], total_steps)
        return self

    # -- persistence -------------------------------------------------------------------------------
    def summary_extras(self) -> dict[str, Any]:
        return {"updates": self.run.state.updates}

    def summary(self) -> dict[str, Any]:
        return summarise(self)

    def save(self, path: str | Path, include_buffer: bool = False) -> Path:
        """Write the agent (and, for resuming training, the replay buffer) atomically to ``path``."""
        state = {"algo": ALGO, "config": self.config.to_dict(), **self.ctx.state(),
                 **self.run.state_dict(include_buffer)}
        return save_checkpoint(state, path)

    def restore(self, state: dict[str, Any], buffer: bool = True) -> None:
        with restoring():
            self.ctx.restore(state)
            self.run.load_state_dict(state, buffer=buffer)

    @classmethod
    def load(cls, path: str | Path, env: str | TaskSpec | gym.Env | None = None, *, device: str = "cpu",
             run_dir: str | Path | None = None, progress: bool = True) -> IAC:
        """Re-create an agent from :meth:`save`'s file (its environment unless ``env`` is given)."""
        return load_agent(cls, IACConfig, path, env, algos=(ALGO,), device=device, run_dir=run_dir,
                          progress=progress)

    def close(self) -> None:
        self.ctx.close()


def learn_together(agents: list[IAC], total_steps: int) -> None:
    """Train several seeds of one configuration in one process, their acting and updates batched."""
    if total_steps < 1:
        raise ConfigError(f"total_steps must be >= 1, got {total_steps}")
    shapes = {(a.obs_spec, a.act_dim, str(a.device)) for a in agents}
    if not agents or len(shapes) != 1 or len({repr(a.config) for a in agents}) != 1:
        raise ValueError("the seeds trained together must share the environment, configuration and device")
    train_runs([a.run for a in agents], total_steps, lambda i: agents[i].session(total_steps))
