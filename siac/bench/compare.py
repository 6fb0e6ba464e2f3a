"""Compare two arms of runs (e.g. L5 against ``l5-no-mixed``): sample complexity per arm with bootstrap
confidence intervals, their difference, what the number of seeds can detect, the helper's usage, and one
learning-curve figure with both arms (and, optionally, one panel per seed).

    python -m siac.bench.compare --arm L5 runs/ll/l5-s0 runs/ll/l5-s1 runs/ll/l5-s2 \\
        --arm l5-no-mixed runs/ll/l5-no-mixed-s0 runs/ll/l5-no-mixed-s1 runs/ll/l5-no-mixed-s2 \\
        [--png curves.png] [--per-seed-png per-seed.png] [--markdown comparison.md]

The first arm is compared against the second. Seeds that never reached the target count at their budget,
so an arm's mean is a lower bound when some of its seeds failed.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from siac.bench.metrics import (
    FEW_SEEDS,
    bootstrap_ci,
    difference_ci,
    minimum_detectable_difference,
    permutation_p_value,
    pooled_std,
)
from siac.bench.summarize import arm_statistics, load_run
from siac.core.plotting import plot_paired_runs, plot_runs
from siac.core.rundir import Evaluations


def format_p(p: float) -> str:
    """A p-value with two decimals, or two significant digits below 0.01, where two decimals would print an
    exact permutation p such as 1/252 as 0.00."""
    return f"{p:.2f}" if p >= 0.01 else f"{p:.2g}"


def helper_usage(rows: list[dict[str, float | None]]) -> dict[str, float | int | None]:
    """How much one run's helper explored, from its progress rows (one per round, as
    :meth:`~siac.core.rundir.RunDirectory.read_progress` gives them).

    ``rounds_below_best`` counts the rounds that ended with R < R* (Algorithm 1 line 19), which is logged
    with or without a helper: in a run without one it shows how often the helper *would* have been switched
    on. A round counts as *on* when the helper took samplings in it; an on-period is a maximal run of such
    rounds (each starts with a fit to phi*). The helper fields are None for a run without a helper."""
    if not rows:
        raise ValueError("the run has no rounds")
    below = sum(r["exploration_reward"] < r["best_exploration_reward"] for r in rows)
    usage: dict[str, float | int | None] = {
        "rounds": len(rows), "rounds_below_best": below, "samplings": int(rows[-1]["env_steps"]),
        "rounds_on": None, "periods": None, "longest_period": None, "first_on_samplings": None,
        "helper_samples": None, "helper_share": None}
    if rows[0].get("helper_round_samples") is None:  # no column, or a blank one: no helper
        return usage
    on = [int(r["helper_round_samples"] or 0) > 0 for r in rows]
    periods, length = [], 0
    for flag in [*on, False]:
        if flag:
            length += 1
        elif length:
            periods.append(length)
            length = 0
    helper = int(rows[-1]["helper_samples"] or 0)
    usage.update(rounds_on=sum(on), periods=len(periods), longest_period=max(periods, default=0),
                 first_on_samplings=next((int(r["env_steps"]) for r, f in zip(rows, on, strict=True) if f), None),
                 helper_samples=helper, helper_share=helper / usage["samplings"] if usage["samplings"] else 0.0)
    return usage


def curve_mean(evaluations: Evaluations) -> float:
    """The mean of a run's evaluated returns: with evaluations at a fixed period, the area under its learning
    curve divided by its length, a summary that does not depend on a target."""
    if not len(evaluations):
        raise ValueError(f"{evaluations.source} has no evaluations")
    return float(np.mean(evaluations.mean_return))


def _complexity(value: int | None) -> str:
    return "—" if value is None else f"{value:,}"


def comparison_report(arms: dict[str, list[dict]]) -> str:
    """Markdown: per-arm sample complexity, the first arm against the second, and the helpers' usage."""
    name_a, name_b = list(arms)
    target = arms[name_a][0]["target_return"]
    stats = {name: arm_statistics(runs) for name, runs in arms.items()}
    lines = [f"Sample complexity to {target:g} (seeds that never reached it count at their budget):", "",
             "| arm | seeds | reached | per seed | mean | 95% bootstrap CI | std |", "|---|---|---|---|---|---|---|"]
    for name, runs in arms.items():
        s = stats[name]
        per_seed = ", ".join(f"{r['seed']}: " + _complexity(r["sample_complexity"]) for r in runs)
        lines.append(f"| {name} | {s['seeds']} | {s['reached']} | {per_seed} | {s['mean']:,.0f} | "
                     f"{s['low']:,.0f}–{s['high']:,.0f} | {s['std']:,.0f} |")
    lines += ["", "Evaluated return (mean over each run's evaluations, i.e. the area under its learning curve per "
              "sampling, and the last evaluation), mean over seeds with a 95% bootstrap CI:", "",
              "| arm | mean over evaluations | last evaluation |", "|---|---|---|"]
    curves = {name: [curve_mean(r["evaluations"]) for r in runs] for name, runs in arms.items()}
    for name, runs in arms.items():
        cells = []
        for values in (curves[name], [r["final_mean_return"] for r in runs]):
            low, high = bootstrap_ci(values)
            cells.append(f"{np.mean(values):.1f} ({low:.1f} to {high:.1f})")
        lines.append(f"| {name} | {cells[0]} | {cells[1]} |")
    pending = [r for runs in arms.values() for r in runs if r.get("in_progress") and r["sample_complexity"] is None]
    if pending:
        lines.append("")
        lines.append(f"{len(pending)} run(s) still in progress have not reached the target yet, so the means above are "
                     "only lower bounds; the comparison waits for them.")
    else:
        lines += _difference_lines(name_a, name_b, stats, curves)
    lines += _usage_lines(arms)
    return "\n".join(lines)


def _difference_lines(name_a: str, name_b: str, stats: dict[str, dict], curves: dict[str, list[float]]) -> list[str]:
    """The first arm against the second: in sample complexity where some seed reached the target (where none
    did, every value is its budget and the difference says nothing), and always in the mean over evaluations."""
    a, b = stats[name_a], stats[name_b]
    lines = [""]
    any_reached = a["reached"] + b["reached"] > 0
    if any_reached:
        diff = a["mean"] - b["mean"]
        low, high = difference_ci(a["values"], b["values"])
        lines.append(f"{name_a} − {name_b}: {diff:+,.0f} samplings ({100 * diff / b['mean']:+.0f} % of {name_b}'s "
                     f"mean); 95% bootstrap CI {low:+,.0f} to {high:+,.0f}; exact two-sided permutation p = "
                     f"{format_p(permutation_p_value(a['values'], b['values']))}, one-sided ({name_a} needs fewer) "
                     f"{format_p(permutation_p_value(a['values'], b['values'], 'less'))}.")
    else:
        lines.append("No seed of either arm reached the target, so sample complexity cannot tell the arms apart "
                     "(every seed counts at its budget); the evaluated returns can.")
    ca, cb = curves[name_a], curves[name_b]
    low, high = difference_ci(ca, cb)
    lines.append(f"{name_a} − {name_b}, mean over evaluations: {np.mean(ca) - np.mean(cb):+.1f}; 95% bootstrap CI "
                 f"{low:+.1f} to {high:+.1f}; exact two-sided permutation p = {format_p(permutation_p_value(ca, cb))}, "
                 f"one-sided ({name_a} above) {format_p(permutation_p_value(ca, cb, 'greater'))}.")
    n = min(a["seeds"], b["seeds"])
    if n < FEW_SEEDS:
        smallest_p = min(1.0, 2 / math.comb(a["seeds"] + b["seeds"], a["seeds"]))
        lines.append(f"With fewer than {FEW_SEEDS} seeds per arm the bootstrap intervals in this report are too "
                     f"narrow; the permutation p-values are exact (the smallest they can be with {a['seeds']} "
                     f"against {b['seeds']} seeds is {format_p(smallest_p)} two-sided, "
                     f"{format_p(smallest_p / 2)} one-sided).")
    if n < 2:
        return lines
    pooled = pooled_std(a["values"], b["values"])
    censored = a["seeds"] - a["reached"] + b["seeds"] - b["reached"]
    if any_reached and censored:
        lines.append(f"No detectable difference in sample complexity is given: {censored} seed(s) count at their "
                     "budget, so the spread of the values is not the task's.")
    elif any_reached and pooled > 0:
        mdd = minimum_detectable_difference(pooled, n)
        lines.append(f"With {n} seeds per arm and the pooled per-seed std of {pooled:,.0f}, a two-sided t-test at 5 % "
                     f"detects a true difference of {mdd:,.0f} samplings ({100 * mdd / b['mean']:.0f} % of "
                     f"{name_b}'s mean) with 80 % power; smaller differences are not resolved.")
    pooled_curves = pooled_std(ca, cb)
    if pooled_curves > 0:
        lines.append(f"In the mean over evaluations (pooled per-seed std {pooled_curves:.1f}), a two-sided t-test at "
                     f"5 % detects a true difference of {minimum_detectable_difference(pooled_curves, n):.1f} with "
                     "80 % power.")
    return lines


def _usage_lines(arms: dict[str, list[dict]]) -> list[str]:
    rows = []
    for name, runs in arms.items():
        for run in runs:
            if not run["progress"] or "exploration_reward" not in run["progress"][0]:
                continue  # no progress rows, or another algorithm's: it has no R, R* or helper
            u = helper_usage(run["progress"])
            if u["rounds_on"] is None:
                helper = "no helper | — | — | — | —"
            else:
                first = "never" if u["first_on_samplings"] is None else f"{u['first_on_samplings']:,}"
                helper = (f"{u['rounds_on']} | {u['periods']} | {u['longest_period']} | {first} | "
                          f"{u['helper_samples']:,} of {u['samplings']:,} ({100 * u['helper_share']:.1f} %)")
            rows.append(f"| {name} | {run['seed']} | {u['rounds']} | {u['rounds_below_best']} | {helper} |")
    if not rows:
        return []
    return ["", "Helper usage per run: rounds that ended with R < R* (line 19; in a run without a helper, the rounds "
            "it would have been switched on), and rounds *on* (the helper explored in them):", "",
            "| arm | seed | rounds | R < R* | rounds on | on-periods | longest (rounds) | first on at | "
            "helper's samplings |", "|---|---|---|---|---|---|---|---|---|", *rows]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
    parser.add_argument("--arm", nargs="+", action="append", required=True, metavar=("NAME", "RUN_DIR"),
                        help="an arm's name and its run directories (give exactly two arms)")
    parser.add_argument("--png", type=Path, default=None, help="write both arms' learning curves (mean ± std)")
    parser.add_argument("--per-seed-png", type=Path, default=None,
                        help="write one panel per seed with both arms' curves of that seed")
    parser.add_argument("--markdown", type=Path, default=None, help="also write the report to this file")
    args = parser.parse_args(argv)
    if len(args.arm) != 2 or any(len(arm) < 2 for arm in args.arm):
        parser.error("give exactly two --arm NAME RUN_DIR [RUN_DIR ...]")
    arms = {arm[0]: [load_run(Path(p)) for p in arm[1:]] for arm in args.arm}
    if len(arms) != 2:
        parser.error("the two arms need different names")
    in_progress = [str(r["path"]) for runs in arms.values() for r in runs if r.get("in_progress")]
    report = comparison_report(arms)
    if in_progress:
        report += "\n\n(runs still in progress, counted at their samplings so far: " + ", ".join(in_progress) + ")"
    print(report)
    if args.markdown:
        args.markdown.write_text(report + "\n")
    first = next(iter(arms.values()))[0]
    if args.png:
        plot_runs({name: [r["evaluations"] for r in runs] for name, runs in arms.items()}, args.png,
                  title=first["env_id"], target=first["target_return"])
        print(f"figure: {args.png}")
    if args.per_seed_png:
        seeds = sorted({r["seed"] for runs in arms.values() for r in runs})
        panels = {f"seed {seed}": {name: r["evaluations"] for name, runs in arms.items()
                                   for r in runs if r["seed"] == seed} for seed in seeds}
        plot_paired_runs(panels, args.per_seed_png, title=first["env_id"], target=first["target_return"])
        print(f"figure: {args.per_seed_png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
