"""Updates per second of our SAC and TD3 against Stable-Baselines3's, same networks (256+256 actor and twin
critics), same batch size (256), same process, one thread, on LunarLanderContinuous's sizes (dim s = 8,
dim a = 2). Each side's timing includes its replay sampling: ours ``OffPolicyRun.update_inputs`` (batch and
noise) plus the update, SB3's ``train(gradient_steps=...)``. Repetitions alternate between the two so that
a slower or busier stretch of the machine affects both.

    python benchmarks/baseline_speed.py [--updates 200] [--repeats 7] [--threads 1] [--json out.json]

Not a test: it prints JSON and asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from siac.algos.offpolicy_baselines.sac import SACConfig, SACLearner
from siac.algos.offpolicy_baselines.td3 import TD3Config, TD3Learner
from siac.core.buffer import ReplayBuffer
from siac.core.session import git_commit

OBS, ACT, HIDDEN, BATCH, FILL = 8, 2, (256, 256), 256, 20_000


class SpacesOnly(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(OBS, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(OBS, dtype=np.float32), 0.0, False, False, {}


def random_transitions(seed: int):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((FILL, OBS)).astype(np.float32), rng.uniform(-1, 1, (FILL, ACT)).astype(np.float32),
            rng.standard_normal(FILL).astype(np.float32), rng.standard_normal((FILL, OBS)).astype(np.float32),
            rng.random(FILL) < 0.01)


def ours(algo: str, compile: bool):
    """A function running n of our updates (batch and noise drawn as the loop draws them)."""
    if algo == "sac":
        learner = SACLearner(OBS, ACT, SACConfig(hidden_sizes=HIDDEN, lr=3e-4, target_entropy="neg-dim",
                                                 compile_update=compile), torch.device("cpu"))
    else:
        learner = TD3Learner(OBS, ACT, TD3Config(hidden_sizes=HIDDEN, lr=1e-3, compile_update=compile),
                             torch.device("cpu"))
    buffer = ReplayBuffer(FILL, OBS, ACT)
    for obs, action, reward, next_obs, done in zip(*random_transitions(0), strict=True):
        buffer.add(obs, action, float(reward), next_obs, bool(done))
    generator = torch.Generator().manual_seed(1)

    def run(n: int) -> None:
        for _ in range(n):
            batch = buffer.sample(BATCH, generator)
            learner.metrics(learner.update(batch, learner.update_noise(BATCH, generator)))

    return run


def sb3_side(algo: str):
    import stable_baselines3 as sb3
    from stable_baselines3.common.logger import Logger

    cls = sb3.SAC if algo == "sac" else sb3.TD3
    model = cls("MlpPolicy", SpacesOnly(), learning_rate=3e-4 if algo == "sac" else 1e-3, batch_size=BATCH,
                buffer_size=FILL, learning_starts=0, device="cpu", policy_kwargs=dict(net_arch=list(HIDDEN)), seed=0)
    model.set_logger(Logger(folder=None, output_formats=[]))
    for obs, action, reward, next_obs, done in zip(*random_transitions(0), strict=True):
        model.replay_buffer.add(obs[None], next_obs[None], action[None], np.array([reward]), np.array([done]),
                                [{}])

    def run(n: int) -> None:
        model.train(gradient_steps=n, batch_size=BATCH)

    return run


def rate(run, n: int) -> float:
    start = time.perf_counter()
    run(n)
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=200, help="updates per timed repetition")
    parser.add_argument("--repeats", type=int, default=7, help="alternating repetitions per side")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--compile", action="store_true", help="also time our update with --compile-update")
    parser.add_argument("--json", default=None, help="also write the result to this file")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    import stable_baselines3

    result: dict = {"commit": git_commit(), "torch": torch.__version__,
                    "stable_baselines3": stable_baselines3.__version__,
                    "threads": args.threads, "hidden": list(HIDDEN), "batch_size": BATCH, "obs_dim": OBS,
                    "act_dim": ACT, "updates_per_repeat": args.updates, "repeats": args.repeats,
                    "machine": platform.processor() or platform.machine(), "algorithms": {}}
    for algo in ("sac", "td3"):
        sides = {"ours": ours(algo, False), "sb3": sb3_side(algo)}
        if args.compile:
            sides["ours_compiled"] = ours(algo, True)
        for run in sides.values():
            run(20)  # warm-up (and compilation)
        rates: dict[str, list[float]] = {name: [] for name in sides}
        for _ in range(args.repeats):
            for name, run in sides.items():
                rates[name].append(rate(run, args.updates))
        medians = {name: statistics.median(r) for name, r in rates.items()}
        result["algorithms"][algo] = {
            "updates_per_s_median": {k: round(v, 1) for k, v in medians.items()},
            "updates_per_s_all": {k: [round(x, 1) for x in r] for k, r in rates.items()},
            "ours_over_sb3": round(medians["ours"] / medians["sb3"], 3),
        }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as handle:
            handle.write(text + "\n")


if __name__ == "__main__":
    main()
