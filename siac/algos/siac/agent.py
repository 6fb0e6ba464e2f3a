"""SIAC wired together: environment loop, replay buffer, learner, evaluation, logging and checkpoints.

Algorithm 1 runs as rounds: T exploration steps (Part I, lines 8-25) then K updates (Part II, lines
27-35). The loop's position (warm-up, exploring, updating; the step or update index inside the round) is
part of the saved state, so a checkpoint can be taken anywhere — at a round boundary on schedule, or
mid-round on Ctrl-C — and a resumed run carries on from exactly that point. The only thing that cannot be
restored is the simulator's internal state: a resumed run starts a fresh episode there (the transition
before the cut was stored as non-terminal, so it bootstraps).

Usage::

    agent = SIAC("LunarLanderContinuous-v3", preset("l5-no-mixed"), seed=100, run_dir="runs/ll")
    agent.learn(300_000)
    action = agent.predict(obs, deterministic=True)
    agent.save("agent.pt"); agent = SIAC.load("agent.pt")
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from siac.core.buffer import ReplayBuffer
from siac.core.checkpoint import decode_numpy_rng_state, encode_numpy_rng_state, load_checkpoint, save_checkpoint
from siac.core.context import AgentContext, seed_streams
from siac.core.distributions import tanh_gaussian_sample
from siac.core.envs import TaskSpec, make_env
from siac.core.errors import CheckpointError, ConfigError, NonFiniteLossError
from siac.core.evaluation import EvalResult
from siac.core.loop import EnvRunner
from siac.core.nn import count_parameters
from siac.core.session import RunClock, TrainingInterrupted, TrainingSession, summarise
from siac.core.types import Batch

from .config import SIACConfig
from .helper import HelperSettings, MixedExplorationHelper, helper_switch
from .learner import SIACLearner, UpdateHyper
from .networks import IntegratedNetwork
from .schedule import growth_schedule

ALGO = "siac"
PROGRESS_FIELDS = [
    "env_steps", "updates", "rounds", "critic_loss", "actor_objective", "reliability", "reliability_mean",
    "loss_average",
    "alpha", "entropy", "q_mean", "batch_size", "iterations", "rho", "round_reward", "exploration_reward",
    "best_exploration_reward", "train_episode_return", "steps_per_s", "updates_per_s", "helper_enabled",
    "siac_samples", "helper_round_samples", "helper_samples", "helper_fit_kl", "helper_policy_loss", "helper_approx_kl",
    "wall_time_s",
]


@dataclass
class LoopState:
    """Where the training loop stands. Plain numbers, saved with every checkpoint."""

    env_steps: int = 0  # environment samplings: warm-up included, evaluation excluded
    updates: int = 0
    rounds: int = 0
    phase: str = "warmup"  # warmup -> (explore -> update)*
    warmup_reward_sum: float = 0.0
    round_step: int = 0
    round_length: int = 0  # T, or fewer in a last round cut by the step budget
    round_reward_sum: float = 0.0
    round_update: int = 0
    iterations: int = 0  # K of this round
    batch_size: int = 0  # N of this round
    rho: float = 1.0
    exploration_reward: float = 0.0  # R, Algorithm 1 line 18
    best_exploration_reward: float = 0.0  # R*
    low_reliability_rounds: int = 0
    round_helper_steps: int = 0  # the helper's samplings in this round
    helper_update_due: bool = False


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
        self.obs_dim, self.act_dim, self.scaler = ctx.obs_dim, ctx.act_dim, ctx.scaler
        (init_seed, act_seed, update_seed, warmup_seed, env_seed, helper_init_seed, helper_seed,
         helper_env_seed) = seed_streams(ctx.seed, 8)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(init_seed)
            net = self._build_network().to(self.device)
        self.learner = SIACLearner(
            net, lr=cfg.lr, shared_lr_scale=cfg.shared_lr_scale, initial_alpha=cfg.initial_alpha,
            hp=UpdateHyper(gamma=cfg.gamma, tau=cfg.tau, polyak=cfg.polyak,
                           target_entropy=cfg.resolved_target_entropy(self.act_dim),
                           actor_q_source=cfg.actor_q_source,
                           reliability_override=cfg.reliability_override),
            compile=cfg.compile_update, precision=cfg.precision,
        )
        # phi* of Algorithm 1: the parameters that produced the best exploration reward so far.
        self.best_params = {k: v.clone() for k, v in net.state_dict().items()}
        self.buffer = ReplayBuffer(cfg.buffer_size, self.obs_dim, self.act_dim, self.device)
        self.runner = EnvRunner(self.env, env_seed % 2**31, self.scaler)
        # Explicit random streams: acting noise, update noise and sampling, warm-up actions.
        self.act_generator = torch.Generator(device=self.device).manual_seed(act_seed)
        self.update_generator = torch.Generator(device=self.device).manual_seed(update_seed)
        self.warmup_rng = np.random.default_rng(warmup_seed)
        self.loop = LoopState()
        self.helper: MixedExplorationHelper | None = None
        if cfg.mixed_exploration:
            settings = HelperSettings(
                hidden_sizes=cfg.helper_hidden_sizes, lr=cfg.helper_lr, epochs=cfg.helper_epochs,
                buffer_size=cfg.helper_buffer_size, fit_steps=cfg.helper_fit_steps,
                fit_batch_size=cfg.helper_fit_batch_size, fit_lr=cfg.helper_fit_lr, gamma=cfg.gamma)
            helper_runner = EnvRunner(make_env(self.task), helper_env_seed % 2**31, self.scaler)
            self.helper = MixedExplorationHelper(self.obs_dim, self.act_dim, helper_runner, settings, self.device,
                                                 helper_init_seed)
        self.helper_generator = torch.Generator(device=self.device).manual_seed(helper_seed)
        self.last_terms: dict[str, float] = {}

    @property
    def seed(self) -> int:
        return self.ctx.seed

    # -- construction helpers ----------------------------------------------------------------------
    def _build_network(self) -> IntegratedNetwork:
        cfg = self.config
        return IntegratedNetwork(
            self.obs_dim, self.act_dim, width=cfg.width, internal_layers=cfg.internal_layers,
            internal=cfg.internal, activation=cfg.activation, combine=cfg.combine, layout=cfg.layout,
            init=cfg.init, log_std_min=cfg.log_std_min, log_std_max=cfg.log_std_max,
        )

    @property
    def net(self) -> IntegratedNetwork:
        return self.learner.net

    @property
    def trainable_params(self) -> int:
        return count_parameters(self.net)

    def run_config(self, total_steps: int | None = None) -> dict[str, Any]:
        """What config.yaml holds: everything needed to rerun this training."""
        return self.ctx.run_config(ALGO, total_steps, self.config.to_dict())

    # -- acting ------------------------------------------------------------------------------------
    @torch.no_grad()
    def _policy_action(self, obs: np.ndarray, deterministic: bool) -> np.ndarray:
        """Actions in the policy's [-1, 1] range for a batch of observations."""
        obs_t = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        mean, log_std = self.net.policy(obs_t)
        if deterministic:
            return torch.tanh(mean).cpu().numpy()
        noise = torch.randn(mean.shape, generator=self.act_generator, device=self.device)
        action, _ = tanh_gaussian_sample(mean, log_std, noise)
        return action.cpu().numpy()

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) in the environment's units for one observation (obs_dim,) or a batch (n, obs_dim)."""
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"observation has {obs.shape[-1]} features, the agent expects {self.obs_dim}")
        action = self._policy_action(obs[None] if single else obs, deterministic)
        env_action = self.scaler.to_env(action)
        return env_action[0] if single else env_action

    def evaluate(self, n_episodes: int | None = None) -> EvalResult:
        """The evaluation protocol: n episodes with deterministic actions on separate env instances."""
        return self.ctx.evaluate(lambda o: self.predict(o, deterministic=True), n_episodes)

    # -- training ----------------------------------------------------------------------------------
    @property
    def env_steps(self) -> int:
        """Environment samplings so far: warm-up included, evaluation excluded."""
        return self.loop.env_steps

    def learn(self, total_steps: int) -> SIAC:
        """Train until ``total_steps`` environment samplings (warm-up included) have been taken.

        With a run directory, an existing checkpoint of the same run is resumed first.
        """
        if total_steps < 1:
            raise ConfigError(f"total_steps must be >= 1, got {total_steps}")
        with TrainingSession(self, total_steps, PROGRESS_FIELDS) as session:
            self._session = session
            while self.loop.env_steps < total_steps or self.loop.phase == "update":
                if self.loop.phase == "warmup":
                    self._warmup(total_steps)
                elif self.loop.phase == "explore":
                    self._explore(total_steps)
                else:
                    self._update_phase()
        return self

    def _store(self, transition) -> None:
        self.buffer.add(transition.obs, transition.action, transition.reward * self.config.reward_scale,
                        transition.next_obs, transition.terminated)
        self.loop.env_steps += 1
        self._session.advance(1)

    def _warmup(self, total_steps: int) -> None:
        """Appendix A / Algorithm 1 line 4: uniform random actions fill the buffer and initialise R, R*."""
        cfg, loop = self.config, self.loop
        while loop.env_steps < min(cfg.warmup_steps, total_steps):
            action = self.warmup_rng.uniform(-1.0, 1.0, size=self.act_dim).astype(np.float32)
            transition = self.runner.step(action)
            loop.warmup_reward_sum += transition.reward
            self._store(transition)
        if loop.env_steps >= cfg.warmup_steps:
            loop.exploration_reward = loop.best_exploration_reward = loop.warmup_reward_sum / cfg.warmup_steps
            loop.phase = "explore"

    def _explore(self, total_steps: int) -> None:
        """Part I (lines 8-17): T steps of the stochastic policy — and, while it is enabled, T steps of the
        helper beside it — then R, the helper switch, R* and phi* (lines 18-25)."""
        self._begin_round(total_steps)
        while self.loop.round_step < self.loop.round_length:
            action = self._policy_action(self.runner.current_obs()[None], deterministic=False)[0]
            self._explore_step(action, total_steps)
        self._end_exploration()

    def _begin_round(self, total_steps: int) -> None:
        """Line 8, at a round's first step (a no-op when resuming mid-round): T, and the helper's line 10."""
        cfg, loop, helper = self.config, self.loop, self.helper
        if loop.round_step != 0:
            return
        helping = helper is not None and helper.enabled
        budget = total_steps - loop.env_steps
        loop.round_length = min(cfg.round_steps, (budget + 1) // 2 if helping else budget)
        loop.round_reward_sum = 0.0
        loop.round_helper_steps = 0
        if cfg.reset_each_round:
            self.runner.reset()
        if helping:
            # Line 10: empty D_on; the helper starts from SIAC's initial state s_1 (the same reset seed).
            self.runner.current_obs()
            helper.start_round(self.runner.episode_reset_seed)
            helper.rounds_enabled += 1

    def _explore_step(self, action: np.ndarray, total_steps: int) -> None:
        """Lines 11-17 for one step: SIAC's action (drawn by the caller from this agent's acting stream) in the
        environment, and the helper's step beside it while the helper is enabled."""
        loop, helper = self.loop, self.helper
        if not np.all(np.isfinite(action)):
            raise NonFiniteLossError(f"the policy produced a non-finite action at env step {loop.env_steps}")
        transition = self.runner.step(action)
        loop.round_reward_sum += transition.reward
        loop.round_step += 1
        self._store(transition)
        if helper is not None and helper.enabled and loop.env_steps < total_steps:
            # Lines 15-17: the helper's transition goes into the shared buffer and into D_on.
            self._store(helper.step(self.helper_generator))
            loop.round_helper_steps += 1

    def _end_exploration(self) -> None:
        """Lines 18-25 after the round's T steps, then line 27's schedule for Part II."""
        cfg, loop, helper = self.config, self.loop, self.helper
        helping = helper is not None and helper.enabled
        # Line 18: R <- kappa * (mean per-step reward of SIAC's own steps) + (1 - kappa) * R.
        round_mean = loop.round_reward_sum / max(loop.round_length, 1)
        loop.exploration_reward = cfg.kappa * round_mean + (1.0 - cfg.kappa) * loop.exploration_reward
        decision = helper_switch(helping, loop.exploration_reward, loop.best_exploration_reward)
        if decision.update_best:
            # Lines 23-25 (else-branch): R* <- R, phi* <- phi, the parameters that produced this round.
            loop.best_exploration_reward = loop.exploration_reward
            self.best_params = {k: v.clone() for k, v in self.net.state_dict().items()}
        loop.helper_update_due = False
        if helper is not None:
            if decision.fit:  # line 21, on the disabled -> enabled switch only
                helper.fit(self.net, self.best_params, self.learner.alpha, self.buffer, self.helper_generator)
            if not decision.enable:
                helper.on_policy_buffer.clear()
            # Line 37: the helper learns in Part II of a round it explored in and stays enabled for.
            loop.helper_update_due = helping and decision.enable
            helper.enabled = decision.enable
        # Line 27: rho, K and N from the buffer fill, once per round.
        loop.rho, loop.iterations, loop.batch_size = growth_schedule(
            len(self.buffer), self.buffer.capacity, cfg.iterations, cfg.batch_size, cfg.batch_growth)
        loop.round_update = 0
        loop.phase = "update"
        self._round_sums: dict[str, torch.Tensor] = {}

    def _update_phase(self) -> None:
        """Part II (lines 28-35): K updates on minibatches of N."""
        while self.loop.round_update < self.loop.iterations:
            batch, noise_next, noise_pi = self._update_inputs()
            self._record_update(self.learner.update(batch, noise_next, noise_pi))
            self._session.check_interrupt()
        self._finish_update_phase()

    def _update_inputs(self) -> tuple[Batch, torch.Tensor, torch.Tensor]:
        """Line 29: a minibatch of N from the replay buffer and the update's noise, from this seed's stream."""
        n, a = self.loop.batch_size, self.act_dim
        batch = self.buffer.sample(n, self.update_generator)
        noise = torch.randn((2, n, a), generator=self.update_generator, device=self.device)
        return batch, noise[0], noise[1]

    def _record_update(self, terms: dict[str, torch.Tensor]) -> None:
        sums = getattr(self, "_round_sums", None)
        if sums is None:
            sums = self._round_sums = {}
        for key in ("critic", "actor", "reliability", "loss_average", "q"):
            value = terms[key].detach().mean()
            sums[key] = sums[key] + value if key in sums else value
        sums["entropy"] = sums.get("entropy", 0.0) - terms["log_prob"].mean()
        self.loop.round_update += 1
        self.loop.updates += 1

    def _finish_update_phase(self) -> None:
        loop = self.loop
        self._helper_terms: dict[str, float] = {}
        if self.helper is not None and loop.helper_update_due:
            # Lines 37-38, once per round after SIAC's K iterations: PPO epochs over D_on.
            self._helper_terms = self.helper.update(self.helper_generator, loop.batch_size)
            loop.helper_update_due = False
        self._end_round()

    def _end_round(self) -> None:
        loop, cfg, session = self.loop, self.config, self._session
        count = max(loop.round_update, 1)
        means = {k: float(v) / count for k, v in self._round_sums.items()} if loop.round_update else {}
        self._round_sums = {}
        loop.rounds += 1
        loop.phase, loop.round_step, loop.round_update = "explore", 0, 0
        if any(not math.isfinite(v) for v in means.values()):
            raise NonFiniteLossError(
                f"a loss became non-finite in round {loop.rounds} (env step {loop.env_steps}, update "
                f"{loop.updates}): round means {means}; lambda={self.learner.reliability:.3g}, "
                f"alpha={self.learner.alpha:.3g}. The last good checkpoint is kept."
            )
        reliability = self.learner.reliability
        low = reliability < cfg.lambda_warn_threshold
        loop.low_reliability_rounds = loop.low_reliability_rounds + 1 if low else 0
        if loop.low_reliability_rounds == cfg.lambda_warn_rounds:
            session.write(
                f"warning: the critic reliability lambda has stayed below {cfg.lambda_warn_threshold} for "
                f"{cfg.lambda_warn_rounds} rounds (L-bar = {float(self.learner.state.loss_average):.3g}), so "
                "the actor is barely being trained. The smooth-L1 critic loss scales with the rewards: try a "
                "smaller --reward-scale (see docs/usage.md, 'When lambda stays near 0')."
            )
        elapsed, steps = session.round_rate()
        recent = list(self.runner.recent_returns)[-10:]
        self.last_terms = means
        row = {
            "env_steps": loop.env_steps, "updates": loop.updates, "rounds": loop.rounds,
            "critic_loss": means.get("critic"), "actor_objective": means.get("actor"),
            "reliability": reliability, "reliability_mean": means.get("reliability"),
            "loss_average": float(self.learner.state.loss_average),
            "alpha": self.learner.alpha, "entropy": means.get("entropy"), "q_mean": means.get("q"),
            "batch_size": loop.batch_size, "iterations": loop.iterations, "rho": loop.rho,
            "round_reward": loop.round_reward_sum / max(loop.round_length, 1),
            "exploration_reward": loop.exploration_reward,
            "best_exploration_reward": loop.best_exploration_reward,
            "train_episode_return": float(np.mean(recent)) if recent else None,
            "steps_per_s": steps / elapsed, "updates_per_s": loop.iterations / elapsed,
        }
        helper = self.helper
        if helper is not None:
            helper_terms = getattr(self, "_helper_terms", {})
            row.update({"helper_enabled": int(helper.enabled), "siac_samples": loop.env_steps - helper.samples,
                        "helper_round_samples": loop.round_helper_steps,
                        "helper_samples": helper.samples, "helper_fit_kl": helper.last_fit.get("fit_kl"),
                        "helper_policy_loss": helper_terms.get("policy"),
                        "helper_approx_kl": helper_terms.get("approx_kl")})
        shown = {"lam": f"{reliability:.3f}", "alpha": f"{self.learner.alpha:.3f}"}
        if helper is not None:
            shown["helper"] = "on" if helper.enabled else "off"
        session.end_round(row, **shown)

    # -- persistence -------------------------------------------------------------------------------
    def summary_extras(self) -> dict[str, Any]:
        extras: dict[str, Any] = {"updates": self.loop.updates}
        if self.helper is not None:
            extras.update(helper_samples=self.helper.samples, helper_rounds_enabled=self.helper.rounds_enabled,
                          helper_fits=self.helper.fits)
        return extras

    def summary(self) -> dict[str, Any]:
        """What summary.json holds: sample complexity to the target, totals, the commit."""
        return summarise(self)

    def _state(self, include_buffer: bool) -> dict[str, Any]:
        state = {
            "algo": ALGO,
            "config": self.config.to_dict(),
            **self.ctx.state(),
            "learner": self.learner.state_dict(),
            "best_params": self.best_params,
            "loop": dataclasses.asdict(self.loop),
            "runner": self.runner.state_dict(),
            "helper": None if self.helper is None else self.helper.state_dict(),
            "rng": {
                "act": self.act_generator.get_state(), "update": self.update_generator.get_state(),
                "helper": self.helper_generator.get_state(),
                "warmup": encode_numpy_rng_state(self.warmup_rng.bit_generator.state),
            },
        }
        if include_buffer:
            state["buffer"] = self.buffer.state_dict()
        return state

    def save(self, path: str | Path, include_buffer: bool = False) -> Path:
        """Write the agent (and, for resuming training, the replay buffer) atomically to ``path``."""
        return save_checkpoint(self._state(include_buffer), path)

    def restore(self, state: dict[str, Any], buffer: bool = True) -> None:
        """Continue from a checkpoint's state (see :meth:`save`)."""
        try:
            loop = dict(state["loop"])
            clock_fields = {f.name for f in dataclasses.fields(RunClock)}
            if "clock" not in state:  # checkpoints of version 0.1.0 kept the schedule inside the loop state
                state = {**state, "clock": {k: loop[k] for k in clock_fields if k in loop}}
            self.ctx.restore(state)
            self.learner.load_state_dict(state["learner"])
            self.best_params = {k: v.to(self.device) for k, v in state["best_params"].items()}
            self.loop = LoopState(**{k: v for k, v in loop.items() if k not in clock_fields})
            self.runner.load_state_dict(state["runner"])
            if self.helper is not None and state.get("helper") is not None:
                self.helper.load_state_dict(state["helper"])
            if "helper" in state["rng"]:
                self.helper_generator.set_state(state["rng"]["helper"])
            self.act_generator.set_state(state["rng"]["act"])
            self.update_generator.set_state(state["rng"]["update"])
            self.warmup_rng.bit_generator.state = decode_numpy_rng_state(state["rng"]["warmup"])
            if buffer and "buffer" in state:
                self.buffer.load_state_dict(state["buffer"])
            if self.loop.phase == "update":
                # Mid-round: the round's loss sums restart; the counters and schedule carry on.
                self._round_sums = {}
        except CheckpointError:
            raise
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CheckpointError(f"checkpoint does not fit this agent: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path, env: str | TaskSpec | gym.Env | None = None, *, device: str = "cpu",
             run_dir: str | Path | None = None, progress: bool = True) -> SIAC:
        """Re-create an agent from :meth:`save`'s file (its environment unless ``env`` is given)."""
        state = load_checkpoint(path, algo=ALGO)
        task, kwargs = AgentContext.constructor_arguments(state, path)
        try:
            config = SIACConfig.from_dict(state["config"])
        except KeyError as exc:
            raise CheckpointError(f"{path} lacks agent fields: {exc}") from exc
        agent = cls(env if env is not None else task, config, device=device,
                    target_return=task.target_return if env is None else None, run_dir=run_dir,
                    progress=progress, **kwargs)
        agent.restore(state)
        return agent

    def close(self) -> None:
        self.ctx.close()
        if self.helper is not None:
            self.helper.runner.env.close()


__all__ = ["SIAC", "TrainingInterrupted", "LoopState"]
