"""Summarise run directories: a per-seed table with each run's status, sample-complexity statistics and a
learning-curve figure.

    python -m siac.bench.summarize RUN_DIR [RUN_DIR ...] [--label NAME] [--png curves.png] [--markdown out.md]

Each RUN_DIR is read by :class:`siac.core.rundir.RunDirectory` (as written by ``siac train``, of any format
version): a finished run by its ``summary.json``, a run in progress by its config and evaluations so far.
Runs are grouped by ``--label`` (default: algo and env of each run) in the order given.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from siac.bench.metrics import FEW_SEEDS, bootstrap_ci, censored_sample_complexity
from siac.core.errors import RunDirectoryError
from siac.core.plotting import plot_runs
from siac.core.rundir import RunDirectory, RunStatus


def load_run(path: Path) -> dict:
    """A run's results (summary.json once it has finished, else the same fields from its config and
    evaluations so far) with its ``status`` (``in_progress`` when not finished), ``path``, ``evaluations``
    and ``progress`` (None without progress.csv), as :meth:`RunDirectory.load` reads them."""
    try:
        record = RunDirectory(path).load()
        results = record.results
    except RunDirectoryError as exc:
        raise SystemExit(f"error: {exc}") from None
    return {**results, "status": record.status.value, "in_progress": record.status is RunStatus.IN_PROGRESS,
            "path": path, "evaluations": record.evaluations, "progress": record.progress}


def arm_statistics(runs: list[dict]) -> dict:
    """Sample complexity over the seeds of one arm (unreached seeds at their budget): per-seed values, mean,
    95% bootstrap CI, std, and how many seeds reached the target."""
    values = censored_sample_complexity([r["sample_complexity"] for r in runs], [r["total_env_steps"] for r in runs])
    low, high = bootstrap_ci(values)
    return {"values": values, "mean": float(values.mean()), "low": low, "high": high,
            "std": float(values.std(ddof=1)) if len(values) > 1 else 0.0,
            "reached": sum(r["sample_complexity"] is not None for r in runs), "seeds": len(runs)}


def summary_table(runs: list[dict]) -> str:
    lines = ["| seed | samplings | sample complexity | last evaluation | best evaluation | wall time (h) | status |",
             "|---|---|---|---|---|---|---|"]
    for run in runs:
        sc = run["sample_complexity"]
        lines.append(
            f"| {run['seed']} | {run['total_env_steps']:,} | {'not reached' if sc is None else f'{sc:,}'} | "
            f"{run['final_mean_return']:.1f} | {run['best_mean_return']:.1f} | {run['wall_time_s'] / 3600:.2f} | "
            f"{run['status']} |")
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
    parser = argparse.ArgumentParser(description=" ".join(__doc__.split("\n\n")[0].split()))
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
        plot_runs({label: [r["evaluations"] for r in runs]}, args.png,
                  title=f"{runs[0]['env_id']}", target=runs[0]["target_return"])
        print(f"figure: {args.png}")
    np.set_printoptions()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
