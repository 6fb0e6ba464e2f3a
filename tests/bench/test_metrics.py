import json

import numpy as np
import pytest

from siac.bench.metrics import bootstrap_ci, censored_sample_complexity
from siac.bench.summarize import main


def test_bootstrap_ci_brackets_the_mean_and_shrinks_with_more_seeds():
    rng = np.random.default_rng(0)
    few, many = rng.normal(100, 10, 3), rng.normal(100, 10, 300)
    lo_few, hi_few = bootstrap_ci(few)
    lo_many, hi_many = bootstrap_ci(many)
    assert lo_few <= few.mean() <= hi_few and lo_many <= many.mean() <= hi_many
    assert hi_many - lo_many < hi_few - lo_few
    assert bootstrap_ci([5.0, 5.0]) == (5.0, 5.0)
    with pytest.raises(ValueError):
        bootstrap_ci([])


def test_censored_sample_complexity_counts_failures_at_their_budget():
    np.testing.assert_array_equal(censored_sample_complexity([1000, None], [5000, 3000]), [1000.0, 3000.0])


def test_summarize_runs(tmp_path, capsys):
    for seed, sc in ((0, 2000), (1, None)):
        run = tmp_path / f"s{seed}"
        run.mkdir()
        (run / "summary.json").write_text(json.dumps({
            "env_id": "Pendulum-v1", "algo": "siac", "seed": seed, "target_return": -400.0,
            "sample_complexity": sc, "total_env_steps": 4000, "final_mean_return": -300.0,
            "best_mean_return": -250.0, "wall_time_s": 360.0}))
        (run / "evaluations.csv").write_text(
            "env_steps,mean_return,std_return,n_episodes,wall_time_s\n1000,-900,10,5,1\n2000,-350,10,5,2\n"
            "4000,-300,10,5,3\n")
    assert main([str(tmp_path / "s0"), str(tmp_path / "s1"), "--png", str(tmp_path / "c.png")]) == 0
    out = capsys.readouterr().out
    assert "reached by 1 of 2 seeds" in out and "not reached" in out and "3,000" in out
    assert "a lower bound): 3,000" in out  # seed 1 counted at its budget of 4,000
    assert (tmp_path / "c.png").stat().st_size > 1000
    assert main([str(tmp_path / "s0")]) == 0
    out = capsys.readouterr().out
    assert "mean sample complexity: 2,000" in out and "lower bound" not in out
    assert "with fewer than 10 seeds the bootstrap interval is too narrow" in out


def test_summarize_a_run_in_progress(tmp_path, capsys):
    run = tmp_path / "live"
    run.mkdir()
    (run / "config.yaml").write_text("algo: siac\nenv_id: Pendulum-v1\nseed: 7\ntarget_return: -400.0\n")
    (run / "evaluations.csv").write_text(
        "env_steps,mean_return,std_return,n_episodes,wall_time_s\n1000,-900,10,5,1\n2000,-350,10,5,2\n")
    assert main([str(run)]) == 0
    out = capsys.readouterr().out
    assert "| 7 | 2,000 | 2,000 | -350.0 | -350.0 | 0.00 | in progress |" in out
