"""What siac.core.allocator's fixed mmap threshold costs in training speed: one SIAC agent (preset l5, the
paper's width) trains round after round in one process, alternating glibc's mmap threshold between the
fixed 128 KiB and 32 MiB (the ceiling glibc's own adjustment moves it to) from one round to the next, and
the wall time of each round is compared between the two settings.

    SIAC_MALLOC_TUNING=0 python benchmarks/allocator_speed.py [--rounds 12] [--iterations 200] [--json out.json]

(``SIAC_MALLOC_TUNING=0`` keeps the training session from fixing the threshold itself.) Not a test: it
prints measurements and asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch
from env_speed import cpu_model

from siac import SIAC, preset
from siac.core import allocator

SETTINGS = {"fixed 128 KiB": allocator.MMAP_THRESHOLD_BYTES, "32 MiB": 32 * 2**20}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=12, help="timed rounds (half under each setting)")
    parser.add_argument("--iterations", type=int, default=200, help="K0, the updates of a round")
    parser.add_argument("--json", help="write the measurements here")
    args = parser.parse_args()
    if os.environ.get(allocator.DISABLE_VARIABLE) != "0":
        parser.error(f"run with {allocator.DISABLE_VARIABLE}=0 so that training leaves the threshold alone")
    torch.set_num_threads(1)
    config = preset("l5", iterations=args.iterations, mixed_exploration=False)
    agent = SIAC("LunarLanderContinuous-v3", config, seed=100, progress=False)
    steps = config.warmup_steps + config.round_steps
    agent.learn(steps)  # the warm-up and one untimed round
    times: dict[str, list[float]] = {name: [] for name in SETTINGS}
    for i in range(args.rounds):
        name = list(SETTINGS)[i % 2]
        if not allocator.set_mmap_threshold(SETTINGS[name]):
            parser.error("needs glibc")
        steps += config.round_steps
        start = time.perf_counter()
        agent.learn(steps)
        times[name].append(time.perf_counter() - start)
    medians = {name: float(np.median(t)) for name, t in times.items()}
    ratio = medians["fixed 128 KiB"] / medians["32 MiB"]
    for name, t in times.items():
        print(f"{name:>14}: median {medians[name]:.2f} s per round over {len(t)} rounds "
              f"({', '.join(f'{x:.2f}' for x in t)})")
    print(f"fixed threshold / 32 MiB: {ratio:.3f} (above 1: the fixed threshold is slower)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"cpu": cpu_model(), "torch": torch.__version__, "iterations": args.iterations,
                       "round_seconds": times, "median_s": medians, "ratio_fixed_to_32mib": ratio,
                       "load_average_at_end": list(os.getloadavg())}, f, indent=2)


if __name__ == "__main__":
    main()
