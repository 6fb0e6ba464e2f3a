"""Metrics over seeds: sample complexity statistics and bootstrap confidence intervals."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def bootstrap_ci(values: Sequence[float], *, confidence: float = 0.95, resamples: int = 10_000,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean (resampling seeds with replacement)."""
    data = np.asarray(values, dtype=float)
    if data.size == 0:
        raise ValueError("no values")
    rng = np.random.default_rng(seed)
    means = rng.choice(data, size=(resamples, data.size), replace=True).mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha))


def censored_sample_complexity(reached: Sequence[int | None], budgets: Sequence[int]) -> np.ndarray:
    """Per-seed sample complexity where a seed that never reached the target counts as its budget
    (a lower bound on its true value), so failures are never dropped from a mean."""
    return np.asarray([b if r is None else r for r, b in zip(reached, budgets, strict=True)], dtype=float)
