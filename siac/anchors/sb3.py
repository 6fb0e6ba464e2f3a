"""Stable-Baselines3's and sb3-contrib's algorithms trained under this project's protocol.

The SB3 model learns with its own loop (``model.learn``); an SB3 callback reports to our
:class:`~siac.core.session.TrainingSession`, so the run directory, the evaluation protocol, the schedule of
evaluations and checkpoints and the sample accounting are the project's:

* Samplings are counted in total over the environments: SB3's ``num_timesteps`` (n_envs per step of the
  DummyVecEnv) is our ``env_steps``.
* Evaluations and checkpoints happen at update boundaries: after the update that follows a collection
  phase, i.e. where the next collection starts (``_on_rollout_start``) or training ends
  (``_on_training_end``). Off-policy SB3 collects ``train_freq`` steps then runs ``gradient_steps``
  updates; PPO and A2C collect a rollout then update. An evaluation is due at the first boundary at or
  after each multiple of ``eval_every`` samplings, and uses our evaluator: the same episodes and initial
  states as every other algorithm, actions ``model.predict(obs, deterministic=True)`` (observations
  normalized by VecNormalize's statistics of that moment where ``normalize`` is on).
* A run never samples past its budget: at ``total_steps`` samplings (rounded up to a whole DummyVecEnv
  step) a collection phase that is not complete is cut short and left untrained, and the run ends with the
  networks of the last complete phase. So an on-policy run of the zoo's PPO on LunarLanderContinuous (16 ×
  1024 samplings per rollout) ends at 200,000 trained on 196,608, where SB3 alone would go on to 212,992 and
  give its last evaluation more samplings than the budget allows every other algorithm. Off-policy runs
  with ``train_freq`` 1 step complete a phase at every step, so they are not changed by this.
* Ctrl-C is noticed at the next boundary, so a checkpoint is always taken between two phases.

A checkpoint (checkpoints/last.pt) holds our context and schedule, SB3's saved model (``model.save``), its
replay buffer and VecNormalize statistics, and the torch and NumPy random states. Resuming is not exact:
the environments' states cannot be saved, so a resumed run starts new episodes (with seeds derived from
the run's seed and step) where the uninterrupted run would have continued the running ones; the
transitions collected so far, the networks, optimizers, temperature and schedules continue unchanged.
"""

from __future__ import annotations

import io
import math
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from siac.core.agent import Agent
from siac.core.checkpoint import load_checkpoint, save_checkpoint
from siac.core.context import AgentContext, seed_streams
from siac.core.envs import TaskSpec, make_env
from siac.core.errors import CheckpointError, ConfigError
from siac.core.loop import CheckedEnv
from siac.core.session import TrainingSession

from .config import ANCHORS, TABLE_IV, TABLE_IV_COMMON, TABLE_IV_SPECIFIC, AnchorSpec, SB3Common
from .extras import require, versions
from .zoo import SCHEDULE_KEYS, SB3Schedule, ZooError, parse_literal, sb3_schedule, zoo_hyperparameters

#: A progress row is logged at the first update boundary at or after every this many samplings.
LOG_EVERY = 1000
PROGRESS_FIELDS = ["env_steps", "updates", "actor_loss", "critic_loss", "ent_coef", "policy_loss", "value_loss",
                   "entropy_loss", "approx_kl", "clip_fraction", "explained_variance", "std", "learning_rate",
                   "train_episode_return", "steps_per_s", "wall_time_s"]
#: progress.csv's column -> SB3's logger keys that fill it (the first present).
_LOGGED = {"updates": ("train/n_updates",), "actor_loss": ("train/actor_loss",),
           "critic_loss": ("train/critic_loss",), "ent_coef": ("train/ent_coef",),
           "policy_loss": ("train/policy_gradient_loss", "train/policy_loss"), "value_loss": ("train/value_loss",),
           "entropy_loss": ("train/entropy_loss",), "approx_kl": ("train/approx_kl",),
           "clip_fraction": ("train/clip_fraction",), "explained_variance": ("train/explained_variance",),
           "std": ("train/std",), "learning_rate": ("train/learning_rate",)}
#: Zoo settings that are not SB3 keyword arguments and that the adapter handles itself.
_ADAPTER_KEYS = {"n_timesteps", "policy", "n_envs", "normalize", "noise_type", "noise_std", "schedule_timesteps"}
#: Zoo settings the adapter does not support (they change the environment or add callbacks).
_UNSUPPORTED = {"env_wrapper", "vec_env_wrapper", "frame_stack", "callback", "replay_buffer_class",
                "replay_buffer_kwargs", "monitor_kwargs"}
#: Names the zoo writes for classes, resolved without evaluating anything.
_ACTIVATIONS = {"ReLU", "Tanh", "ELU", "LeakyReLU", "SiLU", "GELU"}
_OPTIMIZERS = {"Adam", "AdamW", "RMSprop", "SGD"}
#: Config fields that go into policy_kwargs rather than the model's keyword arguments.
_POLICY_FIELDS = {"n_quantiles", "n_critics"}


def anchor_of(config: SB3Common) -> AnchorSpec:
    for anchor in ANCHORS.values():
        if type(config) is anchor.config_class:
            return anchor
    raise ConfigError(f"{type(config).__name__} is not the configuration of an SB3 anchor; give one of "
                      f"{', '.join(a.config_class.__name__ for a in ANCHORS.values())}")


def resolve_hyperparameters(anchor: AnchorSpec, config: SB3Common, task: str) -> dict[str, Any]:
    """The run's hyperparameters in the zoo's form (plain data, what config.yaml records): the preset's
    source (the zoo's entry for ``task``, none, or Table IV) with the fields given in ``config`` replacing
    its values. ``policy_kwargs`` is a dict; schedules stay ``lin_X`` strings."""
    if config.base == "zoo":
        values = zoo_hyperparameters(anchor.zoo_algo, task)
    elif config.base == "sb3-defaults":
        values = {}
    elif anchor.zoo_algo in TABLE_IV_SPECIFIC and config.base in TABLE_IV:
        values = {**TABLE_IV[config.base], **TABLE_IV_COMMON, **TABLE_IV_SPECIFIC[anchor.zoo_algo]}
    else:
        raise ConfigError(f"{anchor.name} has no preset {config.base!r}")
    unsupported = sorted(set(values) & _UNSUPPORTED)
    if unsupported:
        raise ZooError(f"the zoo's {anchor.zoo_algo} settings for {task} use {', '.join(unsupported)}, which the "
                       "SB3 adapter does not support (it trains on the task's own environment)")
    values = {**values, **config.given()}
    policy_kwargs = dict(values.get("policy_kwargs") or {})
    if isinstance(values.get("policy_kwargs"), str):
        policy_kwargs = parse_literal(values["policy_kwargs"], where="--policy-kwargs")
        if not isinstance(policy_kwargs, dict):
            raise ConfigError(f"--policy-kwargs must be a dict(...) expression, got {values['policy_kwargs']!r}")
    if "net_arch" in values:
        policy_kwargs["net_arch"] = list(values.pop("net_arch"))
    if "activation" in values:
        policy_kwargs["activation_fn"] = {"relu": "nn.ReLU", "tanh": "nn.Tanh"}[values.pop("activation")]
    for key in _POLICY_FIELDS & set(values):
        policy_kwargs[key] = values.pop(key)
    values.pop("policy_kwargs", None)
    if policy_kwargs:
        values["policy_kwargs"] = policy_kwargs
    return values


def _class_named(name: Any, module: Any, allowed: set[str], key: str) -> Any:
    tail = str(name).rsplit(".", 1)[-1]
    if tail not in allowed:
        raise ConfigError(f"policy_kwargs {key}={name!r} is not one of {', '.join(sorted(allowed))}")
    return getattr(module, tail)


def _number_or_text(value: Any) -> Any:
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


class SB3Agent(Agent):
    """An SB3 (or sb3-contrib) algorithm on one Box-action task, recorded as the project's algorithms are."""

    def __init__(self, env: str | TaskSpec | gym.Env, config: SB3Common, **options: Any):
        """``options``: the run's keyword arguments, as every agent takes them (:class:`~siac.core.agent.Agent`);
        ``config`` is required, as only it says which anchor to train."""
        super().__init__(env, config, **options)

    def _configure(self, config: SB3Common) -> SB3Common:
        self.anchor = anchor_of(config)  # first: a dict cannot say which anchor it is for
        config = config.validate()
        self.algo = self.anchor.name
        require("stable_baselines3")
        self.sb3_class = getattr(require(self.anchor.module), self.anchor.class_name)
        return config

    def _build(self) -> None:
        self.hyperparameters = resolve_hyperparameters(self.anchor, self.config, self.task.name)
        self.n_envs = int(self.hyperparameters.get("n_envs", 1))
        self.model_seed, self.env_seed = (s % 2**31 for s in seed_streams(self.ctx.seed, 2))
        self.venv = self._make_venv()
        self.schedules: dict[str, SB3Schedule] = {}
        self.model = self._build_model()
        self._boundary_at = -1
        self._next_log_at = 0
        self._session: TrainingSession | None = None

    # -- building -----------------------------------------------------------------------------------
    def _make_venv(self):
        from stable_baselines3.common.monitor import Monitor
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        task = self.task
        # Checked as our own loops check theirs: a NaN, a wrong shape or an exception names its step and episode.
        venv = DummyVecEnv([lambda: Monitor(CheckedEnv(make_env(task))) for _ in range(self.n_envs)])
        normalize = self.hyperparameters.get("normalize", False)
        if normalize:
            kwargs = dict(normalize) if isinstance(normalize, dict) else {}
            if "gamma" in self.hyperparameters:  # as the zoo does: returns normalized with the run's discount
                kwargs.setdefault("gamma", self.hyperparameters["gamma"])
            venv = VecNormalize(venv, **kwargs)
        return venv

    def _schedule_horizon(self) -> int | None:
        hp = self.hyperparameters
        return hp.get("schedule_timesteps", hp.get("n_timesteps"))

    def _model_kwargs(self) -> dict[str, Any]:
        """SB3's keyword arguments built from the plain hyperparameters."""
        from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

        hp = self.hyperparameters
        kwargs = {k: v for k, v in hp.items() if k not in _ADAPTER_KEYS}
        act_dim = self.ctx.act_dim
        self.schedules = {}
        for key in SCHEDULE_KEYS:
            if key in kwargs:
                # The run's budget is not known yet: learn() sets total_timesteps before SB3 calls it.
                value = sb3_schedule(kwargs[key], self._schedule_horizon(), 1)
                if isinstance(value, SB3Schedule):
                    self.schedules[key] = value
                kwargs[key] = value
        noise = hp.get("noise_type")
        if noise in ("normal", "ornstein-uhlenbeck"):
            sigma = float(hp.get("noise_std", 0.1)) * np.ones(act_dim)
            cls = NormalActionNoise if noise == "normal" else OrnsteinUhlenbeckActionNoise
            kwargs["action_noise"] = cls(mean=np.zeros(act_dim), sigma=sigma)
        elif noise not in (None, "none"):
            raise ConfigError(f"unknown noise_type {noise!r}")
        if "ent_coef" in kwargs:
            kwargs["ent_coef"] = _number_or_text(kwargs["ent_coef"])
        if "target_entropy" in kwargs:
            target = _number_or_text(kwargs["target_entropy"])
            kwargs["target_entropy"] = math.log(act_dim) if target == "log-dim" else target
        if "policy_kwargs" in kwargs:
            policy_kwargs = dict(kwargs["policy_kwargs"])
            if "activation_fn" in policy_kwargs:
                policy_kwargs["activation_fn"] = _class_named(policy_kwargs["activation_fn"], torch.nn,
                                                              _ACTIVATIONS, "activation_fn")
            if "optimizer_class" in policy_kwargs:
                policy_kwargs["optimizer_class"] = _class_named(policy_kwargs["optimizer_class"], torch.optim,
                                                                _OPTIMIZERS, "optimizer_class")
            kwargs["policy_kwargs"] = policy_kwargs
        return kwargs

    def _build_model(self):
        kwargs = self._model_kwargs()
        policy = self.hyperparameters.get("policy", "MlpPolicy")
        try:
            return self.sb3_class(policy, self.venv, seed=self.model_seed, device=str(self.device), verbose=0,
                                  **kwargs)
        except (TypeError, ValueError, AssertionError) as exc:
            raise ConfigError(f"{self.anchor.class_name} rejects these hyperparameters: {exc}") from exc

    # -- what the session and the CLI read ----------------------------------------------------------
    @property
    def env_steps(self) -> int:
        return int(self.model.num_timesteps)

    @property
    def trainable_params(self) -> int:
        """Parameters of the trained networks (target networks excluded)."""
        return sum(p.numel() for name, p in self.model.policy.named_parameters()
                   if p.requires_grad and "target" not in name)

    def run_config(self, total_steps: int | None = None) -> dict[str, Any]:
        sb3 = {"sb3_class": f"{self.anchor.module}.{self.anchor.class_name}", "preset": self.config.base,
               "hyperparameters": self.hyperparameters, "schedule_timesteps": self._schedule_horizon(),
               "given": self.config.given(), "versions": versions()}
        if self.config.base == "zoo":
            sb3["zoo"] = {"file": f"rl_zoo3/hyperparams/{self.anchor.zoo_algo}.yml", "key": self.task.name}
        return self.ctx.run_config(self.algo, total_steps, sb3)

    def summary_extras(self) -> dict[str, Any]:
        updates = self._logged("updates")
        return {"gradient_steps": None if updates is None else int(updates)}

    # -- acting and evaluation ----------------------------------------------------------------------
    def _vec_normalize(self):
        return self.model.get_vec_normalize_env()

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action(s) in the environment's units for one observation or a batch (raw observations)."""
        batch, single = self.ctx.observations(obs)
        normalizer = self._vec_normalize()
        if normalizer is not None:
            batch = normalizer.normalize_obs(batch)
        actions = self.model.predict(batch, deterministic=deterministic)[0]
        return actions[0] if single else actions

    # -- training -----------------------------------------------------------------------------------
    def learn(self, total_steps: int) -> SB3Agent:
        """Train for ``total_steps`` samplings (rounded up to a whole DummyVecEnv step); a collection phase
        the budget cuts short is not trained on."""
        from stable_baselines3.common.logger import Logger

        with TrainingSession(self, total_steps, PROGRESS_FIELDS) as session:
            self._session = session
            for schedule in self.schedules.values():
                schedule.total_timesteps = int(total_steps)
            self._boundary_at = self.env_steps
            self._next_log_at = (self.env_steps // LOG_EVERY + 1) * LOG_EVERY
            remaining = total_steps - self.env_steps
            if remaining > 0:
                # SB3's own default logger would make an empty SB3-<time> folder in the temporary directory
                # at every learn(); this one keeps the values we read and writes nowhere.
                self.model.set_logger(Logger(folder=None, output_formats=[]))
                self.model.learn(remaining, callback=_session_callback(self), reset_num_timesteps=self.env_steps == 0,
                                 log_interval=None)
        self._session = None
        return self

    def on_step(self, steps: int) -> None:
        self._session.bar.advance(steps)

    def past_budget(self) -> bool:
        """Whether the samplings have reached the session's budget."""
        return self.env_steps >= self._session.total_steps

    def on_boundary(self) -> None:
        """After an update phase: log, evaluate and checkpoint when due; notice Ctrl-C."""
        steps, session, clock = self.env_steps, self._session, self.ctx.clock
        if steps <= self._boundary_at:
            return
        self._boundary_at = steps
        session.check_interrupt()
        checkpoint_due = self.ctx.run_dir is not None and steps - clock.last_checkpoint_at >= self.ctx.checkpoint_every
        last = steps >= session.total_steps
        if steps >= clock.next_eval_at or steps >= self._next_log_at or checkpoint_due or last:
            self._next_log_at = (steps // LOG_EVERY + 1) * LOG_EVERY
            elapsed, done = session.round_rate()
            recent = [info["r"] for info in list(self.model.ep_info_buffer or [])[-10:]]
            row = {"env_steps": steps, **{k: self._logged(k) for k in _LOGGED},
                   "train_episode_return": float(np.mean(recent)) if recent else None, "steps_per_s": done / elapsed}
            session.end_round(row)

    def _logged(self, column: str) -> float | None:
        values = self.model.logger.name_to_value if self.model.logger is not None else {}
        for key in _LOGGED[column]:
            if key in values:
                return float(values[key])
        return None

    # -- persistence --------------------------------------------------------------------------------
    def _state(self, include_buffer: bool) -> dict[str, Any]:
        model_bytes = _KeptOpen()
        self.model.save(model_bytes)
        buffer = getattr(self.model, "replay_buffer", None)
        normalizer = self._vec_normalize()
        numpy_state = np.random.get_state()
        return {
            "algo": self.algo, "config": self.config.to_dict(), **self.ctx.state(),
            "sb3_model": model_bytes.getvalue(),
            "sb3_replay_buffer": pickle.dumps(buffer) if include_buffer and buffer is not None else None,
            "sb3_vec_normalize": pickle.dumps(normalizer) if normalizer is not None else None,
            "rng": {"torch": torch.get_rng_state(),
                    "numpy": {"keys": torch.from_numpy(numpy_state[1].astype(np.int64)), "pos": int(numpy_state[2]),
                              "has_gauss": int(numpy_state[3]), "cached_gaussian": float(numpy_state[4])}},
        }

    def save(self, path: str | Path, include_buffer: bool = False) -> Path:
        """Write the agent (with the replay buffer, for resuming) atomically to ``path``."""
        return save_checkpoint(self._state(include_buffer), path)

    def restore(self, state: dict[str, Any]) -> None:
        try:
            self.ctx.restore(state)
            if state.get("sb3_vec_normalize") is not None:
                normalizer = pickle.loads(state["sb3_vec_normalize"])
                normalizer.set_venv(self._vec_normalize().venv)
                self.venv = normalizer
            self._model_kwargs()  # fresh schedule objects, which replace the saved ones
            custom = dict(self.schedules)
            if "learning_rate" in self.schedules:
                custom["lr_schedule"] = self.schedules["learning_rate"]
            self.model = self.sb3_class.load(io.BytesIO(state["sb3_model"]), env=self.venv, device=str(self.device),
                                             custom_objects=custom, force_reset=True)
            if state.get("sb3_replay_buffer") is not None:
                buffer = pickle.loads(state["sb3_replay_buffer"])
                buffer.device = self.model.device
                self.model.replay_buffer = buffer
            torch.set_rng_state(state["rng"]["torch"])
            numpy = state["rng"]["numpy"]
            np.random.set_state(("MT19937", numpy["keys"].numpy().astype(np.uint32), numpy["pos"], numpy["has_gauss"],
                                 numpy["cached_gaussian"]))
            # New episodes where the saved run had running ones (their states are not in the checkpoint).
            self.venv.seed((self.env_seed + self.env_steps) % 2**31)
        except CheckpointError:
            raise
        except (KeyError, RuntimeError, ValueError, TypeError, pickle.UnpicklingError) as exc:
            raise CheckpointError(f"checkpoint does not fit this agent: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path, env: str | TaskSpec | gym.Env | None = None, *, device: str = "cpu",
             run_dir: str | Path | None = None, progress: bool = True) -> SB3Agent:
        state = load_checkpoint(path)
        anchor = ANCHORS.get(str(state.get("algo")))
        if anchor is None:
            raise CheckpointError(f"{path} holds a {state.get('algo')!r} agent, not an SB3 anchor")
        task, kwargs = AgentContext.constructor_arguments(state, path, check_task=env is None)
        try:
            config = anchor.config_class.from_dict(state["config"])
        except KeyError as exc:
            raise CheckpointError(f"{path} lacks agent fields: {exc}") from exc
        agent = cls(env if env is not None else task, config, device=device,
                    target_return=task.target_return if env is None else None, run_dir=run_dir,
                    progress=progress, **kwargs)
        agent.restore(state)
        return agent

    def close(self) -> None:
        self.venv.close()
        super().close()


class _KeptOpen(io.BytesIO):
    """A BytesIO that SB3's ``save`` may close without losing what it wrote."""

    def close(self) -> None:
        pass


def _session_callback(agent: SB3Agent):
    """An SB3 callback that reports the model's steps and update boundaries to ``agent``'s session."""
    from stable_baselines3.common.callbacks import BaseCallback

    class SessionCallback(BaseCallback):
        def _on_step(self) -> bool:
            agent.on_step(self.training_env.num_envs)
            if agent.past_budget() and not _completes_phase(self.locals):
                _keep_observation(self.model, self.locals)
                return False
            return True

        def _on_rollout_start(self) -> None:
            agent.on_boundary()

        def _on_training_end(self) -> None:
            agent.on_boundary()

    return SessionCallback()


def _keep_observation(model, collecting: dict[str, Any]) -> None:
    """Record the observation of the step a cut phase ends on, as SB3 would after storing it, so that a later
    ``learn`` on the same model acts from where the environments stand."""
    model._last_obs = collecting["new_obs"]
    if "n_rollout_steps" in collecting:
        model._last_episode_starts = collecting["dones"]
    elif model.get_vec_normalize_env() is not None:
        model._last_original_obs = model.get_vec_normalize_env().get_original_obs()


def _completes_phase(collecting: dict[str, Any]) -> bool:
    """Whether the step SB3 has just taken completes its collection phase, after which SB3 updates.

    ``collecting`` is the local state of SB3's ``collect_rollouts`` at the callback: on-policy, ``n_steps``
    steps of ``n_rollout_steps`` are stored before this one; off-policy, ``num_collected_steps`` counts this
    step and ``num_collected_episodes`` does not yet count the episodes it ended (``dones``)."""
    from stable_baselines3.common.utils import should_collect_more_steps

    if "n_rollout_steps" in collecting:
        return collecting["n_steps"] + 1 >= collecting["n_rollout_steps"]
    episodes = collecting["num_collected_episodes"] + int(np.sum(collecting["dones"]))
    return not should_collect_more_steps(collecting["train_freq"], collecting["num_collected_steps"], episodes)


__all__ = ["SB3Agent", "PROGRESS_FIELDS", "LOG_EVERY", "anchor_of", "resolve_hyperparameters"]
