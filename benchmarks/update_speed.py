"""Speed of SIAC on this machine: updates/s, FLOPs and GFLOP/s of one update, the same GEMMs as bare
``torch.mm`` calls, the update under each execution option (bf16 autocast, torch.compile), acting +
environment steps/s, aggregate training steps/s for several seeds in one process, and the projected wall
time of one LunarLander seed.

    python benchmarks/update_speed.py [--threads 1] [--updates 100] [--json out.json]

Not a test: it prints measurements, it asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import time
from collections.abc import Callable

import numpy as np
import torch
from throughput import training_rate
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from siac.algos.siac.agent import SIAC
from siac.algos.siac.config import preset
from siac.algos.siac.learner import SIACLearner, UpdateHyper
from siac.algos.siac.networks import IntegratedNetwork
from siac.algos.siac.schedule import growth_schedule
from siac.core.types import Batch

OBS, ACT = 8, 2  # LunarLanderContinuous


def linear_macs(net: IntegratedNetwork, path: str) -> int:
    """Multiply-accumulates per sample of one forward path, summed over its Linear layers."""
    macs = 0

    def hook(module, inputs, output):
        nonlocal macs
        macs += module.in_features * module.out_features

    handles = [m.register_forward_hook(hook) for m in net.modules() if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        obs, act = torch.zeros(1, OBS), torch.zeros(1, ACT)
        code = net.encode_state(obs)
        macs = 0
        if path == "encode_state":
            net.encode_state(obs)
        elif path == "policy_from_code":
            net.policy_from_code(code)
        elif path == "q_from_code":
            net.q_from_code(code, act)
    for h in handles:
        h.remove()
    return macs


def analytic_flops(net: IntegratedNetwork, batch_size: int) -> dict[str, float]:
    """FLOPs of one update from the network's layer sizes (2 FLOPs per multiply-accumulate).

    target (no grad):       S + P + Q forward                     -> 1x
    online critic + actor:  S + Q + P forward, backward to weights -> 3x (forward, input grad, weight grad)
    frozen critic in J:     Q forward, backward to its input only  -> 2x
    """
    s, p, q = (linear_macs(net, k) for k in ("encode_state", "policy_from_code", "q_from_code"))
    per_sample = (s + p + q) + 3 * (s + q + p) + 2 * q
    return {"S": s, "P": p, "Q": q, "macs_per_sample": per_sample, "flops": 2.0 * per_sample * batch_size}


class GemmRecorder(TorchDispatchMode):
    """Records the shapes of every matrix multiply an update performs."""

    def __init__(self):
        super().__init__()
        self.calls: list[tuple[int, int, int]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func.overloadpacket.__name__
        if name == "mm":
            a, b = args[0], args[1]
            self.calls.append((a.shape[0], a.shape[1], b.shape[1]))
        elif name == "addmm":
            a, b = args[1], args[2]
            self.calls.append((a.shape[0], a.shape[1], b.shape[1]))
        return func(*args, **(kwargs or {}))


def make_learner(**options) -> tuple[IntegratedNetwork, SIACLearner]:
    torch.manual_seed(0)
    net = IntegratedNetwork(OBS, ACT)
    cfg = preset("l5-no-mixed")
    learner = SIACLearner(net, lr=cfg.lr, shared_lr_scale=cfg.shared_lr_scale, initial_alpha=1.0,
                          hp=UpdateHyper(cfg.gamma, cfg.tau, cfg.polyak, math.log(ACT)), **options)
    return net, learner


def alternate(timers: dict[str, Callable[[], None]], calls: int, block: int = 5) -> dict[str, float]:
    """Seconds per call of each timer, measured in alternating blocks of ``block`` calls after one warm-up
    call each, so that a change in the machine's load during the measurement affects every timer alike."""
    for fn in timers.values():
        fn()
    elapsed = dict.fromkeys(timers, 0.0)
    blocks = max(1, calls // block)
    for _ in range(blocks):
        for name, fn in timers.items():
            start = time.perf_counter()
            for _ in range(block):
                fn()
            elapsed[name] += time.perf_counter() - start
    return {name: total / (blocks * block) for name, total in elapsed.items()}


EXECUTION_OPTIONS = {
    "fp32 eager": {},
    "bf16 autocast": {"precision": "bf16"},
    "fp32 compiled": {"compile": True},
    "bf16 compiled": {"compile": True, "precision": "bf16"},
}


def execution_rates(updates: int, names: list[str]) -> dict[str, dict]:
    """updates/s of the update under each execution option at N=128 and N=256, timed in alternation in this
    process; the first call of each (which compiles) is reported separately."""
    gen = torch.Generator().manual_seed(1)
    inputs = {n: (random_batch(n, gen), torch.randn(2, n, ACT, generator=gen)) for n in (128, 256)}
    learners, results = {}, {}
    for name in names:
        learners[name] = make_learner(**EXECUTION_OPTIONS[name])[1]
        results[name] = {}
        for n, (batch, noise) in inputs.items():
            start = time.perf_counter()
            learners[name].update(batch, noise)
            results[name][f"first_update_s_N{n}"] = time.perf_counter() - start
    for n, (batch, noise) in inputs.items():
        seconds = alternate({name: (lambda lr=learner, b=batch, e=noise: lr.update(b, e))
                             for name, learner in learners.items()}, updates)
        for name in names:
            results[name][n] = 1.0 / seconds[name]
    return results


def random_batch(n: int, gen: torch.Generator) -> Batch:
    return Batch(torch.randn(n, OBS, generator=gen), torch.rand(n, ACT, generator=gen) * 2 - 1,
                 torch.randn(n, generator=gen), torch.randn(n, OBS, generator=gen), torch.zeros(n))


def update_and_gemm_rates(learner: SIACLearner, n: int, calls: list[tuple[int, int, int]], updates: int):
    """(updates/s, bare-GEMM updates/s): the update on minibatches that change every call, as in training,
    and the same GEMMs as torch.mm on preallocated operands. Each is timed in long runs of consecutive calls
    (the steady state of training), alternating between the two four times."""
    gen = torch.Generator().manual_seed(0)
    inputs = [(random_batch(n, gen), torch.randn(2, n, ACT, generator=gen)) for _ in range(8)]
    operands = [(torch.randn(m, k), torch.randn(k, n_), torch.empty(m, n_)) for m, k, n_ in calls]
    counter = itertools.count()

    def update():
        batch, noise = inputs[next(counter) % len(inputs)]
        learner.update(batch, noise)

    def gemms():
        for a, b, out in operands:
            torch.mm(a, b, out=out)

    seconds = alternate({"update": update, "gemms": gemms}, updates, block=max(1, updates // 4))
    return 1.0 / seconds["update"], 1.0 / seconds["gemms"]


def seed_group_rates(n: int, updates: int, groups: tuple[int, ...]) -> dict[int, dict[str, float]]:
    """Aggregate seed-updates/s of S seeds updated by one vectorised call, against S sequential updates,
    timed in alternation."""
    results = {}
    for seeds in groups:
        learners = []
        for s in range(seeds):
            torch.manual_seed(s)
            learners.append(make_learner()[1])
        gen = torch.Generator().manual_seed(2)
        batch, noise = random_batch(n, gen), torch.randn(2, n, ACT, generator=gen)
        group = learners[0].group(learners)
        many = Batch(*(x.expand(seeds, *x.shape).contiguous() for x in batch))
        many_noise = noise.expand(seeds, *noise.shape).contiguous()

        def sequential(learners=learners, batch=batch, noise=noise):
            for learner in learners:
                learner.update(batch, noise)

        def batched(group=group, many=many, many_noise=many_noise):
            group.update(many, many_noise)

        seconds = alternate({"sequential": sequential, "batched": batched}, updates)
        results[seeds] = {"sequential_seed_updates_per_s": seeds / seconds["sequential"],
                          "batched_seed_updates_per_s": seeds / seconds["batched"]}
    return results


def acting_rate(steps: int) -> dict[str, float]:
    """Environment steps/s of the exploration phase: one observation -> one action -> env.step -> buffer."""
    agent = SIAC("LunarLanderContinuous-v3", preset("l5-no-mixed"), seed=100, progress=False)
    runner = agent.run.runner
    start = time.perf_counter()
    policy_time = 0.0
    for _ in range(steps):
        t0 = time.perf_counter()
        action = agent.run.act()
        policy_time += time.perf_counter() - t0
        transition = runner.step(action)
        agent.buffer.add(transition.obs, transition.action, transition.reward, transition.next_obs,
                         transition.terminated)
    total = time.perf_counter() - start
    agent.close()
    return {"steps_per_s": steps / total, "policy_s_per_step": policy_time / steps}


def project_lunarlander(rates: dict[int, float], explore_steps_per_s: float, total: int = 300_000) -> dict:
    """Wall time of one LunarLander seed to ``total`` samplings under the paper preset's schedule,
    interpolating updates/s between the measured batch sizes (time per update linear in N)."""
    cfg = preset("l5-no-mixed")
    n_lo, n_hi = min(rates), max(rates)
    t_lo, t_hi = 1 / rates[n_lo], 1 / rates[n_hi]
    update_time, steps, updates = 0.0, cfg.warmup_steps, 0
    while steps < total:
        steps += min(cfg.round_steps, total - steps)
        _, k, n = growth_schedule(min(steps, cfg.buffer_size), cfg.buffer_size, cfg.iterations, cfg.batch_size)
        update_time += k * (t_lo + (t_hi - t_lo) * (n - n_lo) / (n_hi - n_lo))
        updates += k
    explore_time = total / explore_steps_per_s
    return {"updates": updates, "update_hours": update_time / 3600, "explore_hours": explore_time / 3600,
            "total_hours_without_evaluation": (update_time + explore_time) / 3600,
            "acting_share": explore_time / (update_time + explore_time)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--updates", type=int, default=100, help="timed updates per batch size")
    parser.add_argument("--acting-steps", type=int, default=3000)
    parser.add_argument("--seed-groups", type=int, nargs="*", default=[1, 2, 4],
                        help="numbers of seeds to update together (vectorised) at N=128")
    parser.add_argument("--seed-group-updates", type=int, default=None,
                        help="timed updates per variant for --seed-groups (default: a tenth of --updates, at least 5)")
    parser.add_argument("--execution", nargs="*", default=list(EXECUTION_OPTIONS), choices=list(EXECUTION_OPTIONS),
                        help="execution options of the update to time against each other")
    parser.add_argument("--training-seeds", type=int, nargs="*", default=[1, 2, 4, 8],
                        help="numbers of LunarLander seeds to train together for the aggregate steps/s")
    parser.add_argument("--training-rounds", type=int, default=1, help="timed rounds per seed count")
    parser.add_argument("--json", type=str, default=None, help="also write the results to this file")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    net, learner = make_learner()
    print(f"machine: {platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"threads {torch.get_num_threads()}")
    results: dict = {"threads": torch.get_num_threads(), "torch": torch.__version__, "batch": {}}
    rates = {}
    for n in (128, 256):
        analytic = analytic_flops(net, n)
        gen = torch.Generator().manual_seed(1)
        batch, noise = random_batch(n, gen), torch.randn(2, n, ACT, generator=gen)
        with FlopCounterMode(display=False) as counter:
            learner.update(batch, noise)
        counted = counter.get_total_flops()
        recorder = GemmRecorder()
        with recorder:
            learner.update(batch, noise)
        rate, gemm_rate = update_and_gemm_rates(learner, n, recorder.calls, args.updates)
        rates[n] = rate
        ratio = rate / gemm_rate
        row = {"updates_per_s": rate, "analytic_flops": analytic["flops"], "counted_matmul_flops": counted,
               "gflops_achieved": rate * counted / 1e9, "gemm_calls": len(recorder.calls),
               "bare_gemm_updates_per_s": gemm_rate, "bare_gemm_gflops": gemm_rate * counted / 1e9,
               "ratio": ratio}
        results["batch"][n] = row
        print(f"N={n}: {rate:.1f} updates/s, {counted / 1e9:.3f} GFLOP/update (analytic "
              f"{analytic['flops'] / 1e9:.3f}), {row['gflops_achieved']:.1f} GFLOP/s; same {len(recorder.calls)} "
              f"GEMMs as bare torch.mm: {gemm_rate:.1f} updates/s ({row['bare_gemm_gflops']:.1f} GFLOP/s); "
              f"ratio {ratio:.2f}")
    if args.seed_groups:
        group_updates = args.seed_group_updates or max(5, args.updates // 10)
        groups = seed_group_rates(128, group_updates, tuple(args.seed_groups))
        results["seed_groups"] = groups
        for seeds, row in groups.items():
            print(f"{seeds} seed(s), N=128: {row['batched_seed_updates_per_s']:.1f} seed-updates/s vectorised, "
                  f"{row['sequential_seed_updates_per_s']:.1f} one after another "
                  f"(ratio {row['batched_seed_updates_per_s'] / row['sequential_seed_updates_per_s']:.2f})")
    if args.execution:
        options = execution_rates(args.updates, args.execution)
        results["execution"] = options
        base = options.get("fp32 eager")
        for name, row in options.items():
            speedup = (f", {row[128] / base[128]:.2f}x / {row[256] / base[256]:.2f}x the fp32 eager update"
                       if base and name != "fp32 eager" else "")
            print(f"{name}: {row[128]:.1f} updates/s at N=128, {row[256]:.1f} at N=256{speedup} "
                  f"(first call {row['first_update_s_N128']:.1f} s)")
    if args.training_seeds:
        samplings = preset("l5-no-mixed").warmup_steps + args.training_rounds * preset("l5-no-mixed").round_steps
        training = {seeds: training_rate(seeds, samplings) for seeds in args.training_seeds}
        results["training"] = training
        one = training.get(1)
        for seeds, row in training.items():
            scale = f", {row['samplings_per_s'] / one['samplings_per_s']:.2f}x one seed" if one and seeds > 1 else ""
            print(f"training {seeds} seed(s) in one process: {row['samplings_per_s']:.1f} samplings/s in all{scale}; "
                  f"acting {100 * row['acting_share']:.1f}% of wall time")
    acting = acting_rate(args.acting_steps)
    results["acting"] = acting
    print(f"exploration: {acting['steps_per_s']:.0f} env steps/s (policy {1e3 * acting['policy_s_per_step']:.2f} "
          "ms/step)")
    projection = project_lunarlander(rates, acting["steps_per_s"])
    results["projection"] = projection
    print(f"projected LunarLanderContinuous seed to 300,000 samplings: {projection['updates']:,} updates, "
          f"{projection['total_hours_without_evaluation']:.2f} h without evaluation "
          f"(acting {100 * projection['acting_share']:.1f}% of it)")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(results, handle, indent=2, default=float)
    np.set_printoptions()


if __name__ == "__main__":
    main()
