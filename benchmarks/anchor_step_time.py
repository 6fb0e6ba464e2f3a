"""Time of one environment step plus its update for SB3's SAC and sb3-contrib's CrossQ and TQC, built by
the anchor adapter with the zoo's settings for the task (one thread, this machine), so that a comparison
can size its runs. Each algorithm first fills its replay buffer for the zoo's learning_starts samplings
(not timed), then the next ``--steps`` steps (each a sampling and, with the zoo's train_freq = 1, one
update) are timed with SB3's own learn loop, no evaluation.

    PYTHONPATH=$PWD OMP_NUM_THREADS=1 python benchmarks/anchor_step_time.py --env LunarLanderContinuous-v3
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch

from siac.anchors.extras import versions
from siac.core.session import git_commit
from siac.run import RunSpec, build_agents


def time_steps(algo: str, env: str, steps: int, seed: int) -> dict:
    spec = RunSpec(env=env, algo=algo, preset="zoo", seed=seed, total_steps=10**9, progress=False)
    agent = build_agents([spec])[0]
    try:
        model = agent.model
        warmup = int(model.learning_starts)
        model.learn(warmup, reset_num_timesteps=True)
        start = time.perf_counter()
        model.learn(steps, reset_num_timesteps=False)
        elapsed = time.perf_counter() - start
        return {"algo": algo, "learning_starts": warmup, "steps": steps, "seconds": round(elapsed, 2),
                "ms_per_step": round(1000 * elapsed / steps, 2), "trainable_params": agent.trainable_params,
                "hyperparameters": agent.hyperparameters}
    finally:
        agent.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--algos", default="sb3-sac,sb3-crossq,sb3-tqc")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = [time_steps(a, args.env, args.steps, args.seed) for a in args.algos.split(",")]
    base = next((r for r in results if r["algo"] == "sb3-sac"), None)
    for r in results:
        ratio = f", {r['ms_per_step'] / base['ms_per_step']:.2f}x SAC" if base else ""
        print(f"{r['algo']:<11} {r['ms_per_step']:7.2f} ms/step ({r['steps']} steps after {r['learning_starts']} "
              f"warm-up, {r['trainable_params']:,} parameters{ratio})")
    print(json.dumps({"env": args.env, "commit": git_commit(), "machine": platform.processor() or platform.machine(),
                      "threads": torch.get_num_threads(), "versions": versions(), "results": results}, indent=1))


if __name__ == "__main__":
    main()
