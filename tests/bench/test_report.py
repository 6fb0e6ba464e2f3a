"""siac report on synthetic run directories written by the run directory's own writer: every number against a
hand-computed value, censored runs counted at their budget, byte-identical output without the results store,
and every figure drawn."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from siac.bench.report import REPORT_NAME, Report
from siac.bench.store import STORE_NAME, Store
from siac.cli import main
from siac.core.rundir import RunDirectory

SIAC_NETWORK = {"width": 16, "internal_layers": 2, "internal": "densenet", "activation": "hardswish",
                "combine": "add", "layout": "table-v"}
#: seed -> evaluated mean returns at 100, 200, ... samplings (target -400)
SIAC_RETURNS = {0: [-900, -390, -380, -370, -360],     # first 200, held from 200
                1: [-900, -800, -390, -500, -300],     # first 300, never held for 3 (censored)
                2: [-900, -800, -700, -390, -380],     # first 400, 2 evaluations left (censored)
                3: [-900, -800, -700, -600, -500],     # never reached
                4: [-1000, -900, -800, -700, -600]}    # never reached
PPO_RETURNS = {s: [-700, -450, -400, -350, -350 + 10 * s] for s in range(5)}  # first and held from 300


def write_run(path: Path, algo: str, preset: str | None, seed: int, returns: list[float], stds: list[float], *,
              params: int = 1234, finished: bool = True, env: str = "Pendulum-v1", target: float = -400.0) -> None:
    """A run directory as training leaves it, through RunDirectory's writer."""
    run = RunDirectory(path)
    config = {"algo": algo, **({} if preset is None else {"preset": preset}),
              "env_id": env, "gym_id": env, "make_kwargs": {}, "seed": seed,
              "device": "cpu", "target_return": target, "eval_every": 100, "eval_episodes": 2,
              "checkpoint_every": 100, "total_steps": 100 * len(returns)}
    if algo == "siac":
        config["siac"] = SIAC_NETWORK
    run.prepare(config)
    log = run.evaluations()
    for i, (mean, std) in enumerate(zip(returns, stds, strict=True)):
        log.append({"env_steps": 100 * (i + 1), "mean_return": mean, "std_return": std, "n_episodes": 2,
                    "wall_time_s": float(i), "episode_returns": [mean - std, mean + std]})
    if finished:
        run.write_summary({"env_id": env, "algo": algo, "seed": seed, "target_return": target,
                           "sample_complexity": None, "total_env_steps": 100 * len(returns),
                           "trainable_params": params, "wall_time_s": 1.0, "final_mean_return": returns[-1],
                           "best_mean_return": max(returns), "commit": "abc1234"})


def siac_params(capsys) -> int:
    assert main(["params", "--env", "Pendulum-v1", "--width", "16", "--json"]) == 0
    return json.loads(capsys.readouterr().out)["siac"]["total"]


def make_grid(directory: Path, censored_budget: int = 500, siac_params: int = 1234) -> Path:
    """DIR/runs/<arm>/Pendulum-v1/seed<s>: siac-l5 (2 of 5 seeds never reach the target; they ran for
    ``censored_budget`` samplings, the extra evaluations at -450), ppo (all reach it), and one unfinished
    ppo run."""
    for seed, returns in SIAC_RETURNS.items():
        returns = returns + [-450] * ((censored_budget - 500) // 100 if seed >= 3 else 0)
        stds = [50, 40, 30, 20, 10] + [10] * (len(returns) - 5)
        write_run(directory / "runs" / "siac-l5" / "Pendulum-v1" / f"seed{seed}", "siac", "l5", seed, returns, stds,
                  params=siac_params)
    for seed, returns in PPO_RETURNS.items():
        write_run(directory / "runs" / "ppo" / "Pendulum-v1" / f"seed{seed}", "ppo", "ppo-b", seed, returns, [5] * 5)
    write_run(directory / "runs" / "ppo" / "Pendulum-v1" / "seed5", "ppo", "ppo-b", 5, [-900, -800], [5, 5],
              finished=False)
    return directory


def table(markdown: str, heading: str, occurrence: int = 0) -> list[list[str]]:
    """The rows of the first table after the ``occurrence``-th line starting with ``heading``."""
    lines = markdown.splitlines()
    start = [i for i, line in enumerate(lines) if line.startswith(heading)][occurrence]
    rows, inside = [], False
    for line in lines[start + 1:]:
        if line.startswith("|"):
            inside = True
            rows.append([cell.strip() for cell in line.strip("|").split("|")])
        elif inside:
            break
    return [r for r in rows[2:]]  # without the header and the rule


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    directory = make_grid(tmp_path_factory.mktemp("report") / "grid")
    path = Report(directory).write()
    return directory, path.read_text()


def test_protocol_and_runs(report):
    directory, text = report
    assert dict(table(text, "## Protocol")) == {
        "tasks": "Pendulum-v1", "arms": "ppo, siac-l5", "seeds": "0-5", "runs": "11 (10 finished)",
        "evaluation interval (samplings)": "100", "episodes per evaluation": "2",
        "budget (samplings per run)": "200 (1 run), 500 (10 runs)", "targets": "Pendulum-v1: -400",
        "commits (finished runs)": "abc1234"}
    assert table(text, "## Runs") == [["Pendulum-v1", "ppo", "0-5", "5", "1"],
                                      ["Pendulum-v1", "siac-l5", "0-4", "5", "0"]]
    assert "- runs/ppo/Pendulum-v1/seed5: in progress, 2 evaluation(s)" in text


def test_curves_and_return_std_by_hand(report):
    _, text = report
    # ppo: last evaluations -350..-310 (mean -330, std sqrt(250)); curve means -450 + 2 s (mean -446, std sqrt(10))
    # siac: last -360, -300, -380, -500, -600 (mean -428, std sqrt(14520)); curve means -480, -578, -634, -700,
    # -800 (mean -638.4, std sqrt(14666.8))
    assert table(text, "## Learning curves") == [
        ["Pendulum-v1", "ppo", "5", "-330.0", "15.8", "-446.0", "3.2"],
        ["Pendulum-v1", "siac-l5", "5", "-428.0", "120.5", "-638.4", "121.1"]]
    # std_return: ppo 5 throughout; siac 50, 40, 30, 20, 10 (10 at the end, 30 on average)
    assert table(text, "## Standard deviation") == [["Pendulum-v1", "ppo", "5.0", "5.0"],
                                                    ["Pendulum-v1", "siac-l5", "10.0", "30.0"]]


def test_sample_complexity_counts_censored_runs_at_their_budget(report):
    _, text = report
    # first crossing: 200, 300, 400, >=500, >=500 -> mean 380, std sqrt(68000/4) = 130.4
    assert table(text, "## Sample complexity") == [
        ["Pendulum-v1", "ppo", "5/5", "0: 300, 1: 300, 2: 300, 3: 300, 4: 300", "300", "0"],
        ["Pendulum-v1", "siac-l5", "3/5", "0: 200, 1: 300, 2: 400, 3: ≥500, 4: ≥500", "380 (lower bound)", "130"]]
    # held for 3: 200, >=500 (never 3 in a row), >=500 (only 2 left), >=500, >=500 -> mean 440, std sqrt(18000)
    assert table(text, "### Robust variant") == [
        ["Pendulum-v1", "ppo", "5/5", "0: 300, 1: 300, 2: 300, 3: 300, 4: 300", "300", "0"],
        ["Pendulum-v1", "siac-l5", "1/5", "0: 200, 1: ≥500, 2: ≥500, 3: ≥500, 4: ≥500", "440 (lower bound)", "134"]]


def test_every_sample_complexity_number_moves_with_the_censored_runs_budget(tmp_path):
    """The two censored seeds ran to 800 samplings instead of 500: they count at 800."""
    text = Report(make_grid(tmp_path / "grid", censored_budget=800)).write().read_text()
    assert dict(table(text, "## Protocol"))["budget (samplings per run)"] == "200 (1 run), 500 (8 runs), 800 (2 runs)"
    # 200, 300, 400, 800, 800: mean 500, std sqrt(320000/4) = 282.8
    assert table(text, "## Sample complexity")[1] == [
        "Pendulum-v1", "siac-l5", "3/5", "0: 200, 1: 300, 2: 400, 3: ≥800, 4: ≥800", "500 (lower bound)", "283"]
    # 200, >=500, >=500 (seeds 1 and 2 kept a budget of 500), >=800, >=800: mean 560, std sqrt(252000/4) = 251.0
    assert table(text, "### Robust variant")[1] == [
        "Pendulum-v1", "siac-l5", "1/5", "0: 200, 1: ≥500, 2: ≥500, 3: ≥800, 4: ≥800", "560 (lower bound)", "251"]
    # --consecutive 2: seed 1 holds from 300? -390 then -500: no; seed 2 from 400 (-390, -380): 400
    text = Report(tmp_path / "grid", consecutive=2).write(tmp_path / "k2").read_text()
    assert table(text, "### Robust variant")[1][2:5] == [
        "2/5", "0: 200, 1: ≥500, 2: 400, 3: ≥800, 4: ≥800", "540 (lower bound)"]


def test_parameters_and_aggregates_by_hand(tmp_path, capsys):
    count = siac_params(capsys)
    text = Report(make_grid(tmp_path / "grid", siac_params=count)).write().read_text()
    assert table(text, "## Trainable parameters") == [
        ["Pendulum-v1", "3", "1", "ppo", "1,234", "the run's summary", "—"],
        ["Pendulum-v1", "3", "1", "siac-l5", f"{count:,}", "network from config.yaml", "—"]]
    # normalisation: 0 at the lowest return recorded (-1000, siac seed 4), 1 at the target -400
    assert table(text, "## Aggregates") == [["Pendulum-v1", "-1000.0", "-400.0"]]
    # IQM of the 5 normalised scores (x + 1000) / 600: the middle three.
    # ppo last: -340, -330, -320 -> 670/600; curve means -448, -446, -444 -> 554/600
    # siac last: -500, -380, -360 -> (500 + 620 + 640)/1800; curve means -700, -634, -578 -> (300+366+422)/1800
    iqm_rows = _next_table(text, "| arm | tasks | IQM return at budget |")
    assert [r[:3] + [r[4]] for r in iqm_rows] == [["ppo", "1", "1.117", "0.923"], ["siac-l5", "1", "0.978", "0.604"]]
    for r in iqm_rows:  # each interval brackets its point
        for point, interval in ((r[2], r[3]), (r[4], r[5])):
            low, high = map(float, interval.split(" to "))
            assert low <= float(point) <= high
    # fraction above score 1: every ppo run (-350..-310 > -400); siac 3 of 5 (-360, -300, -380)
    ppo, siac = _next_table(text, "| arm | fraction above score 1 |")
    assert ppo == ["ppo", "1.000", "1.000 to 1.000"] and siac[:2] == ["siac-l5", "0.600"]
    low, high = map(float, siac[2].split(" to "))
    assert low < 0.6 < high
    # P(ppo > siac): every ppo value beats -360, -380, -500, -600 and none beats -300: 20 of 25 pairs
    (pair,) = _next_table(text, "| X | Y | P(X > Y) |")
    assert pair[:3] == ["ppo", "siac-l5", "0.800"]


def _next_table(markdown: str, header: str) -> list[list[str]]:
    """The rows of the table whose header line starts with ``header``."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([cell.strip() for cell in line.strip("|").split("|")])
    return rows


def _files(directory: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(directory.iterdir())}


def test_deleting_the_store_gives_byte_identical_output(tmp_path, capsys):
    directory = make_grid(tmp_path / "grid")
    with Store(directory, create=True) as store:
        store.initialise('{"grid": "stand-in"}', [])
    assert main(["report", str(directory)]) == 0
    assert capsys.readouterr().out.strip() == f"report: {directory / 'report' / REPORT_NAME}"
    before = _files(directory / "report")
    (directory / STORE_NAME).unlink()
    for leftover in directory.glob(f"{STORE_NAME}-*"):  # the WAL's files
        leftover.unlink()
    assert main(["report", str(directory)]) == 0
    assert _files(directory / "report") == before
    assert set(before) == {REPORT_NAME, "curves.png", "return-std.png", "sample-complexity.png", "iqm.png",
                           "profiles.png", "improvement.png"}


def test_every_figure_is_drawn(report):
    import matplotlib.image

    directory, _ = report
    for png in sorted((directory / "report").glob("*.png")):
        pixels = matplotlib.image.imread(png)
        height, width = pixels.shape[:2]
        assert height >= 300 and width >= 400, png.name
        drawn = np.mean(np.any(pixels[..., :3] < 0.9, axis=-1))  # share of pixels that are not near-white
        assert drawn > 0.02, (png.name, drawn)


def test_levels_figure_and_a_plain_directory_of_runs(tmp_path):
    """Runs not in a grid's layout take their arm from algorithm and preset; arms of two of SIAC's levels give
    Fig. 9 with the change from one level to the next."""
    for seed in (0, 1):
        write_run(tmp_path / "runs" / f"l1-s{seed}", "siac", "l1", seed, [-900, -800, -390, -380], [1] * 4)
        write_run(tmp_path / "runs" / f"l5-s{seed}", "siac", "l5", seed, [-900, -390 + seed, -380, -370], [1] * 4)
    write_run(tmp_path / "runs" / "older" / "l5-wide-s0", "siac", None, 0, [-900, -800, -700, -390], [1] * 4)
    text = Report(tmp_path / "runs").write(tmp_path / "out").read_text()
    # a config.yaml without a preset (an older run) takes its arm from its directory's name
    assert dict(table(text, "## Protocol"))["arms"] == "l5-wide, siac-l1, siac-l5"
    # L1: 300 for both seeds; L5: 200 for both: -33.3 %
    assert _next_table(text, "| task | level | reached | mean | change |") == [
        ["Pendulum-v1", "L1 (siac-l1)", "2/2", "300", "—"], ["Pendulum-v1", "L5 (siac-l5)", "2/2", "200", "-33.3%"]]
    assert (tmp_path / "out" / "levels.png").stat().st_size > 10_000


def test_one_arm_against_the_others_by_hand(tmp_path):
    """siac-l5 (200, 300, 400, >=500, >=500; held for 3: 200, then >=500 four times) against ppo (300 each)."""
    directory = make_grid(tmp_path / "grid")
    text = Report(directory, against="siac-l5").write(tmp_path / "siac").read_text()
    # First crossing: 1 - 380/300 = -26.7 %, a bound since only siac's runs are censored (their true mean is
    # higher still). p: the 5 of the 10 pooled values (deviations from 300: -100, +100, +200, +200 and six 0s)
    # with a sum at most the observed 1,900 (deviation <= 400): all but the 15 that hold +100 and both +200s
    # and not -100 (C(6, 2) = 15), 237/252. Held for 3: 1 - 440/300 = -46.7 %; pooled 200, four 500s and five
    # 300s, sums <= 2,200: all but the 5 of the four 500s and a 300, 247/252.
    assert table(text, "### Sample complexity") == [
        ["Pendulum-v1", "ppo", "first crossing", "5 / 5", "380", "300", "at least 26.7 % more", "0.940", "—"],
        ["Pendulum-v1", "ppo", "held for 3", "5 / 5", "440", "300", "at least 46.7 % more", "0.980", "—"]]
    # Curve means -638.4 and -446.0: every ppo seed is above every siac seed, so p (siac above) = 252/252.
    # Pooled std sqrt((14666.8 + 10) / 2) = 85.664; (t_0.975,8 + t_0.8,8) * 85.664 * sqrt(2/5)
    # = (2.306004 + 0.888890) * 54.179 = 173.1.
    assert table(text, "### Curve mean") == [
        ["Pendulum-v1", "ppo", "5 / 5", "-638.4", "-446.0", "-192.4", "1.000", "173.1"]]
    # ppo against siac: 1 - 300/380 = 21.1 % fewer, at least (siac's censored mean is a lower bound); p: the
    # 5-sets of deviation <= 0 ({} with 5 of the six 0s, {-100} with 4, {-100, +100} with 3): 6 + 15 + 20 = 41.
    assert main(["report", str(directory), "--out", str(tmp_path / "both"), "--against", "siac-l5",
                 "--against", "ppo"]) == 0
    text = (tmp_path / "both" / REPORT_NAME).read_text()
    headings = [line for line in text.splitlines() if line.endswith(" against each arm")]
    assert headings == ["## siac-l5 against each arm", "## ppo against each arm"]
    assert table(text, "### Sample complexity", 0)[0][6] == "at least 26.7 % more"
    assert table(text, "### Sample complexity", 1)[0][6:8] == ["at least 21.1 % fewer", "0.163"]
    assert table(text, "### Curve mean", 1)[0][5:7] == ["+192.4", "0.004"]  # 1/252


def test_against_bounds_and_detectable_difference_without_censoring(tmp_path):
    """Two arms whose every run reaches the target: the reduction is a point value with a detectable
    difference; a censored arm on one side or both gives 'at least', 'at most' or no bound."""
    for seed, first in enumerate([200, 300, 300]):
        write_run(tmp_path / "g" / "runs" / "fast" / "Pendulum-v1" / f"seed{seed}", "sac", None, seed,
                  [-900] * (first // 100 - 1) + [-300] * (5 - first // 100 + 1), [5] * 5)
    for seed, first in enumerate([400, 500, 500]):
        write_run(tmp_path / "g" / "runs" / "slow" / "Pendulum-v1" / f"seed{seed}", "sac", None, seed,
                  [-900] * (first // 100 - 1) + [-300] * (5 - first // 100 + 1), [5] * 5)
    for arm in ("never", "never-either"):
        write_run(tmp_path / "g" / "runs" / arm / "Pendulum-v1" / "seed0", "sac", None, 0, [-900] * 5, [5] * 5)
    text = Report(tmp_path / "g", against="never").write(tmp_path / "never").read_text()
    rows = {(row[1], row[2]): row[6:8] for row in table(text, "### Sample complexity")}
    assert rows[("never-either", "first crossing")] == ["— (no run reached the target)", "—"]
    assert rows[("fast", "first crossing")][0] == "at least 87.5 % more"  # 500 against 266.7: 1 - 500/266.7
    text = Report(tmp_path / "g", against="fast").write(tmp_path / "out").read_text()
    # fast 266.7, slow 466.7: 1 - 266.7/466.7 = 42.9 % fewer; stds both sqrt(1/30) * 100 = 57.7, pooled 57.7;
    # (t_0.975,4 + t_0.8,4) * 57.735 * sqrt(2/3) = (2.776445 + 0.940965) * 47.140 = 175 = 38 % of 466.7.
    # p: every fast seed below every slow one, 1/20.
    row = next(r for r in table(text, "### Sample complexity") if r[1] == "slow")
    assert row[3:] == ["3 / 3", "267", "467", "42.9 % fewer", "0.050", "175 (38 % of slow's mean)"]
    from siac.bench.report import _reduction
    assert [_reduction(0.25, False, True), _reduction(0.25, True, False), _reduction(-0.25, False, True),
            _reduction(-0.25, True, False)] == ["at least 25.0 % fewer", "at most 25.0 % fewer",
                                                "at most 25.0 % more", "at least 25.0 % more"]
    assert _reduction(0.25, True, True) == "25.0 % fewer (not bounded: both have censored runs)"


@pytest.mark.parametrize(("argv", "message"), [
    (["--consecutive", "0"], "--consecutive must be a positive integer"),
    (["--consecutive", "x"], "invalid int value"),
    (["--against", "sac"], "--against: no arm 'sac' in"),
])
def test_bad_report_options_are_one_line(tmp_path, capsys, argv, message):
    make_grid(tmp_path / "grid")
    assert main(["report", str(tmp_path / "grid"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_the_commits_of_a_resumed_run_are_listed_in_order(tmp_path):
    directory = make_grid(tmp_path / "grid")
    path = directory / "runs" / "ppo" / "Pendulum-v1" / "seed0" / "summary.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "commit": "def5678",
                                "commits": ["abc1234", "def5678"]}))
    text = Report(directory).write().read_text()
    assert dict(table(text, "## Protocol"))["commits (finished runs)"] == (
        "abc1234 (9 runs), abc1234 then def5678 (1 run)")


def test_a_directory_without_runs_is_one_line(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no run directories" in capsys.readouterr().err
