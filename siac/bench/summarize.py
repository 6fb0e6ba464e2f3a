"""Summarise run directories: a per-seed table, sample-complexity statistics and a learning-curve figure.

    python -m siac.bench.summarize RUN_DIR [RUN_DIR ...] [--label NAME] [--png curves.png] [--markdown out.md]

Each RUN_DIR holds ``summary.json`` and ``evaluations.csv`` (as written by ``siac train``); runs are
grouped by ``--label`` (default: algo and env of each run) in the order given.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from siac.bench.metrics import FEW_SEEDS, bootstrap_ci, censored_sample_complexity
from siac.core.plotting import plot_runs


def load_run(path: Path) -> dict:
    """A run's summary.json, or — for a run still in progress — the same fields from its config.yaml and
    evaluations.csv, marked ``in_progress``."""
    summary_path = path / "summary.json"
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        summary["in_progress"] = False
    elif (path / "config.yaml").is_file() and (path / "evaluations.csv").is_file():
        import yaml

        from siac.core.rundir import sample_complexity

        config = yaml.safe_load((path / "config.yaml").read_text())
        rows = list(csv.DictReader((path / "evaluations.csv").open()))
        if not rows:
            raise SystemExit(f"error: {path} has no evaluations yet")
        returns = [float(r["mean_return"]) for r in rows]
        summary = {"env_id": config["env_id"], "algo": config["algo"], "seed": config["seed"],
                   "target_return": config["target_return"],
                   "sample_complexity": sample_complexity(rows, config["target_return"]),
                   "total_env_steps": int(rows[-1]["env_steps"]), "final_mean_return": returns[-1],
                   "best_mean_return": max(returns), "wall_time_s": float(rows[-1]["wall_time_s"]),
                   "in_progress": True}
    else:
        raise SystemExit(f"error: {path} is not a run directory (no summary.json, or config.yaml and evaluations.csv)")
    summary["path"] = path
    return summary


def arm_statistics(runs: list[dict]) -> dict:
    """Sample complexity over the seeds of one arm (unreached seeds at their budget): per-seed values, mean,
    95% bootstrap CI, std, and how many seeds reached the target."""
    values = censored_sample_complexity([r["sample_complexity"] for r in runs], [r["total_env_steps"] for r in runs])
    low, high = bootstrap_ci(values)
    return {"values": values, "mean": float(values.mean()), "low": low, "high": high,
            "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
            "reached": sum(r["sample_complexity"] is not None for r in runs), "seeds": len(runs)}


def summary_table(runs: list[dict]) -> str:
    lines = ["| seed | samplings | sample complexity | last evaluation | best evaluation | wall time (h) |",
             "|---|---|---|---|---|---|"]
    for run in runs:
        sc = run["sample_complexity"]
        steps = f"{run['total_env_steps']:,}" + (" (in progress)" if run.get("in_progress") else "")
        lines.append(
            f"| {run['seed']} | {steps} | {'not reached' if sc is None else f'{sc:,}'} | "
            f"{run['final_mean_return']:.1f} | {run['best_mean_return']:.1f} | {run['wall_time_s'] / 3600:.2f} |")
    n_reached = sum(r["sample_complexity"] is not None for r in runs)
    lines.append("")
    lines.append(f"target {runs[0]['target_return']}: reached by {n_reached} of {len(runs)} seeds.")
    if any(r.get("in_progress") for r in runs):
        lines.append("(statistics over seeds once every run has finished)")
    elif n_reached:
        stats = arm_statistics(runs)
        censored = " (unreached seeds counted at their budget, a lower bound)" if n_reached < len(runs) else ""
        lines.append(f"mean sample complexity{censored}: "
                     f"{stats['mean']:,.0f} (95% bootstrap CI over seeds {stats['low']:,.0f}–{stats['high']:,.0f}; "
                     f"std {stats['std']:,.0f})")
        if len(runs) < FEW_SEEDS:
            lines.append(f"(with fewer than {FEW_SEEDS} seeds the bootstrap interval is too narrow)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--label", default=None, help="group label for all runs given")
    parser.add_argument("--png", type=Path, default=None, help="write a mean ± std learning-curve figure")
    parser.add_argument("--markdown", type=Path, default=None, help="also write the table to this file")
    args = parser.parse_args(argv)
    runs = [load_run(p) for p in args.runs]
    table = summary_table(runs)
    print(table)
    if args.markdown:
        args.markdown.write_text(table + "\n")
    if args.png:
        label = args.label or f"{runs[0]['algo']} ({len(runs)} seeds)"
        plot_runs({label: [r["path"] / "evaluations.csv" for r in runs]}, args.png,
                  title=f"{runs[0]['env_id']}", target=runs[0]["target_return"])
        print(f"figure: {args.png}")
    np.set_printoptions()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
