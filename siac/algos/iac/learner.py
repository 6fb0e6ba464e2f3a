"""IAC's learner: one update of the integrated network on the adaptive objective, as a pure function.

One update (:func:`iac_update`):

1. target     a' = clip(mu_phi'(s') + clip(sigma~ eps, -c, c), -1, 1), y = r + gamma (1 - done) min_j Q_j,phi'(s', a')
              (TD3's target policy smoothing and clipped double Q, all from the target network phi')
2. critic     L = mean_j mean g(y - Q_j,phi(s, a)), g the smooth-L1 of SIAC's Section IV
3. lambda     L-bar <- tau L + (1 - tau) L-bar, lambda = exp(-L-bar^2) (SIAC's Eq. (7), L detached)
4. actor      J = mean min_j Q_j(s, mu_phi(s)) with the critic path's parameters frozen and the state code
              detached, so J reaches the network only through the action mu_phi(s)
5. regulariser Reg = mean ||mu_phi(s) - mu_phi'(s)||^2 (the target network's action is a constant)
6. step       Adam on Z = L + (1 - lambda) Reg - lambda J; then phi' <- eta phi + (1 - eta) phi'

With ``policy_delay`` d > 1, J and Reg enter Z in every d-th update only (the others step on L). The
smoothing noise eps is an input and the learner state is plain data, so the update is a function of its
inputs and several seeds' updates batch under ``torch.func.vmap``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch.func import grad

from siac.algos.offpolicy_baselines.common import stack_states, unstack_into
from siac.algos.offpolicy_baselines.td3 import clipped_double_q_target, smoothed_target_action
from siac.algos.siac.losses import critic_loss, reliability, reliability_update
from siac.algos.siac.networks import IntegratedNetwork, call_with_params
from siac.core.offpolicy import StackedActor
from siac.core.optim import AdamState, adam_step_
from siac.core.types import Batch

from .networks import DeterministicIntegratedNetwork

Params = dict[str, torch.Tensor]


@dataclass(frozen=True)
class IACHyper:
    gamma: float
    tau: float
    polyak: float
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 1
    reliability_override: float | None = None


class IACTerms(NamedTuple):
    """One update's terms (with a leading seed dimension when seeds update together)."""

    critic: torch.Tensor  # L
    actor: torch.Tensor  # J
    regulariser: torch.Tensor  # Reg
    objective: torch.Tensor  # Z
    reliability: torch.Tensor  # lambda
    loss_average: torch.Tensor  # the new L-bar
    q: torch.Tensor  # mean Q1(s, a) of the batch's actions
    actor_included: torch.Tensor  # 1.0 where J and Reg entered Z


@dataclass
class IACState:
    """Everything the update reads and writes (tensors on one device)."""

    params: Params
    target_params: Params
    optimizer: AdamState
    loss_average: torch.Tensor  # L-bar, 0-d


def adaptive_objective(critic: torch.Tensor, regulariser: torch.Tensor, actor: torch.Tensor,
                       reliability: torch.Tensor) -> torch.Tensor:
    """Z = L + (1 - lambda) Reg - lambda J (SIAC paper, Section I, item 3)."""
    return critic + (1.0 - reliability) * regulariser - reliability * actor


def actor_regulariser(action: torch.Tensor, target_action: torch.Tensor) -> torch.Tensor:
    """Reg = mean over the batch of ||mu_phi(s) - mu_phi'(s)||^2 (the target action held constant)."""
    return (action - target_action.detach()).square().sum(-1).mean()


def compute_target(net: DeterministicIntegratedNetwork, target_params: Params, batch: Batch, noise: torch.Tensor,
                   hp: IACHyper) -> torch.Tensor:
    """Step 1: the smoothed clipped double-Q target, from the target network phi' alone."""
    with torch.no_grad():
        next_code, next_action = call_with_params(net, target_params, "code_and_action", batch.next_obs)
        next_action = smoothed_target_action(next_action, noise, hp.policy_noise, hp.noise_clip)
        nq1, nq2 = call_with_params(net, target_params, "q_from_code", next_code, next_action)
        return clipped_double_q_target(batch.reward, batch.terminated, nq1, nq2, hp.gamma)


def compute_terms(net: DeterministicIntegratedNetwork, params: Params, target_params: Params,
                  loss_average: torch.Tensor, batch: Batch, target: torch.Tensor, actor_on: torch.Tensor,
                  hp: IACHyper) -> IACTerms:
    """Steps 2-5 and Z. ``actor_on`` (1.0 or 0.0) multiplies J's and Reg's weights."""
    state_code, (q1, q2), action = call_with_params(net, params, "both_paths", batch.obs, batch.action)
    loss = critic_loss(q1, q2, target)
    new_average, lam = reliability_update(loss_average, loss.detach(), hp.tau)
    if hp.reliability_override is not None:
        lam = torch.full_like(lam, hp.reliability_override)
    frozen = {name: value.detach() for name, value in params.items()}
    q1_pi, q2_pi = call_with_params(net, frozen, "q_from_code", state_code.detach(), action)
    objective = torch.minimum(q1_pi, q2_pi).mean()
    with torch.no_grad():
        target_action = call_with_params(net, target_params, "action", batch.obs)
    reg = actor_regulariser(action, target_action)
    z = adaptive_objective(loss, actor_on * reg, actor_on * objective, lam)
    return IACTerms(critic=loss, actor=objective, regulariser=reg, objective=z, reliability=lam,
                    loss_average=new_average, q=q1.detach().mean(), actor_included=actor_on)


def _objective(net, params, target_params, loss_average, batch, target, actor_on, hp):
    terms = compute_terms(net, params, target_params, loss_average, batch, target, actor_on, hp)
    detached = IACTerms(*(t.detach() for t in terms))
    return terms.objective, detached


def loss_gradients(net, params: Params, target_params: Params, loss_average: torch.Tensor, batch: Batch,
                   noise: torch.Tensor, actor_on: torch.Tensor, hp: IACHyper) -> tuple[Params, IACTerms]:
    """The target, the terms and dZ/dphi; no side effects (vectorisable over seeds, compilable)."""
    target = compute_target(net, target_params, batch, noise, hp)
    return grad(_objective, argnums=1, has_aux=True)(net, params, target_params, loss_average, batch, target,
                                                     actor_on, hp)


def loss_gradients_many(net, params, target_params, loss_average, batch, noise, actor_on, hp):
    """:func:`loss_gradients` for S seeds at once (leading seed dimension on all but net, actor_on, hp)."""
    return torch.func.vmap(loss_gradients, in_dims=(None, 0, 0, 0, 0, 0, None, None), randomness="error")(
        net, params, target_params, loss_average, batch, noise, actor_on, hp)


GradientFn = Callable[..., tuple[Params, IACTerms]]


def gradient_function(*, many: bool = False, compile: bool = False, device_type: str = "cpu") -> GradientFn:
    fn: GradientFn = loss_gradients_many if many else loss_gradients
    if compile:
        fn = torch.compile(fn, mode="reduce-overhead" if device_type == "cuda" else None)
    return fn


def iac_update(net: DeterministicIntegratedNetwork, state: IACState, batch: Batch, noise: torch.Tensor,
               hp: IACHyper, gradients: GradientFn = loss_gradients) -> IACTerms:
    """One update (steps 1-6), in place on ``state``; returns the terms. Whether J and Reg enter depends on
    the step count only, which all seeds of a group share."""
    on = (state.optimizer.step + 1) % hp.policy_delay == 0
    actor_on = torch.tensor(1.0 if on else 0.0, device=state.loss_average.device)
    grads, terms = gradients(net, state.params, state.target_params, state.loss_average, batch, noise, actor_on,
                             hp)
    names = list(state.params)
    with torch.no_grad():
        adam_step_([state.params[n] for n in names], [grads[n] for n in names], state.optimizer)
        torch._foreach_lerp_([state.target_params[n] for n in names], [state.params[n] for n in names], hp.polyak)
        state.loss_average = terms.loss_average.clone()  # a compiled update may reuse its outputs' memory
    return IACTerms(*(t.clone() for t in terms))


def explore_with(net: DeterministicIntegratedNetwork, params: Params, obs: torch.Tensor, noise: torch.Tensor,
                 sigma: float) -> torch.Tensor:
    """a = clip(mu_phi(s) + sigma eps, -1, 1)."""
    return (call_with_params(net, params, "action", obs) + sigma * noise).clamp(-1.0, 1.0)


class IACLearner:
    """Owns the network, its target copy (separate storage), the optimizer state and L-bar."""

    def __init__(self, net: DeterministicIntegratedNetwork, *, lr: float, shared_lr_scale: float, hp: IACHyper,
                 exploration_noise: float = 0.1, compile: bool = False):
        self.net = net
        self.target_net = copy.deepcopy(net).requires_grad_(False)
        self.hp, self.exploration_noise, self.compile = hp, exploration_noise, compile
        device = next(net.parameters()).device
        params = {n: p.detach() for n, p in net.named_parameters()}
        target_params = {n: p.detach() for n, p in self.target_net.named_parameters()}
        lrs = [lr * shared_lr_scale if IntegratedNetwork.is_shared(n) else lr for n in params]
        self.state = IACState(params=params, target_params=target_params,
                              optimizer=AdamState.zeros_like(list(params.values()), lrs),
                              loss_average=torch.tensor(1.0, device=device))  # as SIAC: L-bar <- 1
        self.device = device
        self.gradients = gradient_function(compile=compile, device_type=device.type)
        self._gradients_many: GradientFn | None = None

    def gradients_many(self) -> GradientFn:
        if self._gradients_many is None:
            self._gradients_many = gradient_function(many=True, compile=self.compile, device_type=self.device.type)
        return self._gradients_many

    @property
    def reliability(self) -> float:
        if self.hp.reliability_override is not None:
            return self.hp.reliability_override
        return reliability(float(self.state.loss_average))

    # -- siac.core.offpolicy.OffPolicyLearner ---------------------------------------------------------
    @torch.no_grad()
    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        return explore_with(self.net, self.state.params, obs, noise, self.exploration_noise)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action mu_phi(s) of the evaluation protocol."""
        return self.net.action(obs)

    def update_noise(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """eps of the target policy smoothing, shape (N, dim a)."""
        return torch.randn((batch_size, self.net.act_dim), generator=generator, device=self.device)

    def update(self, batch: Batch, noise: torch.Tensor) -> IACTerms:
        return iac_update(self.net, self.state, batch, noise, self.hp, self.gradients)

    @staticmethod
    def metrics(terms: IACTerms) -> dict[str, torch.Tensor]:
        return {"critic": terms.critic.mean(), "actor": terms.actor.mean(), "regulariser": terms.regulariser.mean(),
                "objective": terms.objective.mean(), "reliability": terms.reliability.mean(),
                "q": terms.q.mean(), "actor_included": terms.actor_included.mean()}

    def group_key(self) -> int:
        """Adam's bias correction and the delay are shared by a group: its members took as many steps."""
        return self.state.optimizer.step

    def group(self, learners: list[IACLearner]) -> IACLearnerGroup:
        return IACLearnerGroup(learners)

    def group_actor(self) -> StackedActor:
        net, sigma = self.net, self.exploration_noise
        return StackedActor(lambda p, o, n: explore_with(net, p, o, n, sigma), lambda learner: learner.state.params,
                            compile=self.compile)

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "target_net": self.target_net.state_dict(),
                "optimizer": self.state.optimizer.state_dict(), "loss_average": self.state.loss_average.clone()}

    def load_state_dict(self, saved: dict) -> None:
        self.net.load_state_dict(saved["net"])
        self.target_net.load_state_dict(saved["target_net"])
        optimizer = AdamState.from_state_dict(saved["optimizer"])
        if len(optimizer.exp_avg) != len(self.state.optimizer.exp_avg):
            raise ValueError("optimizer state does not match the network")
        optimizer.exp_avg = [t.to(self.device) for t in optimizer.exp_avg]
        optimizer.exp_avg_sq = [t.to(self.device) for t in optimizer.exp_avg_sq]
        self.state.optimizer = optimizer
        self.state.loss_average = saved["loss_average"].to(self.device).clone()


class IACLearnerGroup:
    """Several seeds' learners of one configuration updated by one vectorised call: each seed gets exactly
    the update it would get alone."""

    def __init__(self, learners: list[IACLearner]):
        self.learners = learners
        self.stacked = stack_states([learner.state for learner in learners])
        self.gradients = learners[0].gradients_many()

    def update(self, batch: Batch, noise: torch.Tensor) -> list[IACTerms]:
        first = self.learners[0]
        terms = iac_update(first.net, self.stacked, batch, noise, first.hp, self.gradients)
        return [IACTerms(*(t[i] for t in terms)) for i in range(len(self.learners))]

    def close(self) -> None:
        unstack_into(self.stacked, [learner.state for learner in self.learners])
