"""Tests for siac.core.plotting: drawing learning curves from evaluations read by siac.core.rundir."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from siac.core.plotting import _samplings_label, plot_learning_curve, plot_paired_runs, plot_runs
from siac.core.rundir import EVALUATION_SCALARS, read_evaluations

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def write_csv(path: Path, steps: list[int], means: list[float], header: str | None = None) -> Path:
    lines = [header or ",".join(EVALUATION_SCALARS)]
    for i, (s, m) in enumerate(zip(steps, means, strict=True)):
        lines.append(f"{s},{m},{abs(m) * 0.1 + 1.0},10,{1.5 * (i + 1)}")
    path.write_text("\n".join(lines) + "\n")
    return path


def assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 5_000


def test_read_evaluations(tmp_path):
    path = write_csv(tmp_path / "e.csv", [0, 1000, 2000], [-1200.0, -800.5, -300.25])
    data = read_evaluations(path)
    np.testing.assert_array_equal(data.env_steps, [0, 1000, 2000])
    assert data.env_steps.dtype == np.int64 and data.mean_return.dtype == np.float64
    np.testing.assert_allclose(data.mean_return, [-1200.0, -800.5, -300.25])
    np.testing.assert_array_equal(data.n_episodes, [10, 10, 10])
    assert data.episode_returns == (None, None, None)  # a file without the column


def test_wrong_header_is_a_clear_error(tmp_path):
    path = write_csv(tmp_path / "bad.csv", [0, 1], [0.0, 1.0], header="step,return,std,n,time")
    with pytest.raises(ValueError, match="not an evaluation CSV.*env_steps"):
        read_evaluations(path)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match="empty file"):
        read_evaluations(empty)


def test_plot_learning_curve(tmp_path):
    steps = list(range(0, 20_001, 2_000))
    means = list(np.linspace(-1400.0, -150.0, len(steps)))
    csv = write_csv(tmp_path / "evaluations.csv", steps, means)
    out = plot_learning_curve(csv, tmp_path / "plots" / "curve.png", title="Pendulum-v1", target=-400.0)
    assert out == tmp_path / "plots" / "curve.png"
    assert_png(out)
    # without a target, and with a target never reached
    assert_png(plot_learning_curve(csv, tmp_path / "no_target.png", title="t"))
    assert_png(plot_learning_curve(csv, tmp_path / "unreached.png", title="t", target=1e6))


def test_plot_learning_curve_without_rows(tmp_path):
    csv = write_csv(tmp_path / "evaluations.csv", [], [])
    with pytest.raises(ValueError, match="no evaluations"):
        plot_learning_curve(csv, tmp_path / "x.png", title="t")


def test_plot_runs(tmp_path):
    rng = np.random.default_rng(0)
    runs: dict[str, list[Path]] = {}
    for algo, length in (("SIAC", 10), ("SAC", 8)):
        runs[algo] = []
        for seed in range(3):
            n = length + seed  # runs of different lengths and step grids
            steps = [int(s) for s in np.linspace(0, 1000 * n, n) + 37 * seed]
            means = list(np.linspace(-1000, 250, n) + rng.normal(0, 20, n))
            runs[algo].append(write_csv(tmp_path / f"{algo}_{seed}.csv", steps, means))
    out = plot_runs(runs, tmp_path / "compare.png", title="comparison", target=200.0)
    assert_png(out)


def test_plot_runs_errors(tmp_path):
    with pytest.raises(ValueError, match="at least one group"):
        plot_runs({}, tmp_path / "x.png", title="t")
    with pytest.raises(ValueError, match="no runs"):
        plot_runs({"SIAC": []}, tmp_path / "x.png", title="t")
    a = write_csv(tmp_path / "a.csv", [0, 10], [0.0, 1.0])
    b = write_csv(tmp_path / "b.csv", [20, 30], [0.0, 1.0])
    with pytest.raises(ValueError, match="no environment steps in common"):
        plot_runs({"SIAC": [a, b]}, tmp_path / "x.png", title="t")


def test_plot_paired_runs(tmp_path):
    a = write_csv(tmp_path / "a.csv", [0, 1000, 2000], [-500.0, 100.0, 250.0])
    b = write_csv(tmp_path / "b.csv", [0, 1000, 2000, 3000], [-400.0, -100.0, 50.0, 210.0])
    c = write_csv(tmp_path / "c.csv", [0, 1500], [-300.0, -200.0])
    out = plot_paired_runs({"seed 0": {"L5": a, "no mixed": b}, "seed 1": {"no mixed": c}},
                           tmp_path / "paired.png", title="pairs", target=200.0)
    assert_png(out)


def test_plot_paired_runs_errors(tmp_path):
    with pytest.raises(ValueError, match="at least one panel"):
        plot_paired_runs({}, tmp_path / "x.png", title="t")
    with pytest.raises(ValueError, match="no runs"):
        plot_paired_runs({"seed 0": {}}, tmp_path / "x.png", title="t")
    empty = write_csv(tmp_path / "e.csv", [], [])
    with pytest.raises(ValueError, match="no evaluations"):
        plot_paired_runs({"seed 0": {"L5": empty}}, tmp_path / "x.png", title="t")


@pytest.mark.parametrize(("value", "label"), [(0, "0"), (500, "500"), (20_000, "20k"), (150_000, "150k"),
                                              (1_500_000, "1.5M"), (-40_000, "-40k")])
def test_samplings_tick_labels_are_short(value, label):
    assert _samplings_label(value) == label
