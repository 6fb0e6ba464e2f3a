"""Learning-curve figures of runs.

A run's curve is given as its :class:`~siac.core.rundir.Evaluations`, its run directory, or an evaluations
CSV; all of them are read by :mod:`siac.core.rundir`, the one reader of those files. Figures are drawn with
matplotlib's object-oriented API on a :class:`Figure` of its own (rendered by Agg), so this module neither
needs a display nor changes pyplot's global backend.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .rundir import Evaluations, RunDirectory, read_evaluations

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["Curve", "plot_learning_curve", "plot_paired_runs", "plot_runs"]

Curve = Evaluations | RunDirectory | Path | str
"""A run's evaluations, its run directory, or an evaluations CSV."""

X_LABEL = "environment samplings"
Y_LABEL = "mean evaluation return"


def _evaluations(curve: Curve) -> Evaluations:
    if isinstance(curve, Evaluations):
        return curve
    if isinstance(curve, RunDirectory):
        return curve.read_evaluations()
    path = Path(curve)
    return RunDirectory(path).read_evaluations() if path.is_dir() else read_evaluations(path)


def _new_figure() -> tuple[Figure, Axes]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 4.5), dpi=120, layout="constrained")
    return fig, fig.add_subplot()


def _samplings_label(value: float, _position: object = None) -> str:
    """A tick label short enough that six of them fit a narrow panel: 150000 -> 150k, 1500000 -> 1.5M."""
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _label_samplings_axis(ax: Axes) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.set_xlabel(X_LABEL)
    ax.xaxis.set_major_formatter(FuncFormatter(_samplings_label))


def _finish(fig: Figure, ax: Axes, out_png: Path, title: str, target: float | None) -> Path:
    if target is not None:
        ax.axhline(target, color="black", linestyle="--", linewidth=1.0, label=f"target {target:g}")
    ax.set_title(title)
    _label_samplings_axis(ax)
    ax.set_ylabel(Y_LABEL)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if len(handles) > 3:  # many curves: keep the legend off the data, below the axes
        fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize="small")
    else:
        ax.legend(loc="best")
    return _save(fig, out_png)


def _save(fig: Figure, out_png: Path) -> Path:
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, format="png")
    return out_png


def _mark_first_reach(
    ax: Axes, steps: np.ndarray, mean: np.ndarray, target: float, color: str, prefix: str | None = ""
) -> bool:
    """Mark the first point where ``mean`` reaches ``target``, if any, and say whether there was one;
    ``prefix=None`` leaves the mark out of the legend."""
    reached = np.flatnonzero(mean >= target)
    if reached.size == 0:
        return False
    i = int(reached[0])
    ax.plot(
        [steps[i]],
        [mean[i]],
        marker="*",
        markersize=14,
        color=color,
        markeredgecolor="black",
        linestyle="none",
        label=None if prefix is None else f"{prefix}target first reached at {int(steps[i]):,}",
        zorder=5,
    )
    return True


def plot_learning_curve(curve: Curve, out_png: Path, *, title: str, target: float | None = None) -> Path:
    """Plot mean evaluation return (with a ±std band) against environment samplings of one run.

    A dashed horizontal line marks ``target`` and a star the first evaluation that reached it.

    Returns:
        ``out_png``.

    Raises:
        ValueError: The CSV is not an evaluation CSV or has no rows.
    """
    data = _evaluations(curve)
    steps, mean, std = data.env_steps, data.mean_return, data.std_return
    if steps.size == 0:
        raise ValueError(f"{data.source}: no evaluations to plot")
    fig, ax = _new_figure()
    color = "C0"
    ax.plot(
        steps, mean, color=color, marker="o" if steps.size < 30 else None, markersize=3, label="mean return"
    )
    ax.fill_between(steps, mean - std, mean + std, color=color, alpha=0.25, linewidth=0, label="± std")
    if target is not None:
        _mark_first_reach(ax, steps, mean, target, color)
    return _finish(fig, ax, out_png, title, target)


def _group_curve(runs: list[Curve]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std across runs on the union of their steps, up to the shortest run."""
    evaluations = [_evaluations(run) for run in runs]
    curves = []
    for data in evaluations:
        steps, mean = data.curve()
        curves.append((steps.astype(np.float64), mean))
    lo = max(s[0] for s, _ in curves)
    hi = min(s[-1] for s, _ in curves)
    grid = np.unique(np.concatenate([s for s, _ in curves]))
    grid = grid[(grid >= lo) & (grid <= hi)]
    if grid.size == 0:  # runs do not overlap
        raise ValueError(f"runs {', '.join(e.source for e in evaluations)} have no environment steps in common")
    values = np.stack([np.interp(grid, s, m) for s, m in curves])
    return grid, values.mean(axis=0), values.std(axis=0)


def plot_runs(runs: dict[str, list[Curve]], out_png: Path, *, title: str, target: float | None = None) -> Path:
    """Plot several labelled groups of runs (e.g. algorithm -> per-seed run directories).

    Each group is drawn as its mean across runs with a band of one std across runs, on the union of the
    runs' evaluation steps, interpolated linearly and cut to the steps all runs of the group cover.

    Returns:
        ``out_png``.

    Raises:
        ValueError: No groups, a group without runs, a CSV that is not an evaluation CSV, or runs of a
            group that share no steps.
    """
    if not runs:
        raise ValueError("plot_runs needs at least one group of runs")
    fig, ax = _new_figure()
    for k, (label, group) in enumerate(runs.items()):
        if not group:
            raise ValueError(f"group {label!r} has no runs")
        grid, mean, std = _group_curve(list(group))
        color = f"C{k % 10}"
        ax.plot(grid, mean, color=color, label=f"{label} (n={len(group)})")
        ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, linewidth=0)
        if target is not None:
            _mark_first_reach(ax, grid, mean, target, color, prefix=f"{label}: ")
    return _finish(fig, ax, out_png, title, target)


def plot_paired_runs(
    panels: dict[str, dict[str, Curve]], out_png: Path, *, title: str, target: float | None = None
) -> Path:
    """Plot matched runs side by side: one panel per key (e.g. ``"seed 0"``), each with one curve per label.

    ``panels`` maps a panel's title to ``{label: run}``. A label keeps its colour in every panel
    and the panels share their axes, so a seed's runs under two configurations can be read against each
    other. A star marks where each curve first reached ``target``.

    Returns:
        ``out_png``.

    Raises:
        ValueError: No panels, a panel without runs, or a CSV that is not an evaluation CSV or has no rows.
    """
    from matplotlib.figure import Figure

    if not panels:
        raise ValueError("plot_paired_runs needs at least one panel")
    labels = list(dict.fromkeys(label for runs in panels.values() for label in runs))
    colors = {label: f"C{k % 10}" for k, label in enumerate(labels)}
    fig = Figure(figsize=(4.0 * len(panels) + 1.0, 4.2), dpi=120, layout="constrained")
    axes = fig.subplots(1, len(panels), sharex=True, sharey=True, squeeze=False)[0]
    legend = {}  # label -> its first line, so a label missing from some panels still gets one entry
    starred = False
    for ax, (panel, runs) in zip(axes, panels.items(), strict=True):
        if not runs:
            raise ValueError(f"panel {panel!r} has no runs")
        for label, run in runs.items():
            steps, mean = _evaluations(run).curve()
            (line,) = ax.plot(steps, mean, color=colors[label], label=label)
            legend.setdefault(label, line)
            if target is not None:
                starred |= _mark_first_reach(ax, steps, mean, target, colors[label], prefix=None)
        if target is not None:
            ax.axhline(target, color="black", linestyle="--", linewidth=1.0)
        ax.set_title(panel)
        _label_samplings_axis(ax)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(Y_LABEL)
    suffix = f"; stars: target {target:g} first reached" if starred else ""
    fig.suptitle(title + suffix)
    fig.legend(list(legend.values()), list(legend), loc="outside lower center", ncols=len(legend),
               fontsize="small")
    return _save(fig, out_png)
