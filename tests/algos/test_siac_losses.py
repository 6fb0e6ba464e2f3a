"""Loss terms of SIAC: which parameters each term reaches, and hand-computed values."""

from __future__ import annotations

import math

import pytest
import torch
from torch.func import functional_call

from siac.algos.siac.learner import SIACLearner, UpdateHyper, compute_loss_terms, compute_target
from siac.algos.siac.losses import (
    actor_objective,
    adaptive_objective,
    critic_loss,
    reliability_update,
    smooth_l1,
    soft_td_target,
    temperature_loss,
)
from siac.algos.siac.networks import IntegratedNetwork, call_with_params
from siac.core.distributions import tanh_gaussian_log_prob, tanh_gaussian_sample
from siac.core.types import Batch

OBS, ACT, N = 5, 2, 16


def _batch(gen: torch.Generator, terminated: float = 0.0) -> Batch:
    return Batch(
        torch.randn(N, OBS, generator=gen), torch.rand(N, ACT, generator=gen) * 2 - 1,
        torch.randn(N, generator=gen), torch.randn(N, OBS, generator=gen), torch.full((N,), terminated),
    )


def _terms(actor_q_source="online-detached", loss_average=0.0, reliability_override=None, **net_kw):
    torch.manual_seed(0)
    net = IntegratedNetwork(OBS, ACT, width=16, **net_kw)
    target_net = IntegratedNetwork(OBS, ACT, width=16, **net_kw)
    params = {n: p.detach().clone().requires_grad_() for n, p in net.named_parameters()}
    target_params = {n: p.detach().clone().requires_grad_() for n, p in target_net.named_parameters()}
    log_alpha = torch.tensor(math.log(0.3), requires_grad=True)
    gen = torch.Generator().manual_seed(1)
    batch = _batch(gen)
    noise_next, noise_pi = torch.randn(N, ACT, generator=gen), torch.randn(N, ACT, generator=gen)
    hp = UpdateHyper(gamma=0.99, tau=0.5, polyak=5e-4, target_entropy=math.log(ACT),
                     actor_q_source=actor_q_source, reliability_override=reliability_override)
    target = compute_target(net, target_params, batch, noise_next, log_alpha.exp().detach(), hp.gamma)
    terms = compute_loss_terms(net, params, log_alpha, target_params, torch.tensor(loss_average), batch, target,
                               noise_pi, hp)
    return terms, params, target_params, log_alpha, target


def _blocks_reached(loss, params, log_alpha=None, extra=()) -> set[str]:
    names = list(params)
    tensors = [params[n] for n in names] + ([log_alpha] if log_alpha is not None else []) + list(extra)
    grads = torch.autograd.grad(loss, tensors, allow_unused=True, retain_graph=True)
    labels = [n.split(".", 1)[0] for n in names] + (["log_alpha"] if log_alpha is not None else [])
    labels += [f"extra{i}" for i in range(len(extra))]
    return {label for label, g in zip(labels, grads, strict=True) if g is not None and g.abs().sum() > 0}


@pytest.mark.parametrize("source", ["online-detached", "target"])
def test_critic_loss_reaches_encoders_internal_and_q_heads_only(source):
    terms, params, target_params, log_alpha, _ = _terms(source)
    reached = _blocks_reached(terms.critic, params, log_alpha, extra=list(target_params.values()))
    assert reached == {"state_encoder", "action_encoder", "internal", "q1_head", "q2_head"}


@pytest.mark.parametrize("source", ["online-detached", "target"])
def test_actor_objective_reaches_actor_path_only(source):
    terms, params, target_params, log_alpha, _ = _terms(source)
    reached = _blocks_reached(terms.actor, params, log_alpha, extra=list(target_params.values()))
    assert reached == {"state_encoder", "internal", "mean_head", "log_std_head"}


def test_temperature_loss_reaches_log_alpha_only():
    terms, params, target_params, log_alpha, _ = _terms()
    reached = _blocks_reached(terms.temperature, params, log_alpha, extra=list(target_params.values()))
    assert reached == {"log_alpha"}


def test_target_is_constant():
    _, _, target_params, _, target = _terms()
    assert not target.requires_grad


def _grads(loss, params) -> dict[str, torch.Tensor]:
    """d loss / d params, zeros where the loss does not reach a parameter."""
    names = list(params)
    grads = torch.autograd.grad(loss, [params[n] for n in names], allow_unused=True, retain_graph=True)
    return {n: torch.zeros_like(params[n]) if g is None else g for n, g in zip(names, grads, strict=True)}


@pytest.mark.parametrize("lam", [0.0, 0.37, 1.0])
def test_z_gradient_is_the_critic_gradient_minus_lambda_times_the_actor_gradient(lam):
    terms, params, _, _, _ = _terms(reliability_override=lam)
    lam = float(terms.reliability)  # the override in float32
    z = adaptive_objective(terms.critic, terms.actor, terms.reliability)
    value = float(terms.critic.detach()) - lam * float(terms.actor.detach())
    assert float(z.detach()) == pytest.approx(value, rel=1e-6)
    gz, gl, gj = _grads(z, params), _grads(terms.critic, params), _grads(terms.actor, params)
    for name in params:
        torch.testing.assert_close(gz[name], gl[name] - lam * gj[name], rtol=1e-5, atol=1e-7, msg=name)
    # Not vacuous: J moves the policy heads, which L does not reach, and L moves the Q heads.
    assert gl["mean_head.2.weight"].abs().max() == 0 and gj["mean_head.2.weight"].abs().max() > 1e-4
    assert gl["q1_head.2.weight"].abs().max() > 1e-4
    if lam == 0.0:  # Eq. (9): only the critic is updated
        assert gz["mean_head.2.weight"].abs().max() == 0 and float(z.detach()) == float(terms.critic.detach())


def test_adaptive_objective_hand_values():
    critic = torch.tensor(2.0, requires_grad=True)
    actor = torch.tensor(3.0, requires_grad=True)
    z = adaptive_objective(critic, actor, torch.tensor(0.25))
    assert float(z.detach()) == pytest.approx(2.0 - 0.25 * 3.0)  # 1.25
    dz_dl, dz_dj = torch.autograd.grad(z, [critic, actor])
    assert float(dz_dl) == 1.0 and float(dz_dj) == -0.25
    assert float(adaptive_objective(torch.tensor(2.0), torch.tensor(-4.0), torch.tensor(1.0))) == 6.0
    assert float(adaptive_objective(torch.tensor(2.0), torch.tensor(-4.0), torch.tensor(0.0))) == 2.0


def test_lambda_is_computed_from_the_current_batch_before_the_step():
    # Algorithm 1 lines 31-32 with L-bar = 1 initially: L-bar' = tau L + (1 - tau) * 1.
    terms, *_ = _terms(loss_average=1.0)
    expected_average = 0.5 * float(terms.critic.detach()) + 0.5
    assert float(terms.loss_average) == pytest.approx(expected_average, rel=1e-6)
    assert float(terms.reliability) == pytest.approx(math.exp(-expected_average**2), rel=1e-6)
    assert not terms.reliability.requires_grad


def test_reliability_update_hand_values():
    average, lam = reliability_update(torch.tensor(1.0), torch.tensor(0.2), tau=0.5)
    assert float(average) == pytest.approx(0.6)
    assert float(lam) == pytest.approx(math.exp(-0.36))
    # Algorithm 1 line 3: a freshly built learner starts from L-bar = 1, so lambda = 1/e.
    learner = SIACLearner(IntegratedNetwork(OBS, ACT, width=16), lr=1e-4, shared_lr_scale=0.5, initial_alpha=1.0,
                          hp=UpdateHyper(0.99, 0.5, 5e-4, 0.0))
    assert float(learner.state.loss_average) == 1.0
    assert learner.reliability == pytest.approx(1 / math.e, rel=1e-12)
    # ... and its first update averages from there: L-bar' = tau L + (1 - tau) * 1
    terms = learner.update(_batch(torch.Generator().manual_seed(0)), torch.randn(2, N, ACT))
    assert float(terms.loss_average) == pytest.approx(0.5 * float(terms.critic) + 0.5, rel=1e-6)
    # With a Huber loss, lambda is practically 0 once L-bar > 2.
    _, lam = reliability_update(torch.tensor(2.0), torch.tensor(2.0), tau=0.5)
    assert float(lam) < 0.02


def test_smooth_l1_and_twin_critic_loss_hand_values():
    x = torch.tensor([0.5, -0.5, 2.0, -3.0])
    torch.testing.assert_close(smooth_l1(x), torch.tensor([0.125, 0.125, 1.5, 2.5]))
    y = torch.tensor([1.0, 1.0])
    q1, q2 = torch.tensor([0.5, 3.0]), torch.tensor([1.0, 1.0])
    # critic 1: g(0.5)=0.125, g(-2)=1.5 -> mean 0.8125; critic 2: 0 -> mean over twins 0.40625
    assert float(critic_loss(q1, q2, y)) == pytest.approx(0.40625)


def test_soft_td_target_hand_values_and_termination():
    r = torch.tensor([1.0, 1.0])
    term = torch.tensor([0.0, 1.0])
    q1, q2, logp = torch.tensor([2.0, 2.0]), torch.tensor([3.0, 3.0]), torch.tensor([-0.5, -0.5])
    y = soft_td_target(r, term, q1, q2, logp, torch.tensor(0.2), gamma=0.9)
    # 1 + 0.9 * (min(2, 3) - 0.2 * -0.5) = 1 + 0.9 * 2.1 = 2.89 ; terminated -> 1
    torch.testing.assert_close(y, torch.tensor([2.89, 1.0]))


def test_actor_and_temperature_hand_values():
    q1, q2, logp = torch.tensor([1.0, 4.0]), torch.tensor([2.0, 3.0]), torch.tensor([-1.0, 0.0])
    assert float(actor_objective(q1, q2, logp, torch.tensor(0.5))) == pytest.approx((1.5 + 3.0) / 2)
    log_alpha = torch.tensor(0.0)
    # -(0 * ...) = 0 at log alpha 0; the gradient is -(E[logp] + target) = -(-0.5 + 1) = -0.5
    la = log_alpha.clone().requires_grad_()
    (g,) = torch.autograd.grad(temperature_loss(la, logp, 1.0), [la])
    assert float(g) == pytest.approx(-0.5)


def test_soft_target_on_a_tiny_network_by_hand():
    torch.manual_seed(3)
    net = IntegratedNetwork(2, 1, width=4, internal_layers=1)
    target_net = IntegratedNetwork(2, 1, width=4, internal_layers=1)
    target_params = dict(target_net.named_parameters())
    batch = Batch(torch.zeros(1, 2), torch.zeros(1, 1), torch.tensor([0.5]), torch.tensor([[0.3, -0.7]]),
                  torch.tensor([0.0]))
    noise = torch.tensor([[0.25]])
    alpha, gamma = torch.tensor(0.1), 0.9
    y = compute_target(net, target_params, batch, noise, alpha, gamma)
    # By hand, with the target network's modules (phi', not phi):
    with torch.no_grad():
        mean, log_std = target_net.policy(batch.next_obs)
        u = mean + log_std.exp() * noise
        a = torch.tanh(u)
        normal = torch.distributions.Normal(mean, log_std.exp())
        logp = (normal.log_prob(u) - torch.log(1 - a.pow(2))).sum(-1)
        q1, q2 = target_net.q_values(batch.next_obs, a)
        expected = 0.5 + gamma * (torch.minimum(q1, q2) - alpha * logp)
        q1_online, _ = net.q_values(batch.next_obs, a)
    torch.testing.assert_close(y, expected, rtol=1e-5, atol=1e-6)
    assert not torch.allclose(q1_online, q1)  # the online network would give another value


def test_tanh_gaussian_log_prob_matches_change_of_variables_and_integrates_to_one():
    mean, log_std = torch.tensor([[0.3]], dtype=torch.float64), torch.tensor([[-0.4]], dtype=torch.float64)
    noise = torch.linspace(-3, 3, 7, dtype=torch.float64).reshape(7, 1)
    action, logp = tanh_gaussian_sample(mean.expand(7, 1), log_std.expand(7, 1), noise)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean.squeeze(), log_std.exp().squeeze()),
        [torch.distributions.transforms.TanhTransform()])
    torch.testing.assert_close(logp, dist.log_prob(action.squeeze(-1)), rtol=1e-6, atol=1e-6)
    # numerical check: the density of a = tanh(u) integrates to 1 over (-1, 1)
    grid = torch.linspace(-1 + 1e-9, 1 - 1e-9, 200_001, dtype=torch.float64)
    pre = torch.atanh(grid).reshape(-1, 1)
    density = tanh_gaussian_log_prob(mean.expand(len(grid), 1), log_std.expand(len(grid), 1), pre).exp()
    assert float(torch.trapezoid(density, grid)) == pytest.approx(1.0, abs=1e-4)


def test_learning_rate_groups_halve_shared_blocks():
    net = IntegratedNetwork(OBS, ACT, width=16)
    learner = SIACLearner(net, lr=1e-4, shared_lr_scale=0.5, initial_alpha=1.0,
                          hp=UpdateHyper(0.99, 0.5, 5e-4, 0.0))
    names = list(learner.state.params)
    lrs = dict(zip([*names, "log_alpha"], learner.state.optimizer.lrs, strict=True))
    for name, lr in lrs.items():
        shared = name.startswith(("state_encoder.", "internal."))
        assert lr == pytest.approx(5e-5 if shared else 1e-4), name
    assert any(n.startswith("internal.") for n in names) and any(n.startswith("q1_head") for n in names)


def test_update_moves_only_what_it_should_and_target_by_polyak():
    torch.manual_seed(0)
    net = IntegratedNetwork(OBS, ACT, width=16)
    learner = SIACLearner(net, lr=1e-3, shared_lr_scale=0.5, initial_alpha=1.0,
                          hp=UpdateHyper(0.99, 0.5, 0.25, 0.0))
    before = {n: p.clone() for n, p in learner.state.params.items()}
    target_before = {n: p.clone() for n, p in learner.state.target_params.items()}
    gen = torch.Generator().manual_seed(0)
    learner.update(_batch(gen), torch.randn(2, N, ACT))
    for n, p in learner.state.params.items():
        expected_target = target_before[n] + 0.25 * (p - target_before[n])
        torch.testing.assert_close(learner.state.target_params[n], expected_target)
    assert any(not torch.equal(before[n], p) for n, p in learner.state.params.items())
    # the module sees the in-place update (acting and saving use the module)
    for n, p in net.named_parameters():
        assert torch.equal(p.detach(), learner.state.params[n])


@pytest.mark.parametrize("options", [{}, {"combine": "concat"}, {"internal": "mlp"}, {"layout": "text"}])
def test_evaluate_paths_agree_with_module_methods_and_functional_call(options):
    torch.manual_seed(0)
    net = IntegratedNetwork(OBS, ACT, width=16, **options)
    params = {n: p.detach() * 1.5 for n, p in net.named_parameters()}  # parameters other than the module's
    obs, act = torch.randn(3, OBS), torch.rand(3, ACT)
    for method, args in (("q_values", (obs, act)), ("policy", (obs,))):
        expected = functional_call(net, params, (method, *args))
        computed = call_with_params(net, params, method, *args)
        assert all(torch.equal(x, y) for x, y in zip(computed, expected, strict=True))
    own = dict(net.named_parameters())
    torch.testing.assert_close(call_with_params(net, own, "q_values", obs, act), net.q_values(obs, act))
    torch.testing.assert_close(call_with_params(net, own, "policy", obs), net.policy(obs))


@pytest.mark.parametrize("options", [{}, {"combine": "concat"}, {"internal": "mlp"}, {"layout": "text"}])
def test_the_network_ties_no_parameters(options):
    """call_with_params() skips functional_call's tied-weights bookkeeping, which is right only for untied networks."""
    net = IntegratedNetwork(OBS, ACT, width=16, **options)
    all_params = list(net.named_parameters(remove_duplicate=False))
    assert len({id(p) for _, p in all_params}) == len(all_params) == len(dict(net.named_parameters()))
