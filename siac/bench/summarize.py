"""Summarise run directories: a per-seed table, sample-complexity statistics and a learning-curve figure.

    python -m siac.bench.summarize RUN_DIR [RUN_DIR ...] [--label NAME] [--png curves.png] [--markdown out.md]

Each RUN_DIR holds ``summary.json`` and ``evaluations.csv`` (as written by ``siac train``); runs are
grouped by ``--label`` (default: algo and env of each run) in the order given.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from siac.bench.metrics import bootstrap_ci, censored_sample_complexity
from siac.core.plotting import plot_runs


def load_run(path: Path) -> dict:
    summary_path = path / "summary.json"
    if not summary_path.is_file():
        raise SystemExit(f"error: {path} has no summary.json (is it a run directory?)")
    summary = json.loads(summary_path.read_text())
    summary["path"] = path
    return summary


def summary_table(runs: list[dict]) -> str:
    lines = ["| seed | samplings | sample complexity | final return | best return | wall time (h) |",
             "|---|---|---|---|---|---|"]
    for run in runs:
        sc = run["sample_complexity"]
        lines.append(
            f"| {run['seed']} | {run['total_env_steps']:,} | {'not reached' if sc is None else f'{sc:,}'} | "
            f"{run['final_mean_return']:.1f} | {run['best_mean_return']:.1f} | {run['wall_time_s'] / 3600:.2f} |")
    reached = [r["sample_complexity"] for r in runs]
    budgets = [r["total_env_steps"] for r in runs]
    n_reached = sum(r is not None for r in reached)
    lines.append("")
    lines.append(f"target {runs[0]['target_return']}: reached by {n_reached} of {len(runs)} seeds.")
    if n_reached:
        values = censored_sample_complexity(reached, budgets)
        low, high = bootstrap_ci(values)
        lines.append(f"mean sample complexity (unreached seeds counted at their budget, a lower bound): "
                     f"{values.mean():,.0f} (95% bootstrap CI over seeds {low:,.0f}–{high:,.0f}; "
                     f"std {values.std(ddof=1) if len(values) > 1 else 0:,.0f})")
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
