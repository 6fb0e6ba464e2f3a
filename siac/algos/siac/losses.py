"""SIAC's loss terms as small pure functions. Each cites the equation or Algorithm 1 line it implements."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F


def soft_td_target(
    reward: torch.Tensor,
    terminated: torch.Tensor,
    next_q1: torch.Tensor,
    next_q2: torch.Tensor,
    next_log_prob: torch.Tensor,
    alpha: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """Twin-min soft target, Eq. (5) / Algorithm 1 line 30.

    y = r + gamma * (1 - terminated) * (min_j Q_j,phi'(s', a') - alpha * log pi_phi'(a'|s')), where a' and
    its log-probability come from the target network phi' (line 29). A transition cut by a time limit is
    not terminated, so it bootstraps.
    """
    soft_next_value = torch.minimum(next_q1, next_q2) - alpha * next_log_prob
    return reward + gamma * (1.0 - terminated) * soft_next_value


def smooth_l1(x: torch.Tensor) -> torch.Tensor:
    """g(x) of Section IV: 0.5 x^2 for |x| < 1, |x| - 0.5 otherwise (elementwise)."""
    return F.smooth_l1_loss(x, torch.zeros_like(x), reduction="none", beta=1.0)


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L(phi) of Algorithm 1 line 31 with twin critics: the mean over the batch of g(y - Q_j), averaged
    over the two critics (so that L, and hence lambda, has the scale of a single critic's loss)."""
    return 0.5 * (smooth_l1(target - q1).mean() + smooth_l1(target - q2).mean())


def reliability(loss_average: torch.Tensor | float) -> torch.Tensor | float:
    """lambda = exp(-L-bar^2) of Eq. (7): a tensor inside the update, a Python float (double precision) for
    logging and the warnings."""
    if isinstance(loss_average, torch.Tensor):
        return torch.exp(-loss_average.square())
    return math.exp(-loss_average**2)


def reliability_update(
    loss_average: torch.Tensor, loss: torch.Tensor, tau: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. (7) and Algorithm 1 line 32: L-bar <- tau L + (1 - tau) L-bar, then lambda = exp(-L-bar^2).

    ``loss`` must already be detached: lambda is a constant in the gradient of Z.
    Returns (new L-bar, lambda).
    """
    new_average = tau * loss + (1.0 - tau) * loss_average
    return new_average, reliability(new_average)


def actor_objective(
    q1: torch.Tensor, q2: torch.Tensor, log_prob: torch.Tensor, alpha: torch.Tensor
) -> torch.Tensor:
    """J(phi) of Eq. (6) / Algorithm 1 line 33: mean of min_j Q_j(s, f(eps, s)) - alpha log pi(f(eps, s)|s).

    The caller decides which parameters the Q values depend on; SIAC evaluates them with frozen
    critic-path parameters so that J reaches the network only through the sampled action and its
    log-probability.
    """
    return (torch.minimum(q1, q2) - alpha * log_prob).mean()


def adaptive_objective(critic: torch.Tensor, actor: torch.Tensor, reliability: torch.Tensor) -> torch.Tensor:
    """Z(phi) = L(phi) - lambda J(phi), Eq. (8) / Algorithm 1 line 34."""
    return critic - reliability * actor


def temperature_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """SAC's automatic temperature: minimise -log(alpha) * E[log pi + target entropy].

    ``log_prob`` must be detached, so that this term reaches log(alpha) alone. Minimising it raises alpha
    when the policy's entropy -E[log pi] is below the target and lowers it when above.
    """
    return -(log_alpha * (log_prob + target_entropy)).mean()


def actor_term_included(actor_updates: torch.Tensor, phase_updates: torch.Tensor,
                        reliability: torch.Tensor) -> torch.Tensor:
    """1.0 where the actor term enters this update, else 0.0: the "auto TTUR" rule of the authors' code
    (ElegantRL 006ed90, elegantrl/agent.py, ``AgentInterSAC.update_net``).

    Update c = ``phase_updates`` + 1 of a round's update phase (c = 1, 2, ...) includes the actor term iff
    a / c < 1 / (2 - lambda), where a = ``actor_updates`` is the number of earlier updates of the phase that
    included it. Over a phase about a fraction 1 / (2 - lambda) of the updates train the actor: all of
    them at lambda = 1, about half at lambda = 0. Not in the paper.
    """
    return (actor_updates / (phase_updates + 1.0) < 1.0 / (2.0 - reliability)).to(reliability.dtype)

