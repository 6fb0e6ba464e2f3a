"""SIAC wired together: the integrated network and its learner, the replay buffer, SIAC's round hooks and
the mixed-exploration helper, on the shared off-policy loop (:mod:`siac.core.offpolicy`).

Algorithm 1 runs as that loop's rounds: T exploration steps (Part I, lines 8-25) then K updates (Part II,
lines 27-35). A checkpoint can be taken anywhere, at a round boundary on schedule or mid-round on Ctrl-C,
and a resumed run carries on from exactly that point.

Usage::

    agent = SIAC("LunarLanderContinuous-v3", preset("l5-no-mixed"), seed=100, run_dir="runs/ll")
    agent.learn(300_000)
    action = agent.predict(obs, deterministic=True)
    agent.save("agent.pt"); agent = SIAC.load("agent.pt")
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from siac.core.buffer import ReplayBuffer
from siac.core.checkpoint import save_checkpoint
from siac.core.context import AgentContext, load_agent, restoring, seed_streams
from siac.core.envs import TaskSpec, make_env
from siac.core.errors import ConfigError
from siac.core.evaluation import EvalResult
from siac.core.loop import EnvRunner
from siac.core.nn import count_parameters
from siac.core.offpolicy import LoopSettings, OffPolicyRun, train_runs
from siac.core.session import TrainingSession, summarise

from .config import SIACConfig
from .helper import HelperSettings, MixedExplorationHelper
from .learner import SIACLearner, UpdateHyper
from .networks import IntegratedNetwork
from .rounds import SIACRounds

ALGO = "siac"
PROGRESS_FIELDS = [
    "env_steps", "updates", "rounds", "critic_loss", "actor_objective", "reliability", "reliability_mean",
    "loss_average",
    "alpha", "entropy", "q_mean", "batch_size", "iterations", "rho", "round_reward", "exploration_reward",
    "best_exploration_reward", "train_episode_return", "steps_per_s", "updates_per_s", "helper_enabled",
    "siac_samples", "helper_round_samples", "helper_samples", "helper_fit_kl", "helper_policy_loss", "helper_approx_kl",
    "wall_time_s",
]


class SIAC:
    """A SIAC agent on one Box-action environment."""

    algo = ALGO

    def __init__(
        self,
        env: str | TaskSpec | gym.Env,
        config: SIACConfig | None = None,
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
        self.config = cfg = (config or SIACConfig()).validate()
        self.ctx = ctx = AgentContext(
            env, seed=seed, device=device, target_return=target_return, eval_every=eval_every,
            eval_episodes=eval_episodes, run_dir=run_dir, checkpoint_every=checkpoint_every, progress=progress,
            tensorboard=tensorboard)
        self.task, self.env, self.device = ctx.task, ctx.env, ctx.device
        self.obs_spec, self.act_dim, self.scaler = ctx.obs_spec, ctx.act_dim, ctx.scaler
        (init_seed, act_seed, update_seed, warmup_seed, env_seed, helper_init_seed, helper_seed,
         helper_env_seed) = seed_streams(ctx.seed, 8)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(init_seed)
            net = self._build_network().to(self.device)
        self.learner = SIACLearner(
            net, lr=cfg.lr, shared_lr_scale=cfg.shared_lr_scale,
            initial_alpha=cfg.resolved_initial_alpha(self.act_dim),
            hp=UpdateHyper(gamma=cfg.gamma, tau=cfg.tau, polyak=cfg.polyak,
                           target_entropy=cfg.resolved_target_entropy(self.act_dim),
                           actor_q_source=cfg.actor_q_source,
                           reliability_override=cfg.reliability_override,
                           critic_loss_sum=cfg.critic_loss_sum, actor_skip=cfg.actor_skip,
                           temperature_loss_scale=cfg.temperature_loss_scale),
            compile=cfg.compile_update, precision=cfg.precision,
        )
        self.helper: MixedExplorationHelper | None = None
        if cfg.mixed_exploration:
            settings = HelperSettings(
                hidden_sizes=cfg.helper_hidden_sizes, lr=cfg.helper_lr, epochs=cfg.helper_epochs,
                buffer_size=cfg.helper_buffer_size, fit_steps=cfg.helper_fit_steps,
                fit_batch_size=cfg.helper_fit_batch_size, fit_lr=cfg.helper_fit_lr, gamma=cfg.gamma)
            helper_runner = EnvRunner(make_env(self.task), helper_env_seed % 2**31, self.scaler)
            self.helper = MixedExplorationHelper(self.obs_spec, self.act_dim, helper_runner, settings, self.device,
                                                 helper_init_seed)
        self.rounds = SIACRounds(cfg, self.learner, self.helper,
                                 torch.Generator(device=self.device).manual_seed(helper_seed))
        # Explicit random streams: acting noise, update noise and sampling, warm-up actions.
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
        """The number of features of flat observations (an error for images)."""
        return self.obs_spec.flat_dim

    @property
    def seed(self) -> int:
        return self.ctx.seed

    def _build_network(self) -> IntegratedNetwork:
        cfg = self.config
        return IntegratedNetwork(
            self.obs_spec, self.act_dim, width=cfg.width, internal_layers=cfg.internal_layers,
            internal=cfg.internal, activation=cfg.activation, combine=cfg.combine, layout=cfg.layout,
            init=cfg.init, log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max,
        )

    @property
    def net(self) -> IntegratedNetwork:
        return self.learner.net

    @property
    def buffer(self) -> ReplayBuffer:
        return self.run.buffer

    @property
    def trainable_params(self) -> int:
        return count_parameters(self.net)

    def run_config(self, total_steps: int | None = None) -> dict[str, Any]:
        """What config.yaml holds: everything needed to rerun this training."""
        return self.ctx.run_config(ALGO, total_steps, self.config.to_dict())

    # -- acting ------------------------------------------------------------------------------------
    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) in the environment's units for one observation (shape ``obs_spec.shape``) or a batch
        (n, ...). Stochastic actions draw their noise from this agent's acting stream."""
        spec = self.obs_spec
        obs = np.asarray(obs, dtype=spec.numpy_dtype)
        single = obs.ndim == len(spec.shape)
        if obs.shape[-len(spec.shape):] != spec.shape:
            if spec.is_flat:
                raise ValueError(f"observation has {obs.shape[-1]} features, the agent expects {spec.shape[0]}")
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
    @property
    def env_steps(self) -> int:
        """Environment samplings so far: warm-up included, evaluation excluded."""
        return self.run.state.env_steps

    def session(self, total_steps: int) -> TrainingSession:
        """This agent's training session to ``total_steps``: run directory, schedule, progress, Ctrl-C."""
        return TrainingSession(self, total_steps, PROGRESS_FIELDS)

    def learn(self, total_steps: int) -> SIAC:
        """Train until ``total_steps`` environment samplings (warm-up included) have been taken.

        With a run directory, an existing checkpoint of the same run is resumed first.
        """
        learn_together([self], total_steps)
        return self

    # -- persistence -------------------------------------------------------------------------------
    def summary_extras(self) -> dict[str, Any]:
        extras: dict[str, Any] = {"updates": self.run.state.updates}
        if self.helper is not None:
            extras.update(helper_samples=self.helper.samples, helper_rounds_enabled=self.helper.rounds_enabled,
                          helper_fits=self.helper.fits)
        return extras

    def summary(self) -> dict[str, Any]:
        """What summary.json holds: sample complexity to the target, totals, the commit."""
        return summarise(self)

    def save(self, path: str | Path, include_buffer: bool = False) -> Path:
        """Write the agent (and, for resuming training, the replay buffer) atomically to ``path``."""
        state = {"algo": ALGO, "config": self.config.to_dict(), **self.ctx.state(),
                 **self.run.state_dict(include_buffer)}
        return save_checkpoint(state, path)

    def restore(self, state: dict[str, Any], buffer: bool = True) -> None:
        """Continue from a checkpoint's state (see :meth:`save`)."""
        with restoring():
            self.ctx.restore(state)
            self.run.load_state_dict(state, buffer=buffer)

    @classmethod
    def load(cls, path: str | Path, env: str | TaskSpec | gym.Env | None = None, *, device: str = "cpu",
             run_dir: str | Path | None = None, progress: bool = True) -> SIAC:
        """Re-create an agent from :meth:`save`'s file (its environment unless ``env`` is given)."""
        return load_agent(cls, SIACConfig, path, env, algos=(ALGO,), device=device, run_dir=run_dir,
                          progress=progress)

    def close(self) -> None:
        self.ctx.close()
        if self.helper is not None:
            self.helper.runner.env.close()


def learn_together(agents: list[SIAC], total_steps: int) -> None:
    """Train several seeds of one configuration in one process, their acting and updates batched (each
    seed gets exactly what it would get alone; see :func:`siac.core.offpolicy.train_runs`)."""
    if total_steps < 1:
        raise ConfigError(f"total_steps must be >= 1, got {total_steps}")
    shapes = {(a.obs_spec, a.act_dim, str(a.device)) for a in agents}
    if not agents or len(shapes) != 1 or len({repr(a.config) for a in agents}) != 1:
        raise ValueError("the seeds trained together must share the environment, configuration and device")
    train_runs([a.run for a in agents], total_steps, lambda i: agents[i].session(total_steps))
