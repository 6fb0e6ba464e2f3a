"""The gradients of the update that training runs, against an independent plain-autograd computation.

:func:`~siac.algos.siac.learner.loss_gradients` computes, under ``torch.func.grad``, the gradient of
Z + temperature loss with respect to (phi, log alpha). The reference below writes SIAC's intended update out
with ordinary module forward passes and ``backward()``, sharing no loss code with the package:

- the target y = r + gamma (1 - d) (min_j Q_j,phi'(s', a') - alpha log pi_phi'(a'|s')), a' ~ pi_phi'(s'),
  is a constant (Algorithm 1 lines 29-30);
- L = (mean g(y - Q_1) + mean g(y - Q_2)) / 2 on the critic path of phi, which is how L reaches the shared
  blocks (lines 31; docs/paper-fidelity.md A2);
- lambda = exp(-L-bar'^2) with L-bar' = tau L + (1 - tau) L-bar, a constant in the gradient (line 32, A3);
- J = mean(min_j Q_j(s, a) - alpha log pi(a|s)), a ~ pi_phi(s), where Q is a deep-copied, frozen critic
  (the online network for ``online-detached``, phi' for ``target``): J reaches phi only through the sampled
  action and its log-probability (A4), and alpha is a constant in it;
- Z = L - lambda J (Eq. 8), plus the temperature loss -log alpha * mean(log pi + target entropy) on log alpha
  alone (A5).

Everything runs in float64, so the two computations agree to rounding.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch

from siac.algos.siac.learner import UpdateHyper, gradient_function, loss_gradients
from siac.algos.siac.networks import IntegratedNetwork
from siac.core.types import Batch

OBS, ACT, N = 5, 2, 12
GAMMA, TAU, TARGET_ENTROPY, LOG_ALPHA = 0.97, 0.5, 0.7, math.log(0.3)
RTOL, ATOL = 1e-9, 1e-12


def make_case(seed: int):
    """An online and a (different) target network, a batch with some terminal transitions, and the noise."""
    torch.manual_seed(seed)
    net = IntegratedNetwork(OBS, ACT, width=16).double()
    target_net = IntegratedNetwork(OBS, ACT, width=16).double()
    with torch.no_grad():  # a policy whose mean and spread vary with the state, and Q values of order 1
        for head in (net.mean_head, net.log_std_head, net.q1_head, net.q2_head,
                     target_net.mean_head, target_net.q1_head, target_net.q2_head):
            head[-1].weight.mul_(4.0)
    gen = torch.Generator().manual_seed(100 + seed)
    batch = Batch(torch.randn(N, OBS, generator=gen, dtype=torch.float64),
                  torch.rand(N, ACT, generator=gen, dtype=torch.float64) * 2 - 1,
                  2.0 * torch.randn(N, generator=gen, dtype=torch.float64),
                  torch.randn(N, OBS, generator=gen, dtype=torch.float64),
                  (torch.arange(N) % 4 == 0).double())
    noise_next = torch.randn(N, ACT, generator=gen, dtype=torch.float64)
    noise_pi = torch.randn(N, ACT, generator=gen, dtype=torch.float64)
    return net, target_net, batch, noise_next, noise_pi


def hyper(actor_q_source: str, reliability: float | None) -> UpdateHyper:
    return UpdateHyper(gamma=GAMMA, tau=TAU, polyak=5e-4, target_entropy=TARGET_ENTROPY,
                       actor_q_source=actor_q_source, reliability_override=reliability)


def params_of(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {name: p.detach().clone() for name, p in module.named_parameters()}


# -- the reference ---------------------------------------------------------------------------------------
def squashed_gaussian(mean, log_std, noise):
    """a = tanh(u), u = mean + std * noise, and log pi(a) = sum log N(u; mean, std) - log(1 - a^2)."""
    std = log_std.exp()
    u = mean + std * noise
    a = torch.tanh(u)
    log_prob = torch.distributions.Normal(mean, std).log_prob(u) - torch.log1p(-a.pow(2))
    return a, log_prob.sum(-1)


def huber(x):
    return torch.where(x.abs() < 1, 0.5 * x.pow(2), x.abs() - 0.5)


def reference_update(net, target_net, batch, noise_next, noise_pi, loss_average: float, source: str,
                     reliability: float | None):
    """SIAC's update by plain autograd: (parameter gradients, log-alpha gradient, values of the terms)."""
    net = copy.deepcopy(net)
    log_alpha = torch.tensor(LOG_ALPHA, dtype=torch.float64, requires_grad=True)
    alpha = log_alpha.detach().exp()
    with torch.no_grad():
        mean, log_std = target_net.policy(batch.next_obs)
        next_action, next_log_prob = squashed_gaussian(mean, log_std, noise_next)
        nq1, nq2 = target_net.q_values(batch.next_obs, next_action)
        y = batch.reward + GAMMA * (1 - batch.terminated) * (torch.minimum(nq1, nq2) - alpha * next_log_prob)
    q1, q2 = net.q_values(batch.obs, batch.action)
    critic = 0.5 * (huber(y - q1).mean() + huber(y - q2).mean())
    new_average = TAU * critic.item() + (1 - TAU) * loss_average
    lam = math.exp(-new_average**2) if reliability is None else reliability
    frozen_critic = copy.deepcopy(net if source == "online-detached" else target_net).requires_grad_(False)
    mean, log_std = net.policy(batch.obs)
    action, log_prob = squashed_gaussian(mean, log_std, noise_pi)
    jq1, jq2 = frozen_critic.q_values(batch.obs, action)
    actor = (torch.minimum(jq1, jq2) - alpha * log_prob).mean()
    temperature = -(log_alpha * (log_prob.detach() + TARGET_ENTROPY)).mean()
    z = critic - lam * actor
    (z + temperature).backward()
    grads = {name: p.grad for name, p in net.named_parameters()}
    values = {"critic": critic.item(), "actor": actor.item(), "temperature": temperature.item(),
              "reliability": lam, "loss_average": new_average}
    return grads, log_alpha.grad, values


# -- the update under test ----------------------------------------------------------------------------------
def update_gradients(fn, net, params, target_params, loss_average, batch, noise_next, noise_pi, hp):
    """The one place that calls the package's gradient function (and knows its argument order)."""
    log_alpha = torch.full(loss_average.shape, LOG_ALPHA, dtype=torch.float64)
    (param_grads, alpha_grad), terms = fn(net, params, log_alpha, target_params, loss_average, batch, noise_next,
                                          noise_pi, hp)
    values = {key: getattr(terms, key) for key in ("critic", "actor", "temperature", "reliability", "loss_average")}
    return param_grads, alpha_grad, values


def assert_matches_reference(param_grads, alpha_grad, values, reference):
    ref_grads, ref_alpha_grad, ref_values = reference
    assert set(param_grads) == set(ref_grads)
    for name, expected in ref_grads.items():
        torch.testing.assert_close(param_grads[name], expected, rtol=RTOL, atol=ATOL, msg=name)
    torch.testing.assert_close(alpha_grad, ref_alpha_grad, rtol=RTOL, atol=ATOL)
    for key, expected in ref_values.items():
        assert float(values[key]) == pytest.approx(expected, rel=RTOL, abs=ATOL), key


LAMBDAS = [0.0, 0.37, 1.0, None]  # None: lambda = exp(-L-bar'^2) from L-bar = 1, as at the first update
SOURCES = ["online-detached", "target"]


@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize("reliability", LAMBDAS, ids=["lambda0", "lambda0.37", "lambda1", "lambda-from-L"])
def test_loss_gradients_equal_the_plain_autograd_reference(source, reliability):
    net, target_net, batch, noise_next, noise_pi = make_case(0)
    reference = reference_update(net, target_net, batch, noise_next, noise_pi, 1.0, source, reliability)
    result = update_gradients(loss_gradients, net, params_of(net), params_of(target_net),
                              torch.tensor(1.0, dtype=torch.float64), batch, noise_next, noise_pi,
                              hyper(source, reliability))
    assert_matches_reference(*result, reference)
    ref_grads, _, ref_values = reference
    if reliability is None:
        assert 0.05 < ref_values["reliability"] < 0.95
    # The check has teeth: J moves the policy heads (or nothing, at lambda = 0) and L the Q heads.
    policy_grad = ref_grads["mean_head.2.weight"].abs().max()
    assert policy_grad == 0 if reliability == 0.0 else policy_grad > 1e-3
    assert ref_grads["q1_head.2.weight"].abs().max() > 1e-3


@pytest.mark.parametrize("source", SOURCES)
@pytest.mark.parametrize("reliability", [0.0, 0.37, 1.0, None], ids=["lambda0", "lambda0.37", "lambda1",
                                                                      "lambda-from-L"])
def test_many_seeds_gradients_equal_each_seeds_reference(source, reliability):
    cases = [make_case(seed) for seed in (1, 2)]
    averages = [1.0, 0.6]
    references = [reference_update(*case, average, source, reliability)
                  for case, average in zip(cases, averages, strict=True)]

    def stacked(i):
        return torch.stack([case[i] for case in cases])

    nets = [case[0] for case in cases]
    targets = [case[1] for case in cases]
    params = {name: torch.stack([params_of(n)[name] for n in nets]) for name in params_of(nets[0])}
    target_params = {name: torch.stack([params_of(n)[name] for n in targets]) for name in params_of(targets[0])}
    batch = Batch(*(torch.stack([case[2][f] for case in cases]) for f in range(len(Batch._fields))))
    param_grads, alpha_grad, values = update_gradients(
        gradient_function(many=True), nets[0], params, target_params, torch.tensor(averages, dtype=torch.float64),
        batch, stacked(3), stacked(4), hyper(source, reliability))
    for i, reference in enumerate(references):
        assert_matches_reference({k: v[i] for k, v in param_grads.items()}, alpha_grad[i],
                                 {k: v[i] for k, v in values.items()}, reference)
    # the two seeds' gradients really differ
    assert not torch.allclose(param_grads["q1_head.2.weight"][0], param_grads["q1_head.2.weight"][1])
