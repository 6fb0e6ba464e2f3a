"""The cost of mixed exploration's helper: wall-clock of one round with and without it, of one fit to phi*,
and peak memory, on LunarLanderContinuous with the paper preset.

    python benchmarks/helper_cost.py [--threads 1] [--rounds 2] [--json out.json]

Each variant runs in its own process so that its peak resident memory is its own. Not a test.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time


def run_variant(helper: bool, rounds: int, threads: int) -> dict:
    import torch

    from siac import SIAC, preset

    torch.set_num_threads(threads)
    agent = SIAC("LunarLanderContinuous-v3", preset("l5" if helper else "l5-no-mixed"), seed=100, progress=False,
                 eval_every=10**9, eval_episodes=1)  # learn() ends with one evaluation: keep it cheap
    agent.learn(agent.config.warmup_steps + agent.config.round_steps)  # warm-up and one round
    result: dict = {"helper": helper}
    if helper:
        start = time.perf_counter()
        agent.helper.fit(agent.net, agent.rounds.best_params, agent.learner.alpha, agent.buffer,
                         agent.rounds.helper_generator)
        result["fit_s"] = time.perf_counter() - start
        result["fit_kl"] = agent.helper.last_fit["fit_kl"]
        agent.helper.enabled = True
        agent.config.kappa = 1e-12  # keep R just below R* so that the helper stays on for the timed rounds
        agent.rounds.best_exploration_reward = float("inf")
    start_steps = agent.env_steps
    start = time.perf_counter()
    for _ in range(rounds):
        agent.learn(agent.env_steps + agent.config.round_steps * (2 if helper else 1))
    result["round_s"] = (time.perf_counter() - start) / rounds
    result["samplings_per_round"] = (agent.env_steps - start_steps) / rounds
    result["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    agent.close()
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--json", default=None, help="also write the results to this file")
    parser.add_argument("--variant", choices=["with", "without"], help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.variant:
        print(json.dumps(run_variant(args.variant == "with", args.rounds, args.threads)))
        return
    results = []
    for variant in ("without", "with"):
        out = subprocess.run([sys.executable, __file__, "--variant", variant, "--threads", str(args.threads),
                              "--rounds", str(args.rounds)], capture_output=True, text=True, check=True)
        results.append(json.loads(out.stdout.strip().splitlines()[-1]))
    without, with_helper = results
    print(f"round without helper: {without['round_s']:.1f} s ({without['samplings_per_round']:.0f} samplings), "
          f"peak memory {without['peak_rss_mib']:.0f} MiB")
    print(f"round with helper on: {with_helper['round_s']:.1f} s ({with_helper['samplings_per_round']:.0f} samplings), "
          f"peak memory {with_helper['peak_rss_mib']:.0f} MiB; ratio {with_helper['round_s'] / without['round_s']:.2f}")
    print(f"one fit to phi*: {with_helper['fit_s']:.1f} s (held-out KL {with_helper['fit_kl']:.4f} nats)")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"without": without, "with": with_helper}, handle, indent=2)


if __name__ == "__main__":
    main()
