import numpy as np
import pytest
import torch

from siac.core.returns import generalized_advantages
from siac.core.rollout import Rollout


def test_gae_hand_values_with_truncation_and_termination():
    # t=0: mid-episode; t=1: truncated (time limit) -> bootstraps from its final obs, recursion stops;
    # t=2: terminated -> no bootstrap; t=3: last step of the rollout, episode continues.
    rewards = torch.tensor([1.0, 2.0, 3.0, 4.0])
    values = torch.tensor([0.5, 0.5, 0.5, 0.5])
    next_values = torch.tensor([0.5, 10.0, 7.0, 2.0])
    terminated = torch.tensor([0.0, 0.0, 1.0, 0.0])
    ends = torch.tensor([0.0, 1.0, 1.0, 0.0])
    gamma, lam = 0.9, 0.8
    adv, ret = generalized_advantages(rewards, values, next_values, terminated, ends, gamma, lam)
    d0 = 1 + 0.9 * 0.5 - 0.5      # 0.95
    d1 = 2 + 0.9 * 10.0 - 0.5     # 10.5 (truncation bootstraps)
    d2 = 3 - 0.5                  # 2.5 (termination does not)
    d3 = 4 + 0.9 * 2.0 - 0.5      # 5.3
    expected = torch.tensor([d0 + gamma * lam * d1, d1, d2, d3])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)


def test_gae_with_lambda_one_is_the_discounted_return_minus_value():
    rewards = torch.tensor([1.0, 1.0, 1.0])
    values = torch.zeros(3)
    adv, _ = generalized_advantages(rewards, values, torch.zeros(3), torch.tensor([0.0, 0.0, 1.0]),
                                    torch.tensor([0.0, 0.0, 1.0]), 0.5, 1.0)
    torch.testing.assert_close(adv, torch.tensor([1.75, 1.5, 1.0]))
    assert float(adv[0]) == pytest.approx(1 + 0.5 + 0.25)


def test_rollout_advantages_bootstrap_from_each_transitions_own_next_observation():
    rollout = Rollout(4, 1, act_dim=1)
    # (obs, next_obs, terminated, truncated): mid-episode, cut by the time limit, terminated, rollout end
    steps = [(0.0, 1.0, False, False), (1.0, 5.0, False, True), (2.0, 3.5, True, False), (3.0, 1.0, False, False)]
    for obs, next_obs, terminated, truncated in steps:
        rollout.add(np.array([obs]), np.zeros(1), 0.0, 0.5, 1.0, np.array([next_obs]), terminated, truncated)
    rollout.compute_advantages(lambda x: 2.0 * x[:, 0], 0.9, 0.8)
    adv, ret = generalized_advantages(torch.ones(4), torch.full((4,), 0.5), torch.tensor([2.0, 10.0, 7.0, 2.0]),
                                      torch.tensor([0.0, 0.0, 1.0, 0.0]), torch.tensor([0.0, 1.0, 1.0, 0.0]), 0.9, 0.8)
    torch.testing.assert_close(rollout.advantages, adv, rtol=0, atol=0)
    torch.testing.assert_close(rollout.returns, ret, rtol=0, atol=0)
