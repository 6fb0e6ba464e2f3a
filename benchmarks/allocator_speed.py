"""What glibc's mmap threshold fixed at 128 KiB (``SIAC_MALLOC_TUNING=flat``, siac.core.allocator) costs in
training speed against the default ``trim``: the same agent trains in fresh processes that alternate the two
settings, and the CPU time (user and system) of the same samplings after the warm-up is compared. The cost
of a low threshold is the kernel's: it maps, zeroes and unmaps the pages of every large tensor each time one
is made, so system time shows it where wall time on a busy machine would blur it. Each setting needs its own
process: switched inside one, the heap already holds free blocks of the right sizes and serves the tensors
from them whatever the threshold.

    python benchmarks/allocator_speed.py [--algo siac] [--preset l5] [--set KEY=VALUE ...] \\
        [--pairs 2] [--steps 1000] [--json out.json]

Not a test: it prints measurements and asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
import yaml
from env_speed import cpu_model

from siac.core import allocator

SETTINGS = ("flat", "trim")


def parse_set(text: str) -> tuple[str, object]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"--set takes KEY=VALUE, got {text!r}")
    return key, yaml.safe_load(value)


def warmup_of(agent) -> int:
    """The samplings before an agent's first update: its configuration's warm-up, or SB3's learning_starts."""
    config = getattr(agent, "config", None)
    for value in (getattr(config, "warmup_steps", None), getattr(config, "learning_starts", None),
                  getattr(agent, "hyperparameters", {}).get("learning_starts")):
        if isinstance(value, int):
            return value
    return 0


def child(args: argparse.Namespace, overrides: dict) -> None:
    """Train past the warm-up and one untimed stretch of ``--steps``, then time ``--steps`` more."""
    from siac.run import RunSpec, build_agents

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as out:
        spec = RunSpec(env=args.env, algo=args.algo, preset=args.preset, overrides=overrides, seed=100,
                       total_steps=10**9, eval_every=10**9, eval_episodes=1, checkpoint_every=10**9,
                       progress=False, out=Path(out) / "run")
        usage = timed_training(build_agents([spec])[0], args.steps)
    print(json.dumps({"mode": allocator.mode(), **usage}))


def timed_training(agent, steps: int) -> dict[str, float]:
    """Train ``agent`` past its warm-up and ``steps`` untimed samplings; the CPU use of ``steps`` more."""
    untimed = warmup_of(agent) + steps
    agent.learn(untimed)
    before = resource.getrusage(resource.RUSAGE_SELF)
    agent.learn(untimed + steps)
    after = resource.getrusage(resource.RUSAGE_SELF)
    agent.close()
    return {"user_s": after.ru_utime - before.ru_utime, "system_s": after.ru_stime - before.ru_stime,
            "minor_faults": after.ru_minflt - before.ru_minflt}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", default="siac", help="any algorithm siac train takes (default siac)")
    parser.add_argument("--preset", default="l5", help="its preset (default l5)")
    parser.add_argument("--set", type=parse_set, action="append", default=[], metavar="KEY=VALUE",
                        help="a field override, e.g. learning_starts=1000 (repeatable)")
    parser.add_argument("--env", default="LunarLanderContinuous-v3")
    parser.add_argument("--pairs", type=int, default=2, help="processes per setting, alternating")
    parser.add_argument("--steps", type=int, default=1000, help="samplings timed in each process")
    parser.add_argument("--json", help="write the measurements here")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    overrides = dict(args.set)
    if args.child:
        child(args, overrides)
        return
    runs: dict[str, list[dict]] = {mode: [] for mode in SETTINGS}
    for i in range(2 * args.pairs):
        mode = SETTINGS[i % 2]
        env = {**os.environ, allocator.TUNING_VARIABLE: mode, "OMP_NUM_THREADS": "1"}
        done = subprocess.run([sys.executable, __file__, *sys.argv[1:], "--child"], env=env,
                              capture_output=True, text=True, cwd=Path(__file__).parent)
        if done.returncode != 0:
            sys.exit(f"the {mode} process failed:\n{done.stderr[-3000:]}")
        runs[mode].append(json.loads(done.stdout.strip().splitlines()[-1]))
        r = runs[mode][-1]
        print(f"{mode}: user {r['user_s']:.1f} s, system {r['system_s']:.1f} s, {r['minor_faults']:,} page faults")
    cpu = {mode: [r["user_s"] + r["system_s"] for r in rs] for mode, rs in runs.items()}
    medians = {mode: float(np.median(t)) for mode, t in cpu.items()}
    ratio = medians["flat"] / medians["trim"]
    print(f"{args.algo} ({args.preset}, {overrides}), {args.steps:,} samplings timed per process: "
          f"CPU s flat {medians['flat']:.1f}, trim {medians['trim']:.1f}; flat / trim {ratio:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"algo": args.algo, "preset": args.preset, "overrides": overrides, "env": args.env,
                       "steps": args.steps, "cpu": cpu_model(), "torch": torch.__version__, "runs": runs,
                       "median_cpu_s": medians, "ratio_flat_to_trim": ratio,
                       "load_average_at_end": list(os.getloadavg())}, f, indent=2)


if __name__ == "__main__":
    main()
