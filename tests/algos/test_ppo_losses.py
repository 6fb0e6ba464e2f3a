"""PPO/A2C: hand-computed loss values, and the losses and gradients against Stable-Baselines3 as an oracle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from siac.algos.ppo.config import PPOConfig
from siac.algos.ppo.learner import minibatch_loss
from siac.algos.ppo.losses import clipped_surrogate, normalize, policy_gradient
from siac.algos.ppo.networks import GaussianPolicy, ValueFunction
from siac.core.rollout import RolloutBatch


def test_clipped_surrogate_hand_values():
    # ratios e^{log pi - log pi_old}: 1.5 (A>0, clipped to 1.2), 0.5 (A<0, clipped to 0.8), 1.0
    log_prob = torch.log(torch.tensor([1.5, 0.5, 1.0]))
    old = torch.zeros(3)
    adv = torch.tensor([2.0, -1.0, 3.0])
    # min(1.5*2, 1.2*2) = 2.4 ; min(0.5*-1, 0.8*-1) = -0.8 ; 3.0  -> loss = -(2.4 - 0.8 + 3)/3
    assert float(clipped_surrogate(log_prob, old, adv, 0.2)) == pytest.approx(-(2.4 - 0.8 + 3.0) / 3)
    # the pessimistic side is kept: ratio 0.5 with A > 0 is not clipped up
    assert float(clipped_surrogate(torch.log(torch.tensor([0.5])), torch.zeros(1), torch.tensor([1.0]), 0.2)) \
        == pytest.approx(-0.5)


def test_policy_gradient_and_normalisation_hand_values():
    assert float(policy_gradient(torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 3.0]))) == pytest.approx(3.5)
    n = normalize(torch.tensor([1.0, 2.0, 3.0]))
    torch.testing.assert_close(n, torch.tensor([-1.0, 0.0, 1.0]), atol=1e-6, rtol=0)
    assert torch.equal(normalize(torch.tensor([5.0])), torch.tensor([5.0]))


def test_gaussian_log_prob_and_entropy_match_torch_distributions():
    torch.manual_seed(0)
    policy = GaussianPolicy(3, 2, (8,), log_std_init=-0.3)
    obs, sample = torch.randn(5, 3), torch.randn(5, 2)
    mean, log_std = policy.distribution_params(obs)
    dist = torch.distributions.Normal(mean, log_std.exp())
    torch.testing.assert_close(policy.log_prob(mean, log_std, sample), dist.log_prob(sample).sum(-1))
    torch.testing.assert_close(policy.entropy(mean, log_std, None), dist.entropy().sum(-1))


@pytest.mark.parametrize("algorithm", ["ppo", "a2c"])
def test_losses_and_gradients_equal_stable_baselines3(algorithm):
    sb3 = pytest.importorskip("stable_baselines3")
    import gymnasium as gym
    from stable_baselines3.common.logger import configure

    n, obs_dim, act_dim, hidden = 64, 3, 1, (16, 16)
    env = gym.make("Pendulum-v1")
    policy_kwargs = dict(net_arch=dict(pi=list(hidden), vf=list(hidden)), activation_fn=torch.nn.ReLU,
                         ortho_init=False, log_std_init=-0.5)
    common = dict(n_steps=n, learning_rate=0.0, ent_coef=0.01, vf_coef=0.5, max_grad_norm=1e9, gamma=0.99,
                  gae_lambda=0.95, policy_kwargs=policy_kwargs, device="cpu", seed=0, normalize_advantage=True)
    if algorithm == "ppo":
        model = sb3.PPO("MlpPolicy", env, batch_size=n, n_epochs=1, clip_range=0.2, **common)
    else:
        model = sb3.A2C("MlpPolicy", env, **common)
    model.set_logger(configure(None, []))
    cfg = PPOConfig(hidden_sizes=hidden, batch_size=n, rollout_steps=n, epochs=1, ent_coef=0.01, vf_coef=0.5,
                    clip_range=0.2, algorithm=algorithm, log_std_init=-0.5)
    torch.manual_seed(1)
    policy, value_fn = GaussianPolicy(obs_dim, act_dim, hidden, log_std_init=-0.5), ValueFunction(obs_dim, hidden)
    # Same weights: copy ours into SB3's policy.
    p = model.policy
    pairs = [(p.mlp_extractor.policy_net[0], policy.body[0]), (p.mlp_extractor.policy_net[2], policy.body[2]),
             (p.action_net, policy.mean), (p.mlp_extractor.value_net[0], value_fn.body[0]),
             (p.mlp_extractor.value_net[2], value_fn.body[2]), (p.value_net, value_fn.head)]
    with torch.no_grad():
        for theirs, ours in pairs:
            theirs.weight.copy_(ours.weight)
            theirs.bias.copy_(ours.bias)
        p.log_std.copy_(policy.log_std)
    # Same rollout batch.
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
    sample = rng.normal(size=(n, act_dim)).astype(np.float32)
    old_log_prob = rng.normal(-1.0, 0.3, size=n).astype(np.float32)
    old_value = rng.normal(size=n).astype(np.float32)
    advantages = rng.normal(size=n).astype(np.float32)
    returns = (advantages + old_value).astype(np.float32)
    buf = model.rollout_buffer
    buf.reset()
    buf.observations[:] = obs[:, None]
    buf.actions[:] = sample[:, None]
    buf.log_probs[:] = old_log_prob[:, None]
    buf.values[:] = old_value[:, None]
    buf.advantages[:] = advantages[:, None]
    buf.returns[:] = returns[:, None]
    buf.full, buf.pos = True, n
    model.train()
    logged = model.logger.name_to_value
    batch = RolloutBatch(*(torch.as_tensor(x) for x in (obs, sample, old_log_prob, old_value, advantages, returns)))
    terms = minibatch_loss(policy, value_fn, batch, cfg)
    terms["total"].backward()
    policy_key = "train/policy_gradient_loss" if algorithm == "ppo" else "train/policy_loss"
    terms = {k: v.detach() for k, v in terms.items()}
    assert float(terms["policy"]) == pytest.approx(logged[policy_key], abs=1e-5)
    assert float(terms["value"]) == pytest.approx(logged["train/value_loss"], abs=1e-5)
    assert float(terms["entropy"]) == pytest.approx(logged["train/entropy_loss"], abs=1e-5)
    for theirs, ours in pairs:
        torch.testing.assert_close(theirs.weight.grad, ours.weight.grad, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(theirs.bias.grad, ours.bias.grad, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(p.log_std.grad, policy.log_std.grad, atol=1e-5, rtol=1e-5)
    assert math.isfinite(float(terms["total"]))
