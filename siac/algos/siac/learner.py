"""SIAC's learner: Part II of Algorithm 1 (lines 27-35) as a pure update function.

:func:`siac_update` takes the parameters, the optimizer state, a batch, the noise and the scalars
(L-bar, hyperparameters) and performs one step on Z = L - lambda J plus the temperature loss. It never
touches an environment and draws no random numbers: the caller passes the noise, so the same inputs give
the same result. Its gradient computation (:func:`loss_gradients`) is a side-effect-free function, which
:func:`gradient_function` vectorises over seeds, compiles or runs under bfloat16 autocast on request.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, NamedTuple

import torch
from torch.func import grad

from siac.core.distributions import tanh_gaussian_sample
from siac.core.offpolicy import StackedActor
from siac.core.optim import AdamState, adam_step_
from siac.core.types import Batch

from .losses import (
    actor_objective,
    actor_term_included,
    adaptive_objective,
    critic_loss,
    reliability,
    reliability_update,
    soft_td_target,
    temperature_loss,
)
from .networks import IntegratedNetwork, call_with_params

Params = dict[str, torch.Tensor]


@dataclass(frozen=True)
class UpdateHyper:
    """The scalars of one update that do not change during training."""

    gamma: float
    tau: float
    polyak: float
    target_entropy: float
    actor_q_source: Literal["online-detached", "target"] = "online-detached"
    reliability_override: float | None = None  # a fixed lambda, for controls
    # The authors' code's variants (SIACConfig's fields of the same names); the defaults are the paper's update.
    critic_loss_sum: bool = False  # step on g(y - Q1) + g(y - Q2), twice L; L-bar and lambda keep L
    actor_skip: Literal["never", "ttur"] = "never"  # "ttur": losses.actor_term_included decides per update
    temperature_loss_scale: Literal["one", "lambda"] = "one"  # "lambda": the temperature loss times lambda


class LossTerms(NamedTuple):
    """The terms of one update (with a leading seed dimension when several seeds update together)."""

    critic: torch.Tensor  # L, Algorithm 1 line 31
    actor: torch.Tensor  # J, line 33
    temperature: torch.Tensor  # the temperature loss
    reliability: torch.Tensor  # lambda, line 32
    loss_average: torch.Tensor  # the new L-bar
    log_prob: torch.Tensor  # log pi(a|s) of the actions inside J, detached
    q: torch.Tensor  # Q1(s, a) of the batch's actions, detached
    actor_included: torch.Tensor  # 1.0 where J enters Z in this update (always, unless actor_skip is on)


def compute_target(net: IntegratedNetwork, target_params: Params, batch: Batch, noise_next: torch.Tensor,
                   alpha: torch.Tensor, gamma: float) -> torch.Tensor:
    """Algorithm 1 lines 29-30: a' ~ pi_phi'(s'), then the soft twin-min target, all from phi'."""
    with torch.no_grad():
        next_code, (mean, log_std) = call_with_params(net, target_params, "code_and_policy", batch.next_obs)
        next_action, next_log_prob = tanh_gaussian_sample(mean, log_std, noise_next)
        nq1, nq2 = call_with_params(net, target_params, "q_from_code", next_code, next_action)
        return soft_td_target(batch.reward, batch.terminated, nq1, nq2, next_log_prob, alpha, gamma)


def compute_loss_terms(
    net: IntegratedNetwork,
    params: Params,
    log_alpha: torch.Tensor,
    target_params: Params,
    loss_average: torch.Tensor,
    batch: Batch,
    target: torch.Tensor,
    noise_pi: torch.Tensor,
    hp: UpdateHyper,
    actor_counts: torch.Tensor | None = None,
) -> LossTerms:
    """Lines 31-33: L on the critic path, lambda from L before the step, J on the actor path.

    The state code is computed once and used by both paths: the critic loss reaches the state encoder
    through Q(s, a), the actor objective through pi(s). Inside J the Q values are computed with frozen
    critic-path parameters (``actor_q_source``), so J cannot move the critic: it reaches the network only
    through the sampled action and its log-probability.

    ``actor_counts`` = (updates of this phase that included J, updates of this phase so far) feeds
    ``actor_skip="ttur"``; ``temperature_loss_scale="lambda"`` multiplies the temperature loss by lambda.
    """
    alpha = log_alpha.exp().detach()
    state_code, (q1, q2), (mean, log_std) = call_with_params(net, params, "both_paths", batch.obs, batch.action)
    loss = critic_loss(q1, q2, target)
    new_average, reliability = reliability_update(loss_average, loss.detach(), hp.tau)
    if hp.reliability_override is not None:
        reliability = torch.full_like(reliability, hp.reliability_override)

    action, log_prob = tanh_gaussian_sample(mean, log_std, noise_pi)
    if hp.actor_q_source == "online-detached":
        frozen = {name: value.detach() for name, value in params.items()}
        q1_pi, q2_pi = call_with_params(net, frozen, "q_from_code", state_code.detach(), action)
    else:
        frozen = {name: value.detach() for name, value in target_params.items()}
        target_code = call_with_params(net, frozen, "encode_state", batch.obs)
        q1_pi, q2_pi = call_with_params(net, frozen, "q_from_code", target_code, action)
    objective = actor_objective(q1_pi, q2_pi, log_prob, alpha)
    alpha_loss = temperature_loss(log_alpha, log_prob.detach(), hp.target_entropy)
    if hp.temperature_loss_scale == "lambda":
        alpha_loss = reliability * alpha_loss
    if hp.actor_skip == "ttur":
        if actor_counts is None:
            raise ValueError("actor_skip='ttur' needs the phase's actor_counts")
        included = actor_term_included(actor_counts[0], actor_counts[1], reliability)
    else:
        included = torch.ones_like(reliability)
    return LossTerms(critic=loss, actor=objective, temperature=alpha_loss, reliability=reliability,
                     loss_average=new_average, log_prob=log_prob.detach(), q=q1.detach(), actor_included=included)


@dataclass
class LearnerState:
    """Everything the update reads and writes. Parameters and moments are tensors on one device."""

    params: Params
    target_params: Params
    log_alpha: torch.Tensor
    optimizer: AdamState
    loss_average: torch.Tensor  # L-bar, a 0-d tensor so that the update needs no host value
    # (updates of this round's phase that included J, updates of the phase so far), for actor_skip="ttur"
    actor_counts: torch.Tensor | None = None


def _objective(net, params, log_alpha, target_params, loss_average, batch, target, noise_pi, hp, actor_counts):
    """Z + the temperature loss (what the step descends), with the terms as auxiliary output.

    With ``critic_loss_sum`` the step takes the critic term as g(y - Q1) + g(y - Q2) = 2L (the authors'
    code), while L-bar and lambda are computed from L. With ``actor_skip="ttur"`` J's weight is
    lambda * ``actor_included``, so an update that skips J has exactly no actor gradient.
    """
    terms = compute_loss_terms(net, params, log_alpha, target_params, loss_average, batch, target, noise_pi, hp,
                               actor_counts)
    critic = 2.0 * terms.critic if hp.critic_loss_sum else terms.critic  # exact: a power of two
    weight = terms.reliability * terms.actor_included if hp.actor_skip == "ttur" else terms.reliability
    total = adaptive_objective(critic, terms.actor, weight) + terms.temperature
    return total, terms


Gradients = tuple[Params, torch.Tensor]
GradientFn = Callable[..., tuple[Gradients, LossTerms]]
Precision = Literal["fp32", "bf16"]


def loss_gradients(
    net: IntegratedNetwork,
    params: Params,
    log_alpha: torch.Tensor,
    target_params: Params,
    loss_average: torch.Tensor,
    batch: Batch,
    noise_next: torch.Tensor,
    noise_pi: torch.Tensor,
    hp: UpdateHyper,
    actor_counts: torch.Tensor | None = None,
) -> tuple[Gradients, LossTerms]:
    """Lines 29-33: the target, the loss terms and the gradients of Z + temperature loss with respect to
    (phi, log alpha). No side effects, so it can be vectorised over seeds or compiled. ``actor_counts`` is
    needed only with ``hp.actor_skip="ttur"`` (see :func:`compute_loss_terms`)."""
    alpha = log_alpha.exp().detach()
    target = compute_target(net, target_params, batch, noise_next, alpha, hp.gamma)
    return grad(_objective, argnums=(1, 2), has_aux=True)(
        net, params, log_alpha, target_params, loss_average, batch, target, noise_pi, hp, actor_counts)


def loss_gradients_many(net, params, log_alpha, target_params, loss_average, batch, noise_next, noise_pi, hp,
                        actor_counts=None):
    """:func:`loss_gradients` for S seeds at once: every argument but ``net`` and ``hp`` has a leading seed
    dimension, and one vectorised call (``torch.func.vmap``) gives each seed exactly its own gradients."""
    counts_dim = None if actor_counts is None else 0
    return torch.func.vmap(loss_gradients, in_dims=(None, 0, 0, 0, 0, 0, 0, 0, None, counts_dim),
                           randomness="error")(
        net, params, log_alpha, target_params, loss_average, batch, noise_next, noise_pi, hp, actor_counts)


def gradient_function(*, many: bool = False, compile: bool = False, precision: Precision = "fp32",
                      device_type: str = "cpu") -> GradientFn:
    """The gradient computation of an update, executed as asked. None of these options changes the algorithm.

    ``precision="bf16"`` runs the matrix products under bfloat16 autocast (the network's output layers stay in
    float32, see :class:`~siac.core.nn.FullPrecisionLinear`); ``compile=True`` wraps the computation in
    ``torch.compile`` (on CUDA in ``reduce-overhead`` mode, which replays it as a CUDA graph). The optimizer
    step stays eager: its bias correction depends on the step count, which would force a recompilation.
    """
    if precision not in ("fp32", "bf16"):
        raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
    fn: GradientFn = loss_gradients_many if many else loss_gradients
    if precision == "bf16":
        inner = fn

        def fn(*args):
            with torch.autocast(device_type, dtype=torch.bfloat16):
                return inner(*args)

    if compile:
        fn = torch.compile(fn, mode="reduce-overhead" if device_type == "cuda" else None)
    return fn


def siac_update(
    net: IntegratedNetwork,
    state: LearnerState,
    batch: Batch,
    noise_next: torch.Tensor,
    noise_pi: torch.Tensor,
    hp: UpdateHyper,
    gradients: GradientFn = loss_gradients,
) -> LossTerms:
    """One iteration k of Algorithm 1 (lines 29-35), in place on ``state``; returns the loss terms."""
    args = (net, state.params, state.log_alpha, state.target_params, state.loss_average, batch, noise_next,
            noise_pi, hp)
    if hp.actor_skip == "ttur":
        args += (state.actor_counts,)
    grads, terms = gradients(*args)
    _apply_step(state, grads, terms.loss_average, hp)
    if hp.actor_skip == "ttur":
        # This update counts towards the phase's totals: J's inclusions and the updates.
        state.actor_counts = state.actor_counts + torch.stack(
            [terms.actor_included, torch.ones_like(terms.actor_included)], dim=-1)
    return terms


def _apply_step(state: LearnerState, grads, loss_average: torch.Tensor, hp: UpdateHyper) -> None:
    """Line 34's step (Adam on phi and log alpha), line 35's Polyak update of phi', and the new L-bar."""
    param_grads, alpha_grad = grads
    names = list(state.params)
    with torch.no_grad():
        adam_step_([*(state.params[n] for n in names), state.log_alpha],
                   [*(param_grads[n] for n in names), alpha_grad], state.optimizer)
        # Line 35: phi' <- eta phi + (1 - eta) phi'.
        torch._foreach_lerp_([state.target_params[n] for n in names], [state.params[n] for n in names],
                             hp.polyak)
        # A copy: a compiled or graph-replayed update may reuse its outputs' memory on the next call.
        state.loss_average = loss_average.clone()


class SIACLearner:
    """Owns the network, its target copy, the temperature and the optimizer state; updates on batches."""

    def __init__(self, net: IntegratedNetwork, *, lr: float, shared_lr_scale: float, initial_alpha: float,
                 hp: UpdateHyper, compile: bool = False, precision: Precision = "fp32"):
        self.net = net
        self.target_net = copy.deepcopy(net).requires_grad_(False)
        self.hp = hp
        device = next(net.parameters()).device
        # Detached views share storage with the modules, so in-place steps are seen by acting and saving.
        params = {n: p.detach() for n, p in net.named_parameters()}
        target_params = {n: p.detach() for n, p in self.target_net.named_parameters()}
        lrs = [lr * shared_lr_scale if IntegratedNetwork.is_shared(n) else lr for n in params] + [lr]
        log_alpha = torch.tensor(math.log(initial_alpha), device=device)
        self.state = LearnerState(
            params=params, target_params=target_params, log_alpha=log_alpha,
            optimizer=AdamState.zeros_like([*params.values(), log_alpha], lrs),
            loss_average=torch.tensor(1.0, device=device),  # line 3: L-bar <- 1, lambda <- 1/e
            actor_counts=torch.zeros(2, device=device) if hp.actor_skip == "ttur" else None,
        )
        self.compile, self.precision = compile, precision
        self.gradients = gradient_function(compile=compile, precision=precision, device_type=device.type)
        self._gradients_many: GradientFn | None = None

    def gradients_many(self) -> GradientFn:
        """The vectorised gradient function for updating this learner together with others of its config."""
        if self._gradients_many is None:
            self._gradients_many = gradient_function(many=True, compile=self.compile, precision=self.precision,
                                                     device_type=self.state.log_alpha.device.type)
        return self._gradients_many

    def begin_update_phase(self) -> None:
        """A round's update phase starts: ``actor_skip="ttur"`` counts from zero again (as the authors'
        code's counters restart with each call of its update function)."""
        if self.state.actor_counts is not None:
            self.state.actor_counts = torch.zeros_like(self.state.actor_counts)

    @property
    def alpha(self) -> float:
        return float(self.state.log_alpha.exp())

    @property
    def reliability(self) -> float:
        if self.hp.reliability_override is not None:
            return self.hp.reliability_override
        return reliability(float(self.state.loss_average))

    # -- what the off-policy loop drives (siac.core.offpolicy.OffPolicyLearner) ------------------------
    @torch.no_grad()
    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Line 11: a ~ pi_phi(.|s) as tanh(mean + std * noise), in [-1, 1]."""
        mean, log_std = self.net.policy(obs)
        return tanh_gaussian_sample(mean, log_std, noise)[0]

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action tanh(mean) of the evaluation protocol."""
        return torch.tanh(self.net.policy(obs)[0])

    def update_noise(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """Noise for a' ~ pi_phi'(s') (row 0) and for the actions inside J (row 1): shape (2, N, dim a)."""
        return torch.randn((2, batch_size, self.net.act_dim), generator=generator, device=self.state.log_alpha.device)

    def update(self, batch: Batch, noise: torch.Tensor) -> LossTerms:
        """One iteration of Part II on ``batch`` with :meth:`update_noise`'s noise."""
        return siac_update(self.net, self.state, batch, noise[0], noise[1], self.hp, self.gradients)

    @staticmethod
    def metrics(terms: LossTerms) -> dict[str, torch.Tensor]:
        return {"critic": terms.critic.detach().mean(), "actor": terms.actor.detach().mean(),
                "reliability": terms.reliability.detach().mean(), "loss_average": terms.loss_average.detach().mean(),
                "q": terms.q.detach().mean(), "entropy": -terms.log_prob.mean()}

    def group_key(self) -> int:
        """Adam's bias correction is shared by a group: its members must have taken the same number of steps."""
        return self.state.optimizer.step

    def group(self, learners: list[SIACLearner]) -> SIACLearnerGroup:
        return SIACLearnerGroup(learners)

    def group_actor(self) -> StackedPolicy:
        return StackedPolicy(self.net, compile=self.compile)

    def state_dict(self) -> dict:
        state = {
            "net": self.net.state_dict(),
            "target_net": self.target_net.state_dict(),
            "log_alpha": self.state.log_alpha.clone(),
            "optimizer": self.state.optimizer.state_dict(),
            "loss_average": self.state.loss_average.clone(),
        }
        if self.state.actor_counts is not None:
            state["actor_counts"] = self.state.actor_counts.clone()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.target_net.load_state_dict(state["target_net"])
        with torch.no_grad():
            self.state.log_alpha.copy_(state["log_alpha"])
        optimizer = AdamState.from_state_dict(state["optimizer"])
        if len(optimizer.exp_avg) != len(self.state.optimizer.exp_avg):
            raise ValueError("optimizer state does not match the network")
        device = self.state.log_alpha.device
        optimizer.exp_avg = [t.to(device) for t in optimizer.exp_avg]
        optimizer.exp_avg_sq = [t.to(device) for t in optimizer.exp_avg_sq]
        self.state.optimizer = optimizer
        self.state.loss_average = state["loss_average"].to(device).clone()
        if self.state.actor_counts is not None:
            if "actor_counts" not in state:
                raise ValueError("checkpoint lacks the actor counts that actor_skip='ttur' needs")
            self.state.actor_counts = state["actor_counts"].to(device).clone()


# -- many seeds at once ------------------------------------------------------------------------------
def stack_states(states: list[LearnerState]) -> LearnerState:
    """One state whose every tensor has a leading seed dimension. The seeds must have taken the same number
    of optimizer steps (Adam's bias correction is shared); group them by step count otherwise."""
    steps = {s.optimizer.step for s in states}
    if len(steps) != 1:
        raise ValueError(f"seeds with different optimizer step counts {sorted(steps)} cannot share an update")
    first = states[0]
    optimizer = AdamState(
        exp_avg=[torch.stack(t) for t in zip(*(s.optimizer.exp_avg for s in states), strict=True)],
        exp_avg_sq=[torch.stack(t) for t in zip(*(s.optimizer.exp_avg_sq for s in states), strict=True)],
        step=first.optimizer.step, betas=first.optimizer.betas, eps=first.optimizer.eps, lrs=list(first.optimizer.lrs))
    return LearnerState(
        params={k: torch.stack([s.params[k] for s in states]) for k in first.params},
        target_params={k: torch.stack([s.target_params[k] for s in states]) for k in first.target_params},
        log_alpha=torch.stack([s.log_alpha for s in states]),
        optimizer=optimizer,
        loss_average=torch.stack([s.loss_average for s in states]),
        actor_counts=None if first.actor_counts is None else torch.stack([s.actor_counts for s in states]),
    )


def unstack_into(stacked: LearnerState, states: list[LearnerState]) -> None:
    """Copy seed i of ``stacked`` back into ``states[i]`` (in place, so modules sharing storage see it)."""
    with torch.no_grad():
        for i, state in enumerate(states):
            for k, v in state.params.items():
                v.copy_(stacked.params[k][i])
            for k, v in state.target_params.items():
                v.copy_(stacked.target_params[k][i])
            state.log_alpha.copy_(stacked.log_alpha[i])
            for own, many in zip(state.optimizer.exp_avg, stacked.optimizer.exp_avg, strict=True):
                own.copy_(many[i])
            for own, many in zip(state.optimizer.exp_avg_sq, stacked.optimizer.exp_avg_sq, strict=True):
                own.copy_(many[i])
            state.optimizer.step = stacked.optimizer.step
            state.loss_average = stacked.loss_average[i].clone()
            if stacked.actor_counts is not None:
                state.actor_counts = stacked.actor_counts[i].clone()


class SIACLearnerGroup:
    """Several seeds' learners of one configuration updated by one vectorised call
    (:func:`loss_gradients_many`): each seed gets exactly the update it would get alone."""

    def __init__(self, learners: list[SIACLearner]):
        self.learners = learners
        self.stacked = stack_states([learner.state for learner in learners])
        self.gradients = learners[0].gradients_many()

    def update(self, batch: Batch, noise: torch.Tensor) -> list[LossTerms]:
        """``batch`` and ``noise`` have a leading seed dimension; returns each seed's terms."""
        first = self.learners[0]
        terms = siac_update(first.net, self.stacked, batch, noise[:, 0], noise[:, 1], first.hp, self.gradients)
        return [LossTerms(*(term[i] for term in terms)) for i in range(len(self.learners))]

    def close(self) -> None:
        unstack_into(self.stacked, [learner.state for learner in self.learners])


class StackedPolicy(StackedActor):
    """The stochastic policies of several seeds, evaluated for one observation each by one vectorised call:
    seed i's row is tanh(mean + std * noise_i) of its own policy for its own observation."""

    def __init__(self, net: IntegratedNetwork, compile: bool = False):
        super().__init__(lambda p, o, n: tanh_gaussian_sample(*call_with_params(net, p, "policy", o), n)[0],
                         lambda learner: learner.state.params, compile=compile)
