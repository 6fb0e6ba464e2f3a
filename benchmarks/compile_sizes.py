"""When the compiled update (``--compile-update``) compiles again: the time of SIAC's compiled gradient
computation at each of a run of minibatch sizes, for one seed and for several seeds updated together
(``--seeds``), with the number of graphs compiled so far after each size.

    python benchmarks/compile_sizes.py [--seeds 4] [--sizes 128-140] [--width 256] [--threads 1] [--json out.json]

The growth schedule enlarges the minibatch as the buffer fills (N = 128 to about 146 over 150,000 samplings on
LunarLanderContinuous), so every size a run meets is listed. For each size it times the first call (which
includes any compilation) and the median of five more calls on the same shapes. ``--mark-dynamic`` marks the minibatch
dimension of the several-seed inputs dynamic (``torch._dynamo.mark_dynamic``) to ask for one graph for all
sizes; under ``torch.func.vmap`` that dimension is specialised, and the script reports the error it raises.
Not a test: it prints measurements, it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import torch
import torch._dynamo
from env_speed import finish_record, machine_record
from torch._dynamo.utils import counters

from siac.algos.siac.learner import SIACLearner, UpdateHyper
from siac.algos.siac.networks import IntegratedNetwork
from siac.core.types import Batch

OBS, ACT = 8, 2  # LunarLanderContinuous


def parse_sizes(text: str) -> list[int]:
    """'128-140' -> 128, ..., 140; '128,146' -> 128, 146."""
    sizes: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        sizes.extend(range(int(low), int(high or low) + 1))
    if not sizes or min(sizes) < 1:
        raise SystemExit(f"--sizes {text!r}: expected positive sizes like 128-140 or 128,146")
    return sizes


def learners(seeds: int, width: int) -> list[SIACLearner]:
    hp = UpdateHyper(gamma=0.99, tau=0.5, polyak=5e-4, target_entropy=0.69)
    out = []
    for seed in range(seeds):
        torch.manual_seed(seed)
        out.append(SIACLearner(IntegratedNetwork(OBS, ACT, width=width), lr=1e-4, shared_lr_scale=0.5,
                               initial_alpha=1.0, hp=hp, compile=True))
    return out


def batch(n: int, seeds: int | None, generator: torch.Generator) -> tuple[Batch, torch.Tensor]:
    """A random minibatch of n transitions and the update's noise, with a leading seed dimension if ``seeds``."""
    lead = () if seeds is None else (seeds,)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(*lead, *shape, generator=generator)

    b = Batch(randn(n, OBS), randn(n, ACT).tanh(), randn(n), randn(n, OBS), torch.zeros(*lead, n))
    noise = randn(2, n, ACT)
    return b, noise


def measure(seeds: int, sizes: list[int], width: int, mark_dynamic: bool) -> dict:
    torch._dynamo.reset()
    counters.clear()
    group = learners(seeds, width)
    if seeds == 1:
        learner = group[0]
        update, lead = learner.update, None
    else:
        many = group[0].group(group)
        update, lead = many.update, seeds
    generator = torch.Generator().manual_seed(0)
    rows = []
    for n in sizes:
        b, noise = batch(n, lead, generator)
        if mark_dynamic and lead is not None:
            for t in b:
                torch._dynamo.mark_dynamic(t, 1)
            torch._dynamo.mark_dynamic(noise, 2)
        try:
            start = time.perf_counter()
            update(b, noise)
            first = time.perf_counter() - start
        except Exception as error:  # noqa: BLE001 - the benchmark reports what compilation raised
            rows.append({"batch_size": n, "error": f"{type(error).__name__}: {str(error).splitlines()[0]}"})
            break
        again = []
        for _ in range(5):
            start = time.perf_counter()
            update(b, noise)
            again.append(time.perf_counter() - start)
        rows.append({"batch_size": n, "first_call_s": first, "median_call_s": statistics.median(again),
                     "graphs_compiled": int(counters["stats"]["unique_graphs"])})
    return {"seeds": seeds, "mark_dynamic": mark_dynamic, "sizes": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=4, help="seeds updated together in the several-seed case")
    parser.add_argument("--sizes", default="128-140", help="minibatch sizes, e.g. 128-140 or 128,129,146")
    parser.add_argument("--width", type=int, default=256, help="network width m (256: Table III)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--mark-dynamic", action="store_true", help="also try the sizes marked dynamic")
    parser.add_argument("--json", help="write the measurements here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sizes = parse_sizes(args.sizes)
    load_before = os.getloadavg()
    cases = [(1, False), (args.seeds, False)] + ([(args.seeds, True)] if args.mark_dynamic else [])
    results = []
    for seeds, mark in cases:
        result = measure(seeds, sizes, args.width, mark)
        results.append(result)
        print(f"{seeds} seed(s){', sizes marked dynamic' if mark else ''}:")
        for row in result["sizes"]:
            if "error" in row:
                print(f"  N = {row['batch_size']}: {row['error']}")
            else:
                print(f"  N = {row['batch_size']}: first call {row['first_call_s']:7.2f} s, again "
                      f"{1000 * row['median_call_s']:7.1f} ms, graphs compiled so far {row['graphs_compiled']}")
    record = {**machine_record(load_before), "torch": torch.__version__, "width": args.width,
              "threads": args.threads, "recompile_limit": torch._dynamo.config.recompile_limit, "results": results}
    finish_record(record, Path(args.json) if args.json else None)


if __name__ == "__main__":
    main()
