"""What SAC and TD3 share: their networks, the configuration fields of the loop, functional parameter
handling (so that an update is a function of explicit tensors and several seeds can be stacked), and the
agent that wires a learner into the shared off-policy loop (:mod:`siac.core.offpolicy`).

The networks mirror Stable-Baselines3's layout (an MLP trunk with separate mean and log-std layers for
SAC's actor, an MLP ending in tanh for TD3's, two independent Q MLPs on the concatenation of observation
and action), so that parameters can be copied one to one between the two implementations.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import torch
import tyro
from torch import nn
from torch.func import functional_call

from siac.anchors.zoo import LinearSchedule
from siac.core.configs import check_field_types, config_from_dict, config_to_dict, raise_first_failure
from siac.core.context import seed_streams
from siac.core.errors import ConfigError
from siac.core.memory import MIN_TRANSITION_BYTES, check_fits, check_network_fits
from siac.core.nn import count_parameters, mlp
from siac.core.offpolicy import OffPolicyRun, RoundHooks
from siac.core.offpolicy_agent import OffPolicyAgent, offpolicy_run
from siac.core.optim import AdamState, adam_step_
from siac.core.types import Batch

Params = dict[str, torch.Tensor]


# -- networks --------------------------------------------------------------------------------------------
class SquashedGaussianActor(nn.Module):
    """SAC's policy: an MLP trunk, then (mean, log std) of a Gaussian whose sample is squashed by tanh."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: Literal["relu", "tanh"],
                 log_std_min: float = -20.0, log_std_max: float = 2.0):
        super().__init__()
        self.latent = mlp([obs_dim, *hidden], activation, activate_last=True)
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        latent = self.latent(obs)
        return self.mean(latent), self.log_std(latent).clamp(self.log_std_min, self.log_std_max)


class DeterministicActor(nn.Module):
    """TD3's policy: an MLP whose output is squashed into [-1, 1] by tanh."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: Literal["relu", "tanh"]):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim], activation)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class TwinQ(nn.Module):
    """Two independent Q networks on [s, a] (the clipped double-Q trick of Fujimoto et al. 2018).

    For image observations the critics own the state encoder (the CNN of Appendix B), one for both, and read
    its features in place of s; the actor reads the same features, detached (:func:`encoded`).
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], activation: Literal["relu", "tanh"],
                 encoder: nn.Module | None = None):
        """``obs_dim``: the width of s, the observations' or the encoder's features; ``encoder``: the state
        encoder for images, None for flat observations."""
        super().__init__()
        self.encoder = encoder if encoder is not None else nn.Identity()
        self.q1 = mlp([obs_dim + act_dim, *hidden, 1], activation)
        self.q2 = mlp([obs_dim + act_dim, *hidden, 1], activation)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, first_only: bool = False,
                features: bool = False) -> tuple[torch.Tensor, torch.Tensor] | torch.Tensor:
        """(Q1, Q2), each of shape (batch,); only Q1 with ``first_only`` (TD3's actor loss). With ``features``
        ``obs`` already holds the encoder's features."""
        x = torch.cat([obs if features else self.encoder(obs), action], dim=-1)
        q1 = self.q1(x).squeeze(-1)
        return q1 if first_only else (q1, self.q2(x).squeeze(-1))


def forward_with_params(module: nn.Module, params: Params, *args, **kwargs):
    """``module(*args)`` computed with ``params`` in place of its own parameters (no tied weights here)."""
    return functional_call(module, params, args, kwargs, tie_weights=False)


def encoded(critic: TwinQ, critic_params: Params, obs: torch.Tensor) -> torch.Tensor:
    """The critics' state encoder on ``obs`` with ``critic_params``, detached: what the actor reads. The
    critics' loss alone trains a shared encoder (as SAC-AE and Stable-Baselines3's shared feature extractors
    do); flat observations pass unchanged."""
    if isinstance(critic.encoder, nn.Identity):
        return obs
    params = {name.removeprefix("encoder."): p for name, p in critic_params.items() if name.startswith("encoder.")}
    return functional_call(critic.encoder, params, (obs,), tie_weights=False).detach()


def detached_params(module: nn.Module) -> Params:
    """Views of the module's parameters that share its storage: in-place steps are seen by the module."""
    return {name: p.detach() for name, p in module.named_parameters()}


def frozen_copy(module: nn.Module) -> nn.Module:
    """A target network: a copy that no gradient reaches."""
    return copy.deepcopy(module).requires_grad_(False)


# -- functional steps --------------------------------------------------------------------------------------
def adam_on(params: list[Params | torch.Tensor], grads: list[Params | torch.Tensor], state: AdamState) -> None:
    """One Adam step on parameter dictionaries and bare tensors (in the order given), in place."""
    flat_p: list[torch.Tensor] = []
    flat_g: list[torch.Tensor] = []
    for p, g in zip(params, grads, strict=True):
        if isinstance(p, dict):
            flat_p += list(p.values())
            flat_g += [g[name] for name in p]
        else:
            flat_p.append(p)
            flat_g.append(g)
    adam_step_(flat_p, flat_g, state)


def polyak_(target: Params, source: Params, tau: float) -> None:
    """Target networks: theta' <- tau * theta + (1 - tau) * theta', in place."""
    names = list(target)
    torch._foreach_lerp_([target[n] for n in names], [source[n] for n in names], tau)


def compile_gradients(fn: Callable, *, many: bool, in_dims: tuple, compile: bool, device_type: str) -> Callable:
    """A gradient computation, vectorised over seeds (``in_dims`` for ``torch.func.vmap``) and/or compiled
    (on CUDA in ``reduce-overhead`` mode, a CUDA graph). The optimizer step stays eager, as in SIAC."""
    if many:
        fn = torch.func.vmap(fn, in_dims=in_dims, randomness="error")
    if compile:
        fn = torch.compile(fn, mode="reduce-overhead" if device_type == "cuda" else None)
    return fn


# -- seeds stacked into one state --------------------------------------------------------------------------
def _stack(values: list[Any]) -> Any:
    first = values[0]
    if isinstance(first, torch.Tensor):
        return torch.stack(values)
    if isinstance(first, dict):
        return {k: torch.stack([v[k] for v in values]) for k in first}
    if isinstance(first, AdamState):
        steps = {v.step for v in values}
        if len(steps) != 1:
            raise ValueError(f"seeds with different optimizer step counts {sorted(steps)} cannot share an update")
        rates = {tuple(v.lrs) for v in values}
        if len(rates) != 1:  # one step of the group uses the first member's rates for all
            raise ValueError(f"seeds with different learning rates {sorted(rates)} cannot share an update")
        return AdamState(exp_avg=[torch.stack(t) for t in zip(*(v.exp_avg for v in values), strict=True)],
                         exp_avg_sq=[torch.stack(t) for t in zip(*(v.exp_avg_sq for v in values), strict=True)],
                         step=first.step, betas=first.betas, eps=first.eps, lrs=list(first.lrs))
    raise TypeError(f"cannot stack {type(first).__name__}")


def stack_states(states: list[Any]) -> Any:
    """One learner state (a dataclass of tensors, parameter dictionaries and Adam states) whose every tensor
    has a leading seed dimension."""
    kind = type(states[0])
    return kind(**{f.name: _stack([getattr(s, f.name) for s in states]) for f in dataclasses.fields(kind)})


def unstack_into(stacked: Any, states: list[Any]) -> None:
    """Copy seed i of ``stacked`` back into ``states[i]``, in place (modules sharing storage see it)."""
    with torch.no_grad():
        for i, state in enumerate(states):
            for f in dataclasses.fields(state):
                own, many = getattr(state, f.name), getattr(stacked, f.name)
                if isinstance(own, torch.Tensor):
                    own.copy_(many[i])
                elif isinstance(own, dict):
                    for k, v in own.items():
                        v.copy_(many[k][i])
                else:
                    for mine, theirs in zip(own.exp_avg + own.exp_avg_sq, many.exp_avg + many.exp_avg_sq,
                                            strict=True):
                        mine.copy_(theirs[i])
                    own.step = many.step


def adam_from_state_dict(saved: dict, like: AdamState, device: torch.device) -> AdamState:
    optimizer = AdamState.from_state_dict(saved)
    if len(optimizer.exp_avg) != len(like.exp_avg):
        raise ValueError("optimizer state does not match the network")
    optimizer.exp_avg = [t.to(device) for t in optimizer.exp_avg]
    optimizer.exp_avg_sq = [t.to(device) for t in optimizer.exp_avg_sq]
    return optimizer


# -- configuration ---------------------------------------------------------------------------------------
@dataclass
class BaselineConfig:
    """The fields SAC and TD3 share: networks, optimizer, replay and the loop's rounds."""

    hidden_sizes: tuple[int, ...] = field(default=(256, 256))
    """Widths of the actor's and each critic's hidden layers (Table IV: (a) 256+256+256, (b) 256+256)."""
    activation: Literal["relu", "tanh"] = "relu"
    """Hidden activation (the paper's baselines use ReLU)."""
    lr: float = 2e-4
    """Adam learning rate of the actor, the critics (and SAC's temperature) (Table IV: (a) 1e-4, (b) 2e-4)."""
    lr_decay_steps: int | None = None
    """With a value, lr decays linearly to 0 at this many environment samplings and stays 0 after (the zoo's
    lin_X over its n_timesteps, whatever --total-steps is), set before each round's updates; None: constant."""
    buffer_size: int = 2**17
    """Replay capacity (Table IV: (a) 2^20, (b) 2^17)."""
    batch_size: int = 128
    """Minibatch size N of every update (Table IV: 128)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target networks, theta' <- tau theta + (1 - tau) theta'."""
    warmup_steps: int = 1024
    """Uniformly random steps that fill the replay buffer before training (Appendix A: 1,024)."""
    round_steps: int = 1024
    """Exploration steps T per round (Table IV's "exploration step"; 1 for the usual one update per step)."""
    iterations: int = 1024
    """Updates K after each round's T steps (docs/paper-fidelity.md on how Table IV is read)."""
    reward_scale: float = 1.0
    """Multiply rewards by this before storing them."""
    reset_each_round: bool = False
    """Reset the environment at the start of every round instead of continuing the running episode across
    rounds (then a resume from a checkpoint at a round's end continues exactly as the run would have)."""
    log_every: int = 1000
    """A progress row at the end of the first round at least this many samplings after the last row (every
    round when rounds are this long; the zoo presets' rounds are a single sampling)."""
    compile_update: bool = False
    """Compile the update's gradient computations with torch.compile (on CUDA as CUDA graphs). Same update
    to float32 rounding; the first updates pay the compilation time."""
    zoo_source: tyro.conf.Suppress[str | None] = None
    """Where a zoo preset's values came from: rl_zoo3's version, file and entry (set by the preset)."""

    def check(self, specific: Callable[[], list[tuple[bool, str]]]) -> None:
        """Raise :class:`ConfigError` for the first nonsensical value: a field not of its type (a float not
        finite), then a shared field out of range, then one of the ``specific`` checks of the algorithm
        (built only once the types are known to be right), then a buffer or network too large for the
        machine's memory."""
        check_field_types(self)
        raise_first_failure(self._base_checks() + specific())
        check_fits("buffer_size", self.buffer_size, MIN_TRANSITION_BYTES)
        check_network_fits("hidden_sizes", self.hidden_sizes)

    def _base_checks(self) -> list[tuple[bool, str]]:
        return [
            (len(self.hidden_sizes) >= 1 and all(h >= 1 for h in self.hidden_sizes),
             f"hidden_sizes must be positive widths, got {self.hidden_sizes}"),
            (self.lr > 0.0, f"lr must be positive, got {self.lr}"),
            (self.lr_decay_steps is None or self.lr_decay_steps >= 1,
             f"lr_decay_steps must be >= 1 (or None), got {self.lr_decay_steps}"),
            (self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}"),
            (self.buffer_size >= self.batch_size,
             f"buffer_size ({self.buffer_size}) must hold at least one batch ({self.batch_size})"),
            (0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma}"),
            (0.0 < self.tau <= 1.0, f"tau must be in (0, 1], got {self.tau}"),
            (self.warmup_steps >= 1, f"warmup_steps must be >= 1, got {self.warmup_steps}"),
            (self.round_steps >= 1, f"round_steps must be >= 1, got {self.round_steps}"),
            (self.iterations >= 0, f"iterations must be >= 0, got {self.iterations}"),
            (self.reward_scale > 0.0, f"reward_scale must be positive, got {self.reward_scale}"),
            (self.log_every >= 1, f"log_every must be >= 1, got {self.log_every}"),
        ]

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, values: dict):
        return config_from_dict(cls, values, cls.__name__.removesuffix("Config"))


    def learning_rate_at(self, env_steps: int) -> float:
        """The learning rate of the updates that follow ``env_steps`` samplings: lr, or with lr_decay_steps
        lr * max(0, 1 - env_steps / lr_decay_steps) (SB3's progress_remaining times the zoo's initial value)."""
        if self.lr_decay_steps is None:
            return self.lr
        return LinearSchedule(self.lr, self.lr_decay_steps).at(env_steps)


def make_preset(config_class: type, presets: dict[str, dict], name: str, algo: str, **overrides):
    """A named preset's configuration with field overrides (not validated): one of ``presets``, or a zoo
    preset of ``algo`` (:mod:`.zoo_presets`, read from the installed rl_zoo3 on the first request, on top
    of the ``sb3-defaults`` preset)."""
    from .zoo_presets import ZOO_PRESETS, zoo_preset_values

    if name in ZOO_PRESETS[algo]:
        return config_class(**{**zoo_preset_values(algo, name, presets["sb3-defaults"]), **overrides})
    if name not in presets:
        raise ConfigError(f"unknown preset {name!r}; choose one of: {', '.join([*presets, *ZOO_PRESETS[algo]])}")
    return config_class(**{**presets[name], **overrides})


def set_learning_rate(optimizers: list[AdamState], lr: float) -> None:
    """Every parameter of these optimizers steps with ``lr`` from now on."""
    for optimizer in optimizers:
        optimizer.lrs = [lr] * len(optimizer.lrs)


# -- the rounds' progress columns --------------------------------------------------------------------------
PROGRESS_FIELDS = [
    "env_steps", "updates", "rounds", "critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy", "q_mean",
    "actor_update_share", "learning_rate", "batch_size", "iterations", "train_episode_return", "steps_per_s",
    "updates_per_s",
    "wall_time_s",
]


class BaselineRounds(RoundHooks):
    """Constant K and N; the learning rate of each round's updates; the progress row from the learner's
    averaged metrics.

    The learning rate follows :meth:`BaselineConfig.learning_rate_at` of the environment samplings at the end
    of the round's exploration, as Stable-Baselines3 sets it once per ``train()`` call from its
    num_timesteps at that moment, for every optimizer (actor, critics and SAC's temperature). It is a
    function of env_steps, so a resumed run continues the schedule (a checkpoint inside an update phase
    holds the rate the phase began with).
    """

    def __init__(self, learner, config: BaselineConfig):
        self.learner, self.config = learner, config

    def end_exploration(self, run: OffPolicyRun) -> tuple[int, int]:
        if self.config.lr_decay_steps is not None:
            set_learning_rate(self.learner.optimizers(), self.config.learning_rate_at(run.state.env_steps))
        return super().end_exploration(run)

    def learning_rate(self) -> float:
        """The rate of the latest updates (every optimizer has the same)."""
        return self.learner.optimizers()[0].lrs[0]

    def round_row(self, run: OffPolicyRun, means: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        row, shown = self.learner.round_columns(means)
        return {**row, "learning_rate": self.learning_rate()}, shown


class ActorCriticGroup:
    """Several seeds' learners (SAC's or TD3's) updated by one vectorised call each for the critic and the
    actor: ``update_fn(actor, critic, state, batch, noise, hp, critic_fn, actor_fn)`` on their stacked state
    with the vectorised gradient functions; each seed gets exactly the update it would get alone."""

    def __init__(self, learners: list, update_fn: Callable):
        self.learners, self.update_fn = learners, update_fn
        self.stacked = stack_states([learner.state for learner in learners])
        self.critic_fn, self.actor_fn = learners[0].gradient_functions_many()

    def update(self, batch: Batch, noise: torch.Tensor) -> list:
        first = self.learners[0]
        terms = self.update_fn(first.actor, first.critic, self.stacked, batch, noise, first.hp, self.critic_fn,
                               self.actor_fn)
        return [type(terms)(*(t[i] for t in terms)) for i in range(len(self.learners))]

    def close(self) -> None:
        unstack_into(self.stacked, [learner.state for learner in self.learners])


# -- the agent -------------------------------------------------------------------------------------------
class BaselineAgent(OffPolicyAgent):
    """An off-policy baseline on one Box-action environment, on the shared loop; subclasses name the
    algorithm (``algo``), its config class and build its learner."""

    progress_fields = PROGRESS_FIELDS

    def _build(self) -> None:
        cfg, ctx = self.config, self.ctx
        init_seed, act_seed, update_seed, warmup_seed, env_seed = seed_streams(ctx.seed, 5)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(init_seed)
            self.learner = self.build_learner()
        self.run = offpolicy_run(ctx, cfg, self.learner, ctx.replay_buffer(cfg.buffer_size),
                                 BaselineRounds(self.learner, cfg), act_seed=act_seed, update_seed=update_seed,
                                 warmup_seed=warmup_seed, env_seed=env_seed, reset_each_round=cfg.reset_each_round,
                                 log_every=cfg.log_every)

    def build_learner(self):
        raise NotImplementedError

    @property
    def obs_dim(self) -> int:
        """The number of features of flat observations (an error for images)."""
        return self.obs_spec.flat_dim

    @property
    def trainable_params(self) -> int:
        return count_parameters(self.learner.actor, self.learner.critic)


