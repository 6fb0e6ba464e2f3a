"""Where a long run's memory goes: continue a SIAC run from its checkpoint in this process, in steps of
``--chunk`` samplings, and after each step print the resident memory, glibc's heap (bytes in use, free
bytes inside it, mapped blocks; ``mallinfo2``), the Python objects gc tracks and the live tensors.

    python benchmarks/heap_readings.py CHECKPOINT [--chunk 20000] [--chunks 4] [--no-eval]

CHECKPOINT is a run's ``checkpoints/last.pt`` (e.g. the soak run's, ``runs/soak/run/checkpoints/last.pt``);
the run directory is not touched. ``SIAC_MALLOC_TUNING=0`` leaves glibc's allocator as it is (the code
before siac.core.allocator); ``MALLOC_MMAP_THRESHOLD_=131072`` is glibc's own way to fix the threshold.
Linux with glibc 2.33 or later. Not a test: it prints readings and asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import gc
import time

from siac import SIAC
from siac.core.allocator import heap_info


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--chunk", type=int, default=20_000, help="samplings between two readings")
    parser.add_argument("--chunks", type=int, default=4, help="readings")
    parser.add_argument("--no-eval", action="store_true", help="no evaluations while continuing")
    args = parser.parse_args()
    agent = SIAC.load(args.checkpoint, progress=False)
    if args.no_eval:
        agent.ctx.clock.next_eval_at = 2**62
    print(f"loaded at {agent.env_steps:,} samplings: resident {rss_mib():.1f} MiB", flush=True)
    start, steps = time.perf_counter(), agent.env_steps
    for _ in range(args.chunks):
        steps += args.chunk
        agent.learn(steps)
        gc.collect()
        heap, kinds = heap_info(), collections.Counter(type(o).__name__ for o in gc.get_objects())
        print(f"{agent.env_steps:,}: resident {rss_mib():.1f} MiB; heap {heap.arena / 2**20:.1f}, in use "
              f"{heap.uordblks / 2**20:.1f}, free {heap.fordblks / 2**20:.1f}, mapped {heap.hblkhd / 2**20:.1f} MiB; "
              f"{sum(kinds.values()):,} objects, {kinds['Tensor']} tensors; {time.perf_counter() - start:.0f} s",
              flush=True)


if __name__ == "__main__":
    main()
