"""Plain data passed between the environment loop, the replay buffer and the learners."""

from __future__ import annotations

from typing import NamedTuple

import torch


class Batch(NamedTuple):
    """A minibatch of transitions. ``terminated`` is 1.0 only where the episode truly ended: a transition
    cut by a time limit (truncation) has 0.0 there, so its target bootstraps from ``next_obs``."""

    obs: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_obs: torch.Tensor
    terminated: torch.Tensor
