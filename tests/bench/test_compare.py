import json
import math
from pathlib import Path

import numpy as np
import pytest

from siac.bench.compare import curve_mean, format_p, helper_usage, main
from siac.bench.metrics import (
    difference_ci,
    minimum_detectable_difference,
    permutation_p_value,
    student_t_cdf,
    student_t_quantile,
)
from siac.core.rundir import RunDirectory


@pytest.mark.parametrize(("p", "df", "expected"), [(0.975, 1, 12.7062), (0.975, 4, 2.7764), (0.8, 4, 0.9410),
                                                   (0.975, 30, 2.0423), (0.5, 7, 0.0), (0.025, 4, -2.7764)])
def test_student_t_quantiles_match_the_tables(p, df, expected):
    assert student_t_quantile(p, df) == pytest.approx(expected, abs=2e-4)


def test_student_t_cdf_of_one_degree_of_freedom_is_the_cauchy_cdf():
    for t in (-3.0, -0.5, 0.0, 1.0, 10.0):
        assert student_t_cdf(t, 1) == pytest.approx(0.5 + math.atan(t) / math.pi, abs=1e-7)


def test_minimum_detectable_difference_by_hand():
    # three seeds per arm: (t_0.975,4 + t_0.8,4) * std * sqrt(2/3) = (2.7764 + 0.9410) * 1000 * 0.8165
    assert minimum_detectable_difference(1000.0, 3) == pytest.approx(3035.3, abs=0.5)
    assert minimum_detectable_difference(1000.0, 50) < minimum_detectable_difference(1000.0, 3) / 5
    with pytest.raises(ValueError):
        minimum_detectable_difference(1.0, 1)


def test_permutation_p_value_by_hand():
    # 3 vs 3 fully separated: only the observed split and its mirror are as extreme, 2 of 20
    assert permutation_p_value([1, 2, 3], [4, 5, 6]) == pytest.approx(0.1)
    assert permutation_p_value([1, 2, 3], [1, 2, 3]) == pytest.approx(1.0)
    # 2 vs 2, [1, 4] vs [2, 3]: observed |2.5 - 2.5| = 0, so every split is at least as extreme
    assert permutation_p_value([1, 4], [2, 3]) == pytest.approx(1.0)
    # [0, 10] vs [1, 2]: |5 - 1.5| = 3.5, and every split of the pooled four is at least that far apart (3.5-5.5)
    assert permutation_p_value([0, 10], [1, 2]) == pytest.approx(1.0)
    # [0, 1] vs [10, 12]: only the observed split and its mirror reach 10.5
    assert permutation_p_value([0, 1], [10, 12]) == pytest.approx(2 / 6)


def test_one_sided_permutation_p_value_counts_one_tail_by_hand():
    # 3 vs 3 fully separated, a below b: the observed split alone is that low (1 of 20); every split is at
    # least as high as it (20 of 20)
    assert permutation_p_value([1, 2, 3], [4, 5, 6], "less") == pytest.approx(1 / 20)
    assert permutation_p_value([1, 2, 3], [4, 5, 6], "greater") == pytest.approx(1.0)
    assert permutation_p_value([4, 5, 6], [1, 2, 3], "greater") == pytest.approx(1 / 20)
    # [0, 10] vs [1, 2]: +3.5; the six splits give -5.5, -4.5, -3.5, +3.5, +4.5, +5.5: 3 are >= +3.5, 4 <= it
    assert permutation_p_value([0, 10], [1, 2], "greater") == pytest.approx(3 / 6)
    assert permutation_p_value([0, 10], [1, 2], "less") == pytest.approx(4 / 6)
    with pytest.raises(ValueError, match="alternative"):
        permutation_p_value([1, 2], [3, 4], "two_sided")


def test_difference_ci_of_constant_arms_is_their_difference_and_brackets_it_otherwise():
    assert difference_ci([5.0, 5.0], [3.0, 3.0]) == (2.0, 2.0)
    rng = np.random.default_rng(1)
    a, b = rng.normal(10, 1, 20), rng.normal(8, 1, 20)
    low, high = difference_ci(a, b)
    assert low < a.mean() - b.mean() < high and low > 0


def write_run(path, seed, sc, budget=4000, helper_rounds=None, returns=(-900, -300)):
    path.mkdir(parents=True)
    (path / "summary.json").write_text(json.dumps({
        "env_id": "Pendulum-v1", "algo": "siac", "seed": seed, "target_return": -400.0, "sample_complexity": sc,
        "total_env_steps": budget, "final_mean_return": -300.0, "best_mean_return": -250.0, "wall_time_s": 60.0}))
    (path / "evaluations.csv").write_text(
        f"env_steps,mean_return,std_return,n_episodes,wall_time_s\n1000,{returns[0]},10,5,1\n4000,{returns[1]},10,5,3\n")
    if helper_rounds is not None:
        lines = ["env_steps,exploration_reward,best_exploration_reward,helper_enabled,helper_round_samples,"
                 "helper_samples"]
        steps = total = 0
        for samples in helper_rounds:
            steps += 100 + samples
            total += samples
            below = 1.0 if samples else 2.0  # R < R* = 2 in the rounds the helper explores
            lines.append(f"{steps},{below},2.0,{int(samples > 0)},{samples},{total}")
        (path / "progress.csv").write_text("\n".join(lines) + "\n")


def test_curve_mean_is_the_mean_evaluated_return(tmp_path):
    write_run(tmp_path / "r", 0, 2000)
    assert curve_mean(RunDirectory(tmp_path / "r").read_evaluations()) == pytest.approx(-600.0)


def test_helper_usage_counts_rounds_periods_and_share(tmp_path):
    write_run(tmp_path / "r", 0, 2000, helper_rounds=[0, 100, 100, 0, 50, 0])
    usage = helper_usage(RunDirectory(tmp_path / "r").read_progress())
    assert usage["rounds"] == 6 and usage["rounds_below_best"] == 3
    assert usage["rounds_on"] == 3 and usage["periods"] == 2
    assert usage["longest_period"] == 2 and usage["first_on_samplings"] == 300
    assert usage["helper_samples"] == 250 and usage["samplings"] == 850
    assert usage["helper_share"] == pytest.approx(250 / 850)


def test_helper_usage_of_a_run_without_a_helper_counts_only_r_below_r_star(tmp_path):
    (tmp_path / "progress.csv").write_text(
        "env_steps,exploration_reward,best_exploration_reward\n100,-1.0,-1.0\n200,-1.5,-1.0\n300,-0.5,-0.5\n")
    usage = helper_usage(RunDirectory(tmp_path).read_progress())
    assert usage["rounds"] == 3 and usage["rounds_below_best"] == 1 and usage["rounds_on"] is None


def test_compare_two_arms(tmp_path, capsys):
    for seed, sc in ((0, 1000), (1, 2000), (2, None)):
        write_run(tmp_path / f"a{seed}", seed, sc, helper_rounds=[0, 100, 0])
        write_run(tmp_path / f"b{seed}", seed, 3000 if seed == 1 else None)
    args = ["--arm", "A", *(str(tmp_path / f"a{s}") for s in range(3)),
            "--arm", "B", *(str(tmp_path / f"b{s}") for s in range(3)), "--png", str(tmp_path / "c.png"),
            "--per-seed-png", str(tmp_path / "p.png"), "--markdown", str(tmp_path / "c.md")]
    assert main(args) == 0
    out = capsys.readouterr().out
    # A: 1000, 2000, 4000 (censored) -> 2333; B: 4000, 3000, 4000 -> 3667
    assert "| A | 3 | 2 | 0: 1,000, 1: 2,000, 2: — | 2,333 |" in out
    assert "A − B: -1,333 samplings (-36 % of B's mean)" in out
    # |sum of A's three - 9000| >= 2000 for 8 of the 20 splits of the pooled six
    assert "permutation p = 0.40" in out and "80 % power" not in out
    # one-sided: A's three sum to at most 7,000 in 4 of the 20 splits (1,000 + 2,000 with each 4,000; 1,000 +
    # 2,000 + 3,000)
    assert "one-sided (A needs fewer) 0.20." in out
    assert "3 seed(s) count at their budget" in out  # one of A, two of B
    assert "the smallest they can be with 3 against 3 seeds is 0.10" in out
    # equal curves: a difference of 0 in the mean over evaluations, and no detectable difference to speak of
    assert "A − B, mean over evaluations: +0.0;" in out and "In the mean over evaluations" not in out
    assert "| A | 0 | 3 | 1 | 1 | 1 | 1 | 300 | 100 of 400 (25.0 %) |" in out
    # every run's evaluations are -900 and -300 (mean -600), its summary's last evaluation -300
    assert "| A | -600.0 (-600.0 to -600.0) | -300.0 (-300.0 to -300.0) |" in out
    assert (tmp_path / "p.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "c.png").stat().st_size > 1000 and (tmp_path / "c.md").read_text().strip() == out.split(
        "\nfigure:")[0].strip()


def test_compare_of_arms_that_never_reached_the_target_compares_their_returns(tmp_path, capsys):
    for seed in (0, 1):
        write_run(tmp_path / f"a{seed}", seed, None, returns=(-900, -300 + 100 * seed))  # curve means -600, -550
        write_run(tmp_path / f"b{seed}", seed, None, returns=(-900, -700 - 100 * seed))  # -800, -850
    assert main(["--arm", "A", str(tmp_path / "a0"), str(tmp_path / "a1"),
                 "--arm", "B", str(tmp_path / "b0"), str(tmp_path / "b1")]) == 0
    out = capsys.readouterr().out
    assert "No seed of either arm reached the target" in out
    assert "samplings (" not in out and "pooled per-seed std of" not in out  # a budget-only difference is no result
    # -575 - (-825) = +250; the observed split and its mirror are the only ones that extreme: 2 of 6
    assert "A − B, mean over evaluations: +250.0;" in out and "permutation p = 0.33, one-sided (A above) 0.17." in out
    # pooled std of the curve means: sqrt((1250 + 1250) / 2) = 35.4
    assert "(pooled per-seed std 35.4)" in out


def test_compare_gives_the_detectable_difference_when_every_seed_reached_the_target(tmp_path, capsys):
    for seed, (a, b) in enumerate(((1000, 3000), (2000, 4000))):
        write_run(tmp_path / f"a{seed}", seed, a)
        write_run(tmp_path / f"b{seed}", seed, b)
    assert main(["--arm", "A", str(tmp_path / "a0"), str(tmp_path / "a1"),
                 "--arm", "B", str(tmp_path / "b0"), str(tmp_path / "b1")]) == 0
    out = capsys.readouterr().out
    # both arms' std is 707.1, so is the pooled one
    mdd = minimum_detectable_difference(float(np.std([1000, 2000], ddof=1)), 2)
    assert f"pooled per-seed std of 707, a two-sided t-test at 5 % detects a true difference of {mdd:,.0f}" in out
    assert "count at their budget, so" not in out


def test_compare_waits_for_runs_in_progress(tmp_path, capsys):
    write_run(tmp_path / "a", 0, 1000)
    live = tmp_path / "b"
    live.mkdir()
    (live / "config.yaml").write_text("algo: siac\nenv_id: Pendulum-v1\nseed: 1\ntarget_return: -400.0\n")
    (live / "evaluations.csv").write_text("env_steps,mean_return,std_return,n_episodes,wall_time_s\n1000,-900,10,5,1\n")
    assert main(["--arm", "A", str(tmp_path / "a"), "--arm", "B", str(live)]) == 0
    out = capsys.readouterr().out
    assert "the comparison waits for them" in out and "permutation" not in out


def test_compare_needs_two_arms(tmp_path):
    write_run(tmp_path / "a", 0, 1000)
    with pytest.raises(SystemExit):
        main(["--arm", "A", str(tmp_path / "a")])


RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results"


def test_compare_of_the_committed_lunarlander_runs_gives_the_pinned_report(capsys):
    """The report compare gives for the committed LunarLander run directories, pinned word for word (its text
    in data/), so that no change to how run directories are read can change its numbers."""
    ll = RESULTS / "lunarlander"
    assert main(["--arm", "L5", *(str(ll / f"l5-s{s}") for s in range(3)),
                 "--arm", "l5-no-mixed", *(str(ll / f"l5-no-mixed-s{s}") for s in range(3))]) == 0
    expected = (Path(__file__).parent / "data" / "compare-lunarlander-l5.txt").read_text()
    assert capsys.readouterr().out == expected


def test_summaries_comparisons_and_figures_read_each_file_once_through_the_run_directory(tmp_path, monkeypatch,
                                                                                         capsys):
    from siac.bench import summarize
    from siac.core import rundir

    reads = []
    read_table = rundir._read_table
    monkeypatch.setattr(rundir, "_read_table", lambda path: reads.append(path.relative_to(tmp_path)) or
                        read_table(path))
    for seed in (0, 1):
        write_run(tmp_path / f"a{seed}", seed, 1000, helper_rounds=[0, 100])
        write_run(tmp_path / f"b{seed}", seed, None)
    arms = ["--arm", "A", str(tmp_path / "a0"), str(tmp_path / "a1"), "--arm", "B", str(tmp_path / "b0"),
            str(tmp_path / "b1")]
    assert main([*arms, "--png", str(tmp_path / "c.png"), "--per-seed-png", str(tmp_path / "p.png")]) == 0
    assert sorted(map(str, reads)) == ["a0/evaluations.csv", "a0/progress.csv", "a1/evaluations.csv",
                                       "a1/progress.csv", "b0/evaluations.csv", "b1/evaluations.csv"]
    reads.clear()
    assert summarize.main([str(tmp_path / "a0"), str(tmp_path / "a1"), "--png", str(tmp_path / "s.png")]) == 0
    assert sorted(map(str, reads)) == ["a0/evaluations.csv", "a0/progress.csv", "a1/evaluations.csv",
                                       "a1/progress.csv"]
    assert "| 0 | 4,000 | 1,000 | -300.0 | -250.0 | 0.02 | finished |" in capsys.readouterr().out


def test_compare_prints_small_exact_p_values_with_significant_digits(tmp_path, capsys):
    # five against five curves that do not overlap: one-sided p = 1/252, two-sided 2/252
    for seed in range(5):
        write_run(tmp_path / f"a{seed}", seed, None, returns=(-900, -300 + 10 * seed))
        write_run(tmp_path / f"b{seed}", seed, None, returns=(-900, -700 - 10 * seed))
    assert main(["--arm", "A", *(str(tmp_path / f"a{s}") for s in range(5)),
                 "--arm", "B", *(str(tmp_path / f"b{s}") for s in range(5))]) == 0
    out = capsys.readouterr().out
    assert "permutation p = 0.0079, one-sided (A above) 0.004." in out
    assert "5 against 5 seeds is 0.0079 two-sided, 0.004 one-sided" in out
    assert format_p(0.4) == "0.40" and format_p(0.01) == "0.01"


@pytest.mark.parametrize("module", ["siac.bench.compare", "siac.bench.summarize"])
def test_help_describes_the_module_in_its_whole_first_paragraph(module, capsys):
    """``--help`` gives the module docstring's first paragraph, not its first line cut mid-sentence."""
    imported = __import__(module, fromlist=["main"])
    with pytest.raises(SystemExit):
        imported.main(["--help"])
    printed = "".join(capsys.readouterr().out.split())  # argparse rewraps, breaking lines after hyphens
    first_paragraph = "".join(imported.__doc__.split("\n\n")[0].split())
    assert first_paragraph.endswith(".") and first_paragraph in printed
