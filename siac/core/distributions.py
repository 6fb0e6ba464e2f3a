"""The diagonal Gaussian of the PPO/A2C baselines and the tanh-squashed one used by SIAC's action decoder
(Section II-A, Eq. 4) and its helper.

A squashed action is a = tanh(u), u = mean + std * eps, eps ~ N(0, I). Its log-density follows from the
change of variables: log pi(a|s) = sum_i [log N(u_i; mean_i, std_i) - log(1 - tanh(u_i)^2)].
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def _normal_log_density(z: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(u; mean, std) per dimension, given z = (u - mean) / std."""
    return -0.5 * z.pow(2) - log_std - _LOG_SQRT_2PI


def _tanh_log_det(pre_tanh: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)): the stable form (no log of ~0 near |a| = 1)."""
    return 2.0 * (math.log(2.0) - pre_tanh - F.softplus(-2.0 * pre_tanh))


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, sample: torch.Tensor) -> torch.Tensor:
    """Log-density of a diagonal Gaussian at ``sample``, summed over the action dimensions."""
    return _normal_log_density((sample - mean) / log_std.exp(), log_std).sum(-1)


def gaussian_entropy(log_std: torch.Tensor) -> torch.Tensor:
    """Entropy of a diagonal Gaussian in closed form, summed over the action dimensions."""
    return (log_std + 0.5 + _LOG_SQRT_2PI).sum(-1)


def tanh_gaussian_sample(
    mean: torch.Tensor, log_std: torch.Tensor, noise: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised sample a = tanh(mean + exp(log_std) * noise) and its log-probability.

    The noise is passed in rather than drawn here so that the update is a pure function of its inputs
    (same inputs, same result; batchable over seeds). Returns (action, log_prob) with log_prob summed over
    the action dimensions, shape (batch,).
    """
    std = log_std.exp()
    pre_tanh = mean + std * noise
    action = torch.tanh(pre_tanh)
    # log N(u; mean, std) with (u - mean) / std == noise exactly, which avoids a division.
    return action, (_normal_log_density(noise, log_std) - _tanh_log_det(pre_tanh)).sum(dim=-1)


def tanh_gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, pre_tanh: torch.Tensor) -> torch.Tensor:
    """Log-density of tanh(u) at u = ``pre_tanh`` under the squashed Gaussian; summed over action dims."""
    noise = (pre_tanh - mean) / log_std.exp()
    return (_normal_log_density(noise, log_std) - _tanh_log_det(pre_tanh)).sum(dim=-1)
