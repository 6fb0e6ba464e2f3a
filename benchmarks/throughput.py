"""Training throughput: aggregate environment samplings/s of S SIAC seeds trained in one process, and the
projected wall time of a larger grid from it.

    python benchmarks/throughput.py --seeds 1 2 4 8 --samplings 3024 [--device cuda] [--compile-update]

Each seed count trains fresh agents (development seeds 100, 101, ...) on LunarLanderContinuous with the
``l5-no-mixed`` preset and no periodic evaluation, times everything after the 1,024-step warm-up except the
final evaluation that ends training, and reports the share of that time spent exploring (observation ->
action -> environment step -> replay insert).
Not a test: it prints measurements and asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import torch

from siac.algos.siac.agent import SIAC, learn_together
from siac.algos.siac.config import preset
from siac.algos.siac.learner import StackedPolicy
from siac.algos.siac.schedule import growth_schedule
from siac.core import offpolicy

ENV = "LunarLanderContinuous-v3"


def synchronize(device: str) -> None:
    """Wait for the device's queued work, so that a wall-clock reading includes it."""
    if device == "cuda":
        torch.cuda.synchronize()


def timed(fn, seconds: dict[str, float], key: str):
    """``fn`` that adds its wall time to ``seconds[key]`` on every call."""

    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            seconds[key] += time.perf_counter() - start

    return wrapper


def training_rate(seeds: int, samplings: int, device: str = "cpu", untimed_rounds: int = 0,
                  **overrides) -> dict[str, float]:
    """Train ``seeds`` seeds together to ``samplings`` samplings each; rates over the part after the warm-up
    and ``untimed_rounds`` rounds (where a compiled update pays its first compilation), without the final
    evaluation."""
    cfg = dataclasses.replace(preset("l5-no-mixed"), **overrides)
    agents = [SIAC(ENV, cfg, seed=100 + s, device=device, eval_every=10**9, progress=False) for s in range(seeds)]
    timed_from = cfg.warmup_steps + untimed_rounds * cfg.round_steps
    if timed_from >= samplings:
        raise ValueError(f"--samplings {samplings} leaves nothing to time after {timed_from} untimed samplings")
    learn_together(agents, timed_from)
    updates_before = sum(a.run.state.updates for a in agents) / seeds
    seconds = {"explore": 0.0, "evaluate": 0.0}
    untimed_explore = offpolicy.explore_together
    offpolicy.explore_together = timed(untimed_explore, seconds, "explore")
    # Training ends with one evaluation per seed (100 episodes), which is not training throughput.
    for agent in agents:
        agent.evaluate = timed(agent.evaluate, seconds, "evaluate")
    synchronize(device)
    start = time.perf_counter()
    try:
        learn_together(agents, samplings)
    finally:
        offpolicy.explore_together = untimed_explore
    synchronize(device)
    wall = time.perf_counter() - start - seconds["evaluate"]
    updates = sum(a.run.state.updates for a in agents) / seeds - updates_before
    for agent in agents:
        agent.close()
    timed_samplings = seeds * (samplings - timed_from)
    return {"seeds": seeds, "samplings_per_seed": samplings, "timed_from": timed_from,
            "samplings_per_s": timed_samplings / wall,
            "acting_share": seconds["explore"] / wall, "wall_s": wall, "updates_per_seed": updates,
            "final_evaluation_s": seconds["evaluate"]}


def acting_rates(seeds: int, steps: int, device: str = "cpu", compile: bool = False) -> dict[str, float]:
    """Seconds per exploration step of ``seeds`` seeds for the policy alone: each seed's own forward pass in
    turn (as seeds trained apart act) against one vectorised pass over their stacked parameters (as a group
    acts, compiled on request). Both include drawing the noise and copying the actions to the host."""
    agents = [SIAC(ENV, preset("l5-no-mixed"), seed=100 + s, device=device, eval_every=10**9, progress=False)
              for s in range(seeds)]
    obs = torch.randn((seeds, agents[0].obs_dim), generator=torch.Generator().manual_seed(0)).numpy()
    policy = StackedPolicy(agents[0].net, compile=compile).stack([a.learner for a in agents])

    def one_by_one():
        for i, agent in enumerate(agents):
            agent.learner.explore(torch.as_tensor(obs[i : i + 1], device=device), agent.run.exploration_noise()).cpu()

    def together():
        policy.explore(obs, torch.cat([a.run.exploration_noise() for a in agents]))

    rates = {}
    for name, fn in (("one_by_one", one_by_one), ("stacked", together)):
        for _ in range(20):
            fn()
        start = time.perf_counter()
        for _ in range(steps):
            fn()
        rates[name] = (time.perf_counter() - start) / steps
    for agent in agents:
        agent.close()
    return {"seeds": seeds, "one_by_one_s_per_step": rates["one_by_one"], "stacked_s_per_step": rates["stacked"]}


def batched_update_rate(seeds: int, batch_size: int, updates: int, device: str = "cpu", **overrides) -> float:
    """Seed-updates/s of the vectorised update of ``seeds`` seeds (random data, the first calls untimed)."""
    from siac.core.types import Batch

    cfg = dataclasses.replace(preset("l5-no-mixed"), **overrides)
    agents = [SIAC(ENV, cfg, seed=100 + s, device=device, eval_every=10**9, progress=False) for s in range(seeds)]
    group = agents[0].learner.group([a.learner for a in agents])
    gen = torch.Generator(device=device).manual_seed(0)
    obs_dim, act_dim = agents[0].obs_dim, agents[0].act_dim

    def rand(*shape):
        return torch.randn((seeds, batch_size, *shape), generator=gen, device=device)

    batch = Batch(rand(obs_dim), rand(act_dim).clamp(-1, 1), rand(), rand(obs_dim),
                  torch.zeros((seeds, batch_size), device=device))
    noise = torch.randn((seeds, 2, batch_size, act_dim), generator=gen, device=device)
    for _ in range(3):
        group.update(batch, noise)
    synchronize(device)
    start = time.perf_counter()
    for _ in range(updates):
        group.update(batch, noise)
    synchronize(device)
    for agent in agents:
        agent.close()
    return seeds * updates / (time.perf_counter() - start)


def schedule_updates(samplings: int) -> int:
    """Updates one seed performs up to ``samplings`` under the paper preset's growth schedule."""
    cfg = preset("l5-no-mixed")
    steps, updates = cfg.warmup_steps, 0
    while steps < samplings:
        steps += min(cfg.round_steps, samplings - steps)
        updates += growth_schedule(min(steps, cfg.buffer_size), cfg.buffer_size, cfg.iterations, cfg.batch_size)[1]
    return updates


def project(measured: dict[str, float], samplings: int) -> float:
    """Wall seconds for the same number of seeds to ``samplings`` each: the acting part scales with the
    samplings, the update part with the updates the schedule asks for (it grows with the buffer). One-time
    costs (the warm-up, compilation in the untimed rounds) are left out."""
    acting = measured["wall_s"] * measured["acting_share"]
    updating = measured["wall_s"] - acting
    measured_steps = measured["samplings_per_seed"] - measured["timed_from"]
    return (acting * (samplings / measured_steps)
            + updating * schedule_updates(samplings) / max(measured["updates_per_seed"], 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 4, 8],
                        help="seed counts to train and time (none: skip training)")
    parser.add_argument("--samplings", type=int, default=3024, help="samplings per seed (warm-up included)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    parser.add_argument("--compile-update", action="store_true", help="torch.compile the update")
    parser.add_argument("--precision", choices=["fp32", "bf16"], default="fp32")
    parser.add_argument("--project", type=int, nargs=2, metavar=("SEEDS", "SAMPLINGS"), default=None,
                        help="project the wall time of SEEDS seeds to SAMPLINGS each from the run with SEEDS seeds")
    parser.add_argument("--compare-compile", type=int, default=None, metavar="SEEDS",
                        help="first time the vectorised update of SEEDS seeds eager and compiled, and train with the "
                             "faster")
    parser.add_argument("--untimed-rounds", type=int, default=0,
                        help="rounds after the warm-up left out of the timing (compilation happens in the first)")
    parser.add_argument("--acting-seeds", type=int, nargs="*", default=[], metavar="SEEDS",
                        help="first time one exploration step's policy for these seed counts, seed by seed and stacked")
    parser.add_argument("--acting-steps", type=int, default=2000, help="steps per --acting-seeds timing")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    output: dict = {"device": args.device, "torch": torch.__version__, "precision": args.precision}

    def save() -> None:  # after every stage, so that a run cut short by a time limit keeps what it measured
        if args.json:
            with open(args.json, "w") as handle:
                json.dump(output, handle, indent=2)

    if args.compare_compile:
        rates = {flag: batched_update_rate(args.compare_compile, 128, 200, args.device, compile_update=flag,
                                           precision=args.precision) for flag in (False, True)}
        output["update_rates"] = {"seeds": args.compare_compile, "eager": rates[False], "compiled": rates[True]}
        args.compile_update = rates[True] > rates[False]
        print(f"vectorised update of {args.compare_compile} seeds, N=128: eager {rates[False]:.0f}, compiled "
              f"{rates[True]:.0f} seed-updates/s -> training {'compiled' if args.compile_update else 'eager'}",
              flush=True)
    output["compile_update"] = args.compile_update
    save()
    if args.acting_seeds:
        output["acting"] = []
        for seeds in args.acting_seeds:
            row = acting_rates(seeds, args.acting_steps, args.device, compile=args.compile_update)
            output["acting"].append(row)
            save()
            print(f"acting, {seeds} seed(s): seed by seed {1e3 * row['one_by_one_s_per_step']:.3f} ms/step, stacked "
                  f"{1e3 * row['stacked_s_per_step']:.3f} ms/step "
                  f"({row['one_by_one_s_per_step'] / row['stacked_s_per_step']:.2f}x)", flush=True)
    results = []
    for seeds in args.seeds:
        row = training_rate(seeds, args.samplings, args.device, untimed_rounds=args.untimed_rounds,
                            compile_update=args.compile_update, precision=args.precision)
        results.append(row)
        output["runs"] = results
        save()
        single = next((r for r in results if r["seeds"] == 1), None)  # gpu.sh times 32 seeds before one
        scale = f", {row['samplings_per_s'] / single['samplings_per_s']:.2f}x one seed" if seeds > 1 and single else ""
        print(f"{seeds} seed(s) on {args.device}: {row['samplings_per_s']:.1f} samplings/s in all{scale}; acting "
              f"{100 * row['acting_share']:.1f}% of wall time ({row['wall_s']:.1f} s)", flush=True)
    if args.project:
        seeds, samplings = args.project
        measured = next((r for r in results if r["seeds"] == seeds), None)
        if measured is None:
            parser.error(f"--project {seeds} needs {seeds} among --seeds")
        seconds = project(measured, samplings)
        output["projection"] = {"seeds": seeds, "samplings": samplings, "wall_s": seconds}
        print(f"projected: {seeds} seeds x {samplings:,} samplings in {seconds / 60:.1f} min", flush=True)
    save()


if __name__ == "__main__":
    main()
