"""Returns and advantages for on-policy learners."""

from __future__ import annotations

import torch


def generalized_advantages(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    episode_ends: torch.Tensor,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016) over one stream of T transitions.

    ``next_values[t]`` is V(s_{t+1}) of transition t's own next observation — for a transition cut by a
    time limit that is the final observation of the cut episode, so truncation bootstraps; ``terminated``
    zeroes it for true episode ends. ``episode_ends`` (terminated or truncated) stops the recursion from
    running across an episode boundary:

        delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
        A_t = delta_t + gamma lambda (1 - end_t) A_{t+1}

    Returns (advantages, returns = advantages + values), each of shape (T,).
    """
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values
    advantages = torch.zeros_like(rewards)
    running = torch.zeros((), dtype=rewards.dtype, device=rewards.device)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * gae_lambda * (1.0 - episode_ends[t]) * running
        advantages[t] = running
    return advantages, advantages + values
