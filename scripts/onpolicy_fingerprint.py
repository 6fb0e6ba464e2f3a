"""Bitwise fingerprints of the on-policy code paths: PPO (three variants) and SIAC's mixed-exploration helper.

Each line is a SHA-256 over the final parameters (and a few outputs) of a short, fixed, one-thread run. A
refactor that must not change what PPO or the helper computes (the same numbers, the same random draws in
the same order) leaves every line the same on the same machine and PyTorch build.

    OMP_NUM_THREADS=1 python scripts/onpolicy_fingerprint.py
"""

from __future__ import annotations

import hashlib

import numpy as np
import torch


def digest(*parts) -> str:
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, torch.nn.Module):
            part = part.state_dict()
        if isinstance(part, dict):
            for key, value in part.items():
                h.update(key.encode())
                h.update(np.ascontiguousarray(torch.as_tensor(value).detach().cpu().numpy()).tobytes())
        else:
            h.update(np.ascontiguousarray(np.asarray(part)).tobytes())
    return h.hexdigest()[:16]


def ppo_runs() -> dict[str, str]:
    from siac.algos.ppo import PPO, PPOConfig

    variants = {
        "ppo gaussian": dict(),
        "ppo tanh-gaussian/state": dict(policy="tanh-gaussian", log_std="state", activation="tanh"),
        "a2c gaussian": dict(algorithm="a2c", epochs=1),
    }
    out = {}
    obs = np.random.default_rng(7).normal(size=(16, 3)).astype(np.float32)
    for name, overrides in variants.items():
        cfg = PPOConfig(**{**dict(hidden_sizes=(64, 64), rollout_steps=1024, batch_size=64, epochs=4), **overrides})
        agent = PPO("Pendulum-v1", cfg, seed=3, progress=False)
        agent.learn(3000)
        out[name] = digest(agent.policy, agent.value_fn, agent.predict(obs, deterministic=False),
                           agent.predict(obs), [agent.loop.gradient_steps])
        agent.close()
    return out


def helper_runs() -> dict[str, str]:
    from siac import SIAC, preset
    from siac.algos.siac.helper import HelperSettings, MixedExplorationHelper
    from siac.algos.siac.networks import IntegratedNetwork
    from siac.core.buffer import ReplayBuffer
    from siac.core.envs import make_env, resolve_task
    from siac.core.loop import ActionScaler, EnvRunner

    out = {}
    # The helper on its own: fit to a phi*, explore, update (as tests/algos/test_siac_helper.py builds it).
    env = make_env(resolve_task("Pendulum-v1"))
    runner = EnvRunner(env, 0, ActionScaler(env.action_space))
    helper = MixedExplorationHelper(3, 1, runner, HelperSettings(hidden_sizes=(64, 64), fit_steps=100,
                                                                 value_samples=2, buffer_size=512),
                                    torch.device("cpu"), init_seed=0)
    torch.manual_seed(0)
    net = IntegratedNetwork(3, 1, width=64)
    best = {k: v.clone() for k, v in net.state_dict().items()}
    buffer = ReplayBuffer(4096, 3, 1)
    rng = np.random.default_rng(0)
    for _ in range(4096):
        theta, omega = rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8)
        obs = np.array([np.cos(theta), np.sin(theta), omega], dtype=np.float32)
        buffer.add(obs, np.zeros(1), 0.0, obs, False)
    gen = torch.Generator().manual_seed(0)
    fit = helper.fit(net, best, alpha=0.2, buffer=buffer, generator=gen)
    out["helper fit"] = digest(helper.policy, helper.value_fn, [fit["fit_kl"], fit["fit_value_loss"]])
    helper.start_round(reset_seed=11)
    rewards = [helper.step(gen).reward for _ in range(700)]  # past the end of D_on (512)
    terms = helper.update(gen, batch_size=48)
    out["helper step+update"] = digest(helper.policy, helper.value_fn, helper.on_policy_buffer.state_dict(),
                                       rewards, [terms[k] for k in sorted(terms)])
    # Inside SIAC, the helper switched on (kappa = 1, as the tiny L5 tests do).
    cfg = preset("l5", width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16, buffer_size=4096,
                 kappa=1.0, helper_hidden_sizes=(32, 32), helper_fit_steps=20, helper_buffer_size=64)
    agent = SIAC("Pendulum-v1", cfg, seed=0, eval_every=10_000, eval_episodes=1, progress=False)
    agent.learn(900)
    out["siac l5 with helper"] = digest(agent.net, agent.helper.policy, agent.helper.value_fn,
                                        [agent.helper.samples, agent.helper.fits, agent.helper.rounds_enabled])
    agent.close()
    return out


def main() -> None:
    torch.set_num_threads(1)
    for name, value in {**ppo_runs(), **helper_runs()}.items():
        print(f"{name:28s} {value}")


if __name__ == "__main__":
    main()
