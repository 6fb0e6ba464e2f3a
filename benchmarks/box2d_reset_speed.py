"""What siac.core.box2d_shapes costs: LunarLanderContinuous is reset in blocks, alternating pybox2d's own
``b2FixtureDef.shape`` setter and the fixed one from block to block in one process, and the time per reset is
compared between the two. A reset is where the fix runs (the lander, its legs and the terrain are built
there); an environment step never builds a fixture, so it costs nothing there.

    SIAC_BOX2D_SHAPE_FIX=0 python benchmarks/box2d_reset_speed.py [--blocks 20] [--resets 500] [--json out.json]

(``SIAC_BOX2D_SHAPE_FIX=0`` keeps ``make_env`` from putting the fix in place itself.) Not a test: it prints
measurements and asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import Box2D
import numpy as np
from env_speed import cpu_model

from siac.core import box2d_shapes
from siac.core.envs import TASKS, make_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--blocks", type=int, default=20, help="timed blocks (half with each setter)")
    parser.add_argument("--resets", type=int, default=500, help="resets per block")
    parser.add_argument("--json", help="write the measurements here")
    args = parser.parse_args()
    if os.environ.get(box2d_shapes.DISABLE_VARIABLE) != "0":
        parser.error(f"run with {box2d_shapes.DISABLE_VARIABLE}=0 so that make_env leaves the setter alone")
    env = make_env(TASKS["LunarLanderContinuous"])
    env.reset(seed=0)
    original = Box2D.b2FixtureDef.shape
    os.environ[box2d_shapes.DISABLE_VARIABLE] = "1"
    box2d_shapes.own_fixture_shapes()
    setters = {"pybox2d's setter": original, "fixed setter": Box2D.b2FixtureDef.shape}
    for _ in range(args.resets):  # warm-up
        env.reset()
    per_reset_us: dict[str, list[float]] = {name: [] for name in setters}
    for block in range(args.blocks):
        name = list(setters)[block % 2]
        Box2D.b2FixtureDef.shape = setters[name]
        start = time.perf_counter()
        for _ in range(args.resets):
            env.reset()
        per_reset_us[name].append((time.perf_counter() - start) / args.resets * 1e6)
    env.close()
    medians = {name: float(np.median(times)) for name, times in per_reset_us.items()}
    ratio = medians["fixed setter"] / medians["pybox2d's setter"]
    for name, times in per_reset_us.items():
        print(f"{name:>17}: median {medians[name]:.1f} us per reset (blocks {min(times):.1f}-{max(times):.1f})")
    print(f"fixed / pybox2d's: {ratio:.3f}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"cpu": cpu_model(), "blocks": args.blocks, "resets_per_block": args.resets,
                       "per_reset_us": per_reset_us, "median_us": medians, "ratio_fixed_to_original": ratio},
                      handle, indent=1)


if __name__ == "__main__":
    main()
