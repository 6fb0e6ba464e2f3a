"""A fixed-length on-policy rollout: what the behaviour policy did, with what it believed (log-probability,
value), its GAE advantages, and minibatches of it. It knows no algorithm."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
import torch

from .returns import generalized_advantages


class RolloutBatch(NamedTuple):
    obs: torch.Tensor
    sample: torch.Tensor  # the stored policy sample (pre-tanh for squashed policies)
    old_log_prob: torch.Tensor
    old_value: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


class Rollout:
    def __init__(self, length: int, obs_dim: int, act_dim: int, device: str | torch.device = "cpu"):
        self.length, self.device = length, torch.device(device)
        z = lambda *shape: torch.zeros(shape, dtype=torch.float32, device=self.device)  # noqa: E731
        self.obs, self.next_obs, self.sample = z(length, obs_dim), z(length, obs_dim), z(length, act_dim)
        self.log_prob, self.value, self.next_value = z(length), z(length), z(length)
        self.reward, self.terminated, self.episode_end = z(length), z(length), z(length)
        self.advantages, self.returns = z(length), z(length)
        self.size = 0

    def clear(self) -> None:
        self.size = 0

    @property
    def full(self) -> bool:
        return self.size == self.length

    def add(self, obs: np.ndarray, sample: np.ndarray | torch.Tensor, log_prob: float, value: float, reward: float,
            next_obs: np.ndarray, terminated: bool, truncated: bool) -> None:
        """One transition; ``next_obs`` is the observation after it (the final one where an episode ended)."""
        i = self.size
        self.obs[i] = torch.as_tensor(obs, dtype=torch.float32)
        self.next_obs[i] = torch.as_tensor(next_obs, dtype=torch.float32)
        self.sample[i] = torch.as_tensor(sample, dtype=torch.float32)
        self.log_prob[i], self.value[i], self.reward[i] = log_prob, value, reward
        self.terminated[i] = float(terminated)
        self.episode_end[i] = float(terminated or truncated)
        self.size += 1

    @torch.no_grad()
    def compute_advantages(self, value_fn: Callable[[torch.Tensor], torch.Tensor], gamma: float,
                           gae_lambda: float) -> None:
        """Fill ``advantages`` and ``returns`` by GAE (:func:`~siac.core.returns.generalized_advantages`),
        with V(s_{t+1}) from ``value_fn`` at each transition's own next observation (the final one where an
        episode was cut)."""
        n = self.size
        self.next_value[:n] = value_fn(self.next_obs[:n])
        self.advantages[:n], self.returns[:n] = generalized_advantages(
            self.reward[:n], self.value[:n], self.next_value[:n], self.terminated[:n], self.episode_end[:n], gamma,
            gae_lambda)

    def minibatches(self, batch_size: int, generator: torch.Generator):
        """Shuffled minibatches covering the rollout once (the last may be smaller)."""
        order = torch.randperm(self.size, generator=generator, device=self.device)
        for start in range(0, self.size, batch_size):
            idx = order[start:start + batch_size]
            yield RolloutBatch(self.obs[idx], self.sample[idx], self.log_prob[idx], self.value[idx],
                               self.advantages[idx], self.returns[idx])

    _FIELDS = ("obs", "next_obs", "sample", "log_prob", "value", "next_value", "reward", "terminated",
               "episode_end", "advantages", "returns")

    def state_dict(self) -> dict:
        return {"size": self.size, **{k: getattr(self, k)[: self.size].cpu().clone() for k in self._FIELDS}}

    def load_state_dict(self, state: dict) -> None:
        n = int(state["size"])
        if n > self.length:
            raise ValueError(f"rollout of {n} transitions does not fit a rollout of length {self.length}")
        for key in self._FIELDS:
            getattr(self, key)[:n] = state[key].to(self.device)
        self.size = n
