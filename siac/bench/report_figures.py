"""The figures of ``siac report``, drawn from numbers the report has computed (never from files).

Each figure is a matplotlib :class:`~matplotlib.figure.Figure` of its own rendered by Agg, one panel per
task where the paper has one (Fig. 6-9), and saved without the PNG's ``Software`` text chunk, so that the same
numbers give the same bytes with any matplotlib version that renders them alike.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

SAMPLINGS = "environment samplings"


@dataclass(frozen=True)
class Band:
    """A curve over seeds: its steps, its mean and the half-width of its band."""

    steps: np.ndarray
    mean: np.ndarray
    spread: np.ndarray


@dataclass(frozen=True)
class Bar:
    """One bar: a mean and standard deviation over seeds, and how many of the ``runs`` reached the target
    (the others are counted at their budget, which the bar then says by its hatching)."""

    mean: float
    std: float
    reached: int
    runs: int


def save(fig: Figure, path: Path) -> Path:
    """Write ``fig`` as a PNG without metadata text (no software version, no date), so its bytes depend
    only on what is drawn."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", metadata={"Software": None})
    return path


def _samplings(value: float, _position: object = None) -> str:
    for scale, suffix in ((1e6, "M"), (1e3, "k")):
        if abs(value) >= scale:
            return f"{value / scale:g}{suffix}"
    return f"{value:g}"


def _panels(count: int, width: float = 4.2, height: float = 3.4) -> tuple[Figure, list[Axes]]:
    from matplotlib.figure import Figure

    cols = min(3, count)
    rows = math.ceil(count / cols)
    fig = Figure(figsize=(width * cols + 0.4, height * rows + 0.9), dpi=100, layout="constrained")
    axes = list(fig.subplots(rows, cols, squeeze=False).ravel())
    for ax in axes[count:]:
        ax.set_visible(False)
    return fig, axes[:count]


def _legend(fig: Figure, axes: list[Axes]) -> None:
    entries: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    if entries:
        # two columns per panel at most: a wider legend is cut off at the figure's edges
        fig.legend(list(entries.values()), list(entries), loc="outside lower center",
                   ncols=min(4, 2 * len(axes), len(entries)), fontsize="small")


def curves_figure(panels: Mapping[str, Mapping[str, Band]], colors: Mapping[str, str], path: Path, *,
                  title: str, ylabel: str, targets: Mapping[str, float | None] | None = None) -> Path:
    """One panel per task (``panels``: task -> arm -> band), each arm's mean with its band (Fig. 6 and 7);
    a dashed line at the task's target where ``targets`` has one."""
    from matplotlib.ticker import FuncFormatter

    fig, axes = _panels(len(panels))
    for ax, (task, arms) in zip(axes, panels.items(), strict=True):
        for arm, band in arms.items():
            ax.plot(band.steps, band.mean, color=colors[arm], label=arm, linewidth=1.5)
            ax.fill_between(band.steps, band.mean - band.spread, band.mean + band.spread, color=colors[arm],
                            alpha=0.2, linewidth=0)
        target = (targets or {}).get(task)
        if target is not None:
            ax.axhline(target, color="black", linestyle="--", linewidth=1.0, label="target")
        ax.set_title(task, fontsize="medium")
        ax.set_xlabel(SAMPLINGS)
        ax.set_ylabel(ylabel)
        ax.xaxis.set_major_formatter(FuncFormatter(_samplings))
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    _legend(fig, axes)
    return save(fig, path)


def bars_figure(panels: Mapping[str, Mapping[str, Bar]], colors: Mapping[str, str], path: Path, *, title: str,
                ylabel: str = SAMPLINGS) -> Path:
    """One panel per task (``panels``: task -> label -> bar) of mean bars with a one-std error bar (Fig. 8
    and 9). A bar with runs that never reached the target is hatched and labelled reached/runs, since its
    height counts those runs at their budget (a lower bound)."""
    from matplotlib.ticker import FuncFormatter

    fig, axes = _panels(len(panels), width=max(3.6, 0.9 * max(len(b) for b in panels.values()) + 1.5))
    for ax, (task, bars) in zip(axes, panels.items(), strict=True):
        labels = list(bars)
        for i, label in enumerate(labels):
            bar = bars[label]
            censored = bar.reached < bar.runs
            ax.bar(i, bar.mean, yerr=bar.std, color=colors[label], edgecolor="black", linewidth=0.6,
                   hatch="//" if censored else None, capsize=4)
            if censored:
                ax.annotate(f"{bar.reached}/{bar.runs}", (i, bar.mean + bar.std), textcoords="offset points",
                            xytext=(0, 4), ha="center", fontsize="small",
                            bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "linewidth": 0})
        top = max(bar.mean + bar.std for bar in bars.values())
        if top > 0:  # room above the tallest error bar for its reached/runs label, inside the panel
            ax.set_ylim(0, top * 1.12)
        ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize="small")
        ax.set_title(task, fontsize="medium")
        ax.set_ylabel(ylabel)
        ax.yaxis.set_major_formatter(FuncFormatter(_samplings))
        ax.grid(True, axis="y", alpha=0.3)
    note = "hatched: some runs never reached the target, counted at their budget (reached/runs)"
    width = max(40, int(fig.get_figwidth() * 10))  # characters that fit a medium-size title
    fig.suptitle(textwrap.fill(title, width) + "\n" + textwrap.fill(note, width), fontsize="medium")
    return save(fig, path)


def intervals_figure(metrics: Mapping[str, Mapping[str, tuple[float, float, float]]], colors: Mapping[str, str],
                     path: Path, *, title: str) -> Path:
    """One panel per metric (``metrics``: metric -> arm -> (point, low, high)): each arm's point estimate
    with its confidence interval as a horizontal bar, in rliable's style."""
    fig, axes = _panels(len(metrics), width=4.4, height=max(2.4, 0.5 * max(len(a) for a in metrics.values()) + 1.4))
    for ax, (metric, arms) in zip(axes, metrics.items(), strict=True):
        names = list(arms)
        for i, arm in enumerate(names):
            point, low, high = arms[arm]
            ax.barh(i, high - low, left=low, height=0.6, color=colors[arm], alpha=0.75)
            ax.plot([point, point], [i - 0.3, i + 0.3], color="black", linewidth=1.5)
        ax.set_yticks(range(len(names)), names, fontsize="small")
        ax.invert_yaxis()
        ax.set_title(metric, fontsize="medium")
        ax.grid(True, axis="x", alpha=0.3)
    fig.suptitle(title, fontsize="medium")
    return save(fig, path)


def profile_figure(taus: np.ndarray, profiles: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                   colors: Mapping[str, str], path: Path, *, title: str, xlabel: str) -> Path:
    """Performance profiles (``profiles``: arm -> (fraction, low, high) at each of ``taus``)."""
    fig, (ax,) = _panels(1, width=5.6, height=3.8)
    for arm, (profile, low, high) in profiles.items():
        ax.plot(taus, profile, color=colors[arm], label=arm, linewidth=1.5)
        ax.fill_between(taus, low, high, color=colors[arm], alpha=0.2, linewidth=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of runs with score > τ")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.set_title(title, fontsize="medium")
    _legend(fig, [ax])
    return save(fig, path)


def improvement_figure(pairs: Sequence[tuple[str, str, float, float, float]], path: Path, *, title: str) -> Path:
    """The probability of improvement of X over Y for each pair (x, y, point, low, high): the point as a dot
    with its value written beside it, so that 0 and 1 (one arm's runs all above the other's) and intervals
    of no width stay visible, and its interval as a bar."""
    fig, (ax,) = _panels(1, width=5.6, height=max(2.4, 0.45 * len(pairs) + 1.4))
    for i, (_, _, point, low, high) in enumerate(pairs):
        ax.barh(i, high - low, left=low, height=0.6, color="C0", alpha=0.6)
        ax.plot([point], [i], marker="o", color="black", markersize=5)
        ax.annotate(f"{point:.2f}", (point, i), xytext=(6 if point < 0.8 else -6, 6), textcoords="offset points",
                    ha="left" if point < 0.8 else "right", fontsize="x-small")
    ax.set_yticks(range(len(pairs)), [f"P({x} > {y})" for x, y, *_ in pairs], fontsize="small")
    ax.invert_yaxis()
    ax.axvline(0.5, color="black", linestyle="--", linewidth=1.0)
    ax.set_xlim(-0.03, 1.03)
    ax.set_xlabel("probability of improvement")
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title(title, fontsize="medium")
    return save(fig, path)


__all__ = ["Band", "Bar", "bars_figure", "curves_figure", "improvement_figure", "intervals_figure",
           "profile_figure", "save"]
