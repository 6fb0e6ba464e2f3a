"""The report's figures: what they draw, checked on the drawn figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import pytest

from siac.bench import report_figures
from siac.bench.report_figures import Bar, bars_figure


def test_a_censored_bars_reached_label_stays_inside_its_panel(tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr(report_figures, "save", lambda fig, path: drawn.append(fig) or path)
    bars = {"always": Bar(40_000, 10_000, 3, 3), "half": Bar(185_504, 20_500, 1, 2),
            "never": Bar(200_000, 0, 0, 3)}
    bars_figure({"task": bars}, {"always": "C0", "half": "C1", "never": "C2"}, tmp_path / "bars.png",
                title="sample complexity")
    fig = drawn[0]
    fig.canvas.draw()
    ax = fig.axes[0]
    panel = ax.get_window_extent()
    labels = [text for text in ax.texts if "/" in text.get_text()]
    assert sorted(text.get_text() for text in labels) == ["0/3", "1/2"]
    for label in labels:
        box = label.get_window_extent()
        clearance = box.height / 2  # the label's white box would hide the frame line
        assert box.y1 + clearance <= panel.y1 and box.y0 >= panel.y0, label.get_text()
    assert ax.get_ylim()[0] == pytest.approx(0)
