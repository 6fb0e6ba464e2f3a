"""Metrics over seeds: sample complexity statistics and bootstrap confidence intervals."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

FEW_SEEDS = 10
"""Below this many seeds a percentile bootstrap interval over seeds undercovers: resampling a handful of
observed values cannot produce the spread of the population, so reports say so next to such intervals."""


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


def first_crossing(steps: Sequence[int], returns: Sequence[float], target: float) -> int | None:
    """The paper's sample complexity (Section VII-A): the samplings of the first evaluation whose mean return
    reaches ``target``; None where no evaluation does (the run is censored at its budget)."""
    for step, value in zip(steps, returns, strict=True):
        if value >= target:
            return int(step)
    return None


def sustained_crossing(steps: Sequence[int], returns: Sequence[float], target: float, consecutive: int) -> int | None:
    """A sample complexity that one lucky evaluation cannot set: the samplings of the first evaluation from
    which on ``consecutive`` evaluations in a row (it included) reach ``target``. None where no such run of
    evaluations exists, which includes a run that reaches the target with fewer than ``consecutive``
    evaluations left (censored: whether the target would have held is not known)."""
    if consecutive < 1:
        raise ValueError(f"consecutive must be at least 1, got {consecutive}")
    values = list(returns)
    if len(values) != len(steps):
        raise ValueError("one return per evaluation needed")
    for i in range(len(values) - consecutive + 1):
        if all(v >= target for v in values[i:i + consecutive]):
            return int(steps[i])
    return None


def difference_ci(a: Sequence[float], b: Sequence[float], *, confidence: float = 0.95, resamples: int = 10_000,
                  seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of mean(a) - mean(b), resampling the seeds of each arm
    independently. With few seeds per arm the interval is too narrow (the bootstrap cannot see beyond the
    values it has), so read it next to :func:`minimum_detectable_difference`."""
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.size == 0 or y.size == 0:
        raise ValueError("no values")
    rng = np.random.default_rng(seed)
    diffs = (rng.choice(x, size=(resamples, x.size)).mean(axis=1)
             - rng.choice(y, size=(resamples, y.size)).mean(axis=1))
    alpha = (1.0 - confidence) / 2.0
    return float(np.quantile(diffs, alpha)), float(np.quantile(diffs, 1.0 - alpha))


def student_t_cdf(t: float, df: int) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom (Simpson's rule on the density)."""
    if df < 1:
        raise ValueError("df must be >= 1")
    log_norm = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    # Substituting t = tan(u) keeps the integration range finite: P(0 < T <= t) = int_0^atan(t) f(tan u) sec^2 u du.
    upper = math.atan(abs(t))
    steps = 2000
    u = np.linspace(0.0, upper, steps + 1)
    x = np.tan(u)
    integrand = np.exp(log_norm - (df + 1) / 2 * np.log1p(x * x / df)) / np.cos(u) ** 2
    weights = np.ones(steps + 1)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    half = float((upper / steps / 3.0) * np.dot(weights, integrand))
    return 0.5 + half if t >= 0 else 0.5 - half


def student_t_quantile(p: float, df: int) -> float:
    """The p-quantile of Student's t with ``df`` degrees of freedom (bisection on :func:`student_t_cdf`)."""
    if not 0.0 < p < 1.0:
        raise ValueError("p must be in (0, 1)")
    low, high = -1e3, 1e3
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if student_t_cdf(mid, df) < p else (low, mid)
    return 0.5 * (low + high)


def pooled_std(a: Sequence[float], b: Sequence[float]) -> float:
    """The per-seed standard deviation of two arms of at least two seeds each, their variances (ddof 1)
    pooled with equal weights, as the t-test of :func:`minimum_detectable_difference` assumes."""
    if len(a) < 2 or len(b) < 2:
        raise ValueError("need at least two seeds per arm")
    return float(np.sqrt((np.var(a, ddof=1) + np.var(b, ddof=1)) / 2))


def minimum_detectable_difference(std: float, n_per_arm: int, *, alpha: float = 0.05, power: float = 0.8) -> float:
    """The smallest true difference of means that a two-sided two-sample t-test at level ``alpha`` detects
    with probability ``power``, for two arms of ``n_per_arm`` seeds whose per-seed values have standard
    deviation ``std``: (t_{1-alpha/2} + t_{power}) * std * sqrt(2 / n), with 2n - 2 degrees of freedom."""
    if n_per_arm < 2:
        raise ValueError("need at least two seeds per arm")
    df = 2 * n_per_arm - 2
    return (student_t_quantile(1 - alpha / 2, df) + student_t_quantile(power, df)) * std * math.sqrt(2 / n_per_arm)


def permutation_p_value(a: Sequence[float], b: Sequence[float],
                        alternative: Literal["two-sided", "greater", "less"] = "two-sided") -> float:
    """Exact permutation p-value of the difference of means mean(a) - mean(b): the share of all relabellings
    of the pooled seeds whose difference is at least as extreme as the observed one. ``alternative``:
    "two-sided" counts |difference| >= the observed |difference|; "greater" (a's mean above b's) counts
    difference >= observed; "less" counts difference <= observed. With 3 seeds per arm the smallest possible
    value is 2/20 = 0.1 two-sided and 1/20 = 0.05 one-sided."""
    if alternative not in ("two-sided", "greater", "less"):
        raise ValueError(f"alternative must be 'two-sided', 'greater' or 'less', got {alternative!r}")
    x, y = list(map(float, a)), list(map(float, b))
    pooled, n = x + y, len(x)
    observed = float(np.mean(x) - np.mean(y))
    tolerance = 1e-9 * max(1.0, abs(observed))
    total = sum(pooled)
    count = tries = 0
    for chosen in itertools.combinations(range(len(pooled)), n):
        first = sum(pooled[i] for i in chosen)
        diff = first / n - (total - first) / len(y)
        if alternative == "two-sided":
            count += abs(diff) >= abs(observed) - tolerance
        elif alternative == "greater":
            count += diff >= observed - tolerance
        else:
            count += diff <= observed + tolerance
        tries += 1
    return count / tries
