"""Helpers for checking our SAC and TD3 updates against Stable-Baselines3's (a reference nobody here wrote):
a small Box environment, parameter copying by name, a fixed batch and recorded gradients."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from siac.core.types import Batch

OBS_DIM, ACT_DIM, HIDDEN, N = 5, 3, (32, 32), 64


class BoxEnv(gym.Env):
    """Spaces only: SB3 needs an environment to build its networks; no test steps it."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT_DIM,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(OBS_DIM, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(OBS_DIM, dtype=np.float32), 0.0, False, False, {}


def make_batch(seed: int, n: int = N) -> Batch:
    g = torch.Generator().manual_seed(seed)
    terminated = (torch.rand(n, generator=g) < 0.2).float()
    return Batch(obs=torch.randn(n, OBS_DIM, generator=g), action=torch.rand(n, ACT_DIM, generator=g) * 2 - 1,
                 reward=torch.randn(n, generator=g), next_obs=torch.randn(n, OBS_DIM, generator=g),
                 terminated=terminated)


def feed_batch(model, batch: Batch) -> None:
    """Make SB3's replay buffer return ``batch`` on its next sample."""
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    samples = ReplayBufferSamples(observations=batch.obs, actions=batch.action, next_observations=batch.next_obs,
                                  dones=batch.terminated[:, None], rewards=batch.reward[:, None])
    model.replay_buffer.sample = lambda batch_size, env=None: samples


def silent_logger(model) -> None:
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))


def copy_into(sb3_module: torch.nn.Module, ours: dict[str, torch.Tensor], rename: dict[str, str]) -> None:
    """Copy our parameters into an SB3 module in place (its optimizers keep their references). ``rename``
    maps our top-level names to SB3's."""
    theirs = dict(sb3_module.named_parameters())
    mapped = {_rename(name, rename): value for name, value in ours.items()}
    assert set(mapped) == set(theirs), (sorted(mapped), sorted(theirs))
    with torch.no_grad():
        for name, value in mapped.items():
            theirs[name].copy_(value)


def assert_same_params(sb3_module: torch.nn.Module, ours: dict[str, torch.Tensor], rename: dict[str, str],
                       rtol: float = 1e-5, atol: float = 1e-6) -> None:
    theirs = dict(sb3_module.named_parameters())
    for name, value in ours.items():
        torch.testing.assert_close(value, theirs[_rename(name, rename)].detach(), rtol=rtol, atol=atol, msg=name)


def _rename(name: str, rename: dict[str, str]) -> str:
    head, _, rest = name.partition(".")
    return f"{rename.get(head, head)}.{rest}"


class GradientRecorder:
    """Wraps an optimizer's ``step`` to record its parameters' gradients at the moment of the step."""

    def __init__(self, optimizer: torch.optim.Optimizer):
        self.grads: list[list[torch.Tensor]] = []
        step = optimizer.step

        def recording_step(*args, **kwargs):
            self.grads.append([p.grad.clone() for group in optimizer.param_groups for p in group["params"]])
            return step(*args, **kwargs)

        optimizer.step = recording_step


def assert_same_grads(theirs: list[torch.Tensor], ours: list[torch.Tensor], rtol=1e-4, atol=1e-6) -> None:
    assert len(theirs) == len(ours)
    for i, (t, o) in enumerate(zip(theirs, ours, strict=True)):
        torch.testing.assert_close(o.reshape(t.shape), t, rtol=rtol, atol=atol, msg=f"gradient {i}")
