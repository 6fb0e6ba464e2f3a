"""The soak script's slope and verdict (``benchmarks/soak.py``), on readings whose least-squares slopes are
worked out by hand."""

from __future__ import annotations

import pytest

from tests.benchmarks.scripts import load


def _script():
    return load("soak")


def _rows(*readings: tuple[int, int | None, float]) -> list:
    row = _script().Row
    return [row(launch, 60.0 * i, samplings, rss) for i, (launch, samplings, rss) in enumerate(readings)]


def test_the_slope_is_fitted_after_the_buffer_is_full_in_mib_per_100000_samplings():
    # Before the buffer is full (M = 1,000) the memory grows, and rows without samplings are the start:
    # neither is fitted. From 1,000 on: x = 0, 1, 2 (hundred thousands), y = 100, 101, 102.5, so
    # Sxy = (-1)(-7/6) + 0 + (1)(4/3) = 2.5, Sxx = 2, slope 1.25 MiB per 100,000.
    rows = _rows((1, None, 40.0), (1, 0, 50.0), (1, 500, 80.0), (1, 1_000, 100.0), (1, 101_000, 101.0),
                 (1, 201_000, 102.5))
    soak = _script()
    assert soak.rss_slope(rows, buffer_size=1_000) == pytest.approx(1.25)
    assert soak.verdict(soak.rss_slope(rows, buffer_size=1_000)) == "growing"


def test_each_launch_has_its_own_level_and_counts_from_its_first_own_round():
    # A launch's first reading (the process still loading, the samplings those of the last launch) is
    # dropped. Launch 1: x = 1, 3, y = 300, 301 (Sxy = 1, Sxx = 2). Launch 2 resumes at 300,000 about
    # 100 MiB lower: x = 4, 5, 6, y = 200, 200.25, 200.5 (Sxy = 0.5, Sxx = 2). Pooled: (1 + 0.5) / (2 + 2)
    # = 0.375, below 1 MiB: flat. One intercept for both would have fitted a fall of about 30 MiB per 100,000.
    rows = _rows((1, 0, 250.0), (1, 100_000, 300.0), (1, 300_000, 301.0), (2, 300_000, 150.0),
                 (2, 400_000, 200.0), (2, 500_000, 200.25), (2, 600_000, 200.5))
    soak = _script()
    slope = soak.rss_slope(rows, buffer_size=65_536)
    assert slope == pytest.approx(0.375)
    assert soak.verdict(slope) == "flat"


def test_a_shrinking_memory_is_flat_and_too_few_readings_decide_nothing():
    soak = _script()
    shrinking = _rows((1, 0, 400.0), (1, 100_000, 500.0), (1, 200_000, 490.0))
    assert soak.rss_slope(shrinking, buffer_size=1) == pytest.approx(-10.0)
    assert soak.verdict(-10.0) == "flat"
    assert soak.verdict(1.0) == "growing" and soak.verdict(0.999) == "flat"
    only_one = _rows((1, 10, 1.0), (1, 200_000, 500.0))  # the launch's first row is not fitted
    assert soak.rss_slope(only_one, buffer_size=1) is None
    assert soak.verdict(None) == "undetermined"
