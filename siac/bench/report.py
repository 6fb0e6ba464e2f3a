"""``siac report DIR``: a grid's results in the paper's presentation (Section VII, Appendix C) plus rliable's
aggregate views, as markdown and PNGs, every number recomputed from the run directories' own files.

DIR is a grid directory written by ``siac bench`` (its runs in DIR/runs/<arm>/<env>/seed<s>) or any
directory holding run directories (each run's arm is then its algorithm and preset, ``siac-l5``). Every
run directory below DIR is read through :class:`~siac.core.rundir.RunDirectory`: config.yaml (the protocol,
the budget, the configuration), evaluations.csv (every curve and sample complexity) and summary.json (the
commit and the recorded parameter count). The results store is never read, so deleting it changes nothing,
and the output is byte-identical from one call to the next (sorted inputs, a fixed bootstrap seed, PNGs
without metadata). Run directories outside DIR (adopted into the grid in place) are not part of it.

Only finished runs enter the statistics; the others are listed with their status. A finished run that
never reached the target is censored: its sample complexity is counted at its budget (config.yaml's
``total_steps``) and marked as such, never dropped, so a mean over seeds that includes one is a lower bound.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from siac.bench.aggregate import (
    interquartile_mean,
    normalise,
    performance_profile_band,
    probability_of_improvement_ci,
    stratified_bootstrap_ci,
)
from siac.bench.metrics import (
    first_crossing,
    minimum_detectable_difference,
    permutation_p_value,
    pooled_std,
    sustained_crossing,
)
from siac.bench.report_figures import (
    Band,
    Bar,
    bars_figure,
    curves_figure,
    improvement_figure,
    intervals_figure,
    profile_figure,
)
from siac.core.errors import RunDirectoryError, UserError
from siac.core.rundir import RunDirectory, RunRecord, RunStatus, commits_of, run_directories
from siac.core.spaces import ObservationSpec

BOOTSTRAP_SEED = 0
"""The seed of every bootstrap of the report: the same runs give the same intervals."""
BOOTSTRAP_RESAMPLES = 2000
PROFILE_POINTS = 101
LEVELS = ("l1", "l2", "l3", "l4", "l5")
"""SIAC's presets of Table II, whose arms make the ablation figure (Fig. 9)."""
REPORT_NAME = "report.md"


@dataclass(frozen=True, eq=False)
class Run:
    """One run directory as the report reads it."""

    arm: str
    env: str
    seed: int
    label: str  # its path relative to DIR
    record: RunRecord

    @property
    def config(self) -> dict[str, Any]:
        return self.record.config or {}

    @property
    def finished(self) -> bool:
        return self.record.status is RunStatus.FINISHED

    @property
    def budget(self) -> int:
        """The samplings the run was given (config.yaml's total_steps): where a censored run is counted."""
        return int(self.config["total_steps"])

    @property
    def target(self) -> float | None:
        return self.config.get("target_return")

    @property
    def steps(self) -> np.ndarray:
        return self.record.evaluations.curve()[0]

    @property
    def returns(self) -> np.ndarray:
        return self.record.evaluations.curve()[1]

    @property
    def return_stds(self) -> np.ndarray:
        evaluations = self.record.evaluations
        return evaluations.std_return[np.argsort(evaluations.env_steps, kind="stable")]


# -- reading ------------------------------------------------------------------------------------------
def find_runs(directory: Path) -> list[Run]:
    """Every run directory below ``directory`` (one holding config.yaml), in path order.

    Raises:
        UserError: no run directory there, or one whose files cannot be read (naming it).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise UserError(f"{directory} is not a directory")
    runs = []
    for path in run_directories(directory):
        label = path.relative_to(directory).as_posix() or "."
        try:
            record = RunDirectory(path).load()
        except (RunDirectoryError, ValueError) as exc:
            raise UserError(f"run {label}: {exc}") from None
        config = record.config or {}
        missing = [k for k in ("algo", "env_id", "seed", "total_steps", "eval_every", "eval_episodes")
                   if k not in config]
        if missing:
            raise UserError(f"run {label}: config.yaml lacks {', '.join(missing)}")
        parts = path.relative_to(directory).parts
        grid_layout = len(parts) == 4 and parts[0] == "runs"  # DIR/runs/<arm>/<env>/seed<s>
        arm = parts[1] if grid_layout else _arm_name(config, path.name)
        runs.append(Run(arm, str(config["env_id"]), int(config["seed"]), label, record))
    if not runs:
        raise UserError(f"{directory} holds no run directories (no config.yaml below it)")
    return sorted(runs, key=lambda r: (r.env, r.arm, r.seed, r.label))


def _arm_name(config: dict[str, Any], directory_name: str) -> str:
    """The arm of a run outside a grid's layout: its algorithm and preset (siac-l5); for a run whose
    config.yaml records no preset (written before presets were recorded), its directory's name without a
    trailing seed (l5-no-mixed-s0 -> l5-no-mixed)."""
    if config.get("preset") is not None:
        return f"{config['algo']}-{config['preset']}"
    return re.sub(r"[-_]?(s|seed)\d+$", "", directory_name) or str(config["algo"])


# -- per-run and per-group statistics -----------------------------------------------------------------
@dataclass(frozen=True)
class Complexity:
    """Sample complexity of one run: the value (its budget where censored) and whether it is censored."""

    value: int
    censored: bool


def run_complexity(run: Run, consecutive: int | None) -> Complexity:
    """The run's sample complexity to its target: the first crossing (``consecutive`` None) or the first
    evaluation from which ``consecutive`` evaluations in a row reach it; counted at the budget if never."""
    if consecutive is None:
        reached = first_crossing(run.steps, run.returns, run.target)
    else:
        reached = sustained_crossing(run.steps, run.returns, run.target, consecutive)
    return Complexity(run.budget, True) if reached is None else Complexity(reached, False)


def mean_std(values: Iterable[float]) -> tuple[float, float | None]:
    """Mean and sample standard deviation (ddof 1; None for one value) over seeds."""
    data = np.asarray(list(values), dtype=float)
    return float(data.mean()), float(data.std(ddof=1)) if data.size > 1 else None


def seed_band(curves: list[tuple[np.ndarray, np.ndarray]]) -> Band:
    """Mean and sample std over seeds of curves (steps, values), on the union of their steps cut to the range
    every curve covers, each curve interpolated linearly (runs of one protocol share their steps, so this only
    matters where an implementation overshoots an evaluation point). The band of one curve is 0."""
    low = max(float(s[0]) for s, _ in curves)
    high = min(float(s[-1]) for s, _ in curves)
    grid = np.unique(np.concatenate([np.asarray(s, dtype=float) for s, _ in curves]))
    grid = grid[(grid >= low) & (grid <= high)]
    if grid.size == 0:
        raise ValueError("the curves have no steps in common")
    values = np.stack([np.interp(grid, np.asarray(s, dtype=float), v) for s, v in curves])
    spread = values.std(axis=0, ddof=1) if len(curves) > 1 else np.zeros(grid.size)
    return Band(grid, values.mean(axis=0), spread)


def curve_mean(run: Run) -> float:
    """The mean of the run's evaluated returns (the area under its curve per evaluation): uncensored."""
    return float(np.mean(run.returns))


def final_return(run: Run) -> float:
    """The mean return of the run's last evaluation, at its budget: uncensored."""
    return float(run.returns[-1])


def normalisation(runs: list[Run]) -> tuple[float, float] | None:
    """(low, high) of a task's normalised scores: low the lowest mean evaluation return any of ``runs``
    recorded, high the task's target (or, without one or where every return is above it, the highest
    return recorded); None where high is not above low."""
    returns = np.concatenate([r.returns for r in runs])
    low = float(returns.min())
    target = runs[0].target
    high = float(target) if target is not None and target > low else float(returns.max())
    return (low, high) if high > low else None


# -- formatting ---------------------------------------------------------------------------------------
def _n(value: float) -> str:
    return f"{value:,.0f}"


def _r(value: float) -> str:
    return f"{value:.1f}"


def _p(value: float) -> str:
    return f"{value:.3f}"


def _std(value: float | None, fmt: Callable[[float], str]) -> str:
    return "—" if value is None else fmt(value)


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header),
            *("| " + " | ".join(row) + " |" for row in rows), ""]


def _distinct(values: Iterable[Any], fmt: Callable[[Any], str] = str) -> str:
    """'10,000' when every run has it, else each value with its number of runs."""
    counts: dict[Any, int] = {}
    for v in values:
        counts[v] = counts.get(v, 0) + 1
    if len(counts) == 1:
        return fmt(next(iter(counts)))
    def order(item: tuple[Any, int]) -> tuple[bool, float, str]:  # numbers by value, then text
        value = item[0]
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        return (not number, float(value) if number else 0.0, str(value))

    return ", ".join(f"{fmt(v)} ({n} run{'' if n == 1 else 's'})" for v, n in sorted(counts.items(), key=order))


def _seeds(seeds: Iterable[int]) -> str:
    values = sorted(set(seeds))
    if values == list(range(values[0], values[-1] + 1)) and len(values) > 2:
        return f"{values[0]}-{values[-1]}"
    return ", ".join(map(str, values))


def _reduction(value: float, mine_censored: bool, theirs_censored: bool) -> str:
    """A fraction of fewer samplings as words, with the bound that censored runs put on it: their arm's mean
    is a lower bound, which bounds the reduction from below where only the other arm's runs are censored and
    from above where only the first arm's are."""
    amount = f"{100 * abs(value):.1f} % {'fewer' if value >= 0 else 'more'}"
    if mine_censored and theirs_censored:
        return f"{amount} (not bounded: both have censored runs)"
    if theirs_censored:  # the true reduction is at least this
        return f"at least {amount}" if value >= 0 else f"at most {amount}"
    if mine_censored:  # the true reduction is at most this
        return f"at most {amount}" if value >= 0 else f"at least {amount}"
    return amount


# -- the report ---------------------------------------------------------------------------------------
class Report:
    """The report of one directory's runs; :meth:`write` produces report.md and its figures."""

    def __init__(self, directory: Path, *, consecutive: int = 3, against: Iterable[str] = ()):
        if isinstance(consecutive, bool) or not isinstance(consecutive, int) or consecutive < 1:
            raise UserError(f"--consecutive must be a positive integer, got {consecutive!r}")
        self.directory = Path(directory)
        self.consecutive = consecutive
        self.runs = find_runs(self.directory)
        self.finished = [r for r in self.runs if r.finished]
        self.tasks = sorted({r.env for r in self.runs})
        self.arms = sorted({r.arm for r in self.runs})
        self.colors = {arm: f"C{i % 10}" for i, arm in enumerate(self.arms)}
        self.groups: dict[tuple[str, str], list[Run]] = {}
        for run in self.finished:
            self.groups.setdefault((run.env, run.arm), []).append(run)
        self.against = list(dict.fromkeys([against] if isinstance(against, str) else against))
        for arm in self.against:
            if arm not in self.arms:
                raise UserError(f"--against: no arm {arm!r} in {self.directory}; its arms: {', '.join(self.arms)}")
        for task in self.tasks:
            targets = {r.target for r in self.runs if r.env == task}
            if len(targets) > 1:
                raise UserError(f"the runs of {task} have different targets: "
                                f"{', '.join(map(str, sorted(targets, key=str)))}")

    def target(self, task: str) -> float | None:
        return next(r.target for r in self.runs if r.env == task)

    def _task_groups(self, task: str) -> dict[str, list[Run]]:
        return {arm: self.groups[(task, arm)] for arm in self.arms if (task, arm) in self.groups}

    # -- sections -----------------------------------------------------------------------------------
    def header(self) -> list[str]:
        runs = self.runs
        commits = [" then ".join(commits_of(r.record.summary)) or "not recorded" for r in self.finished]
        lines = [f"# Benchmark report: {self.directory.name}", "",
                 "Written by `siac report` from the run directories' own files (config.yaml, evaluations.csv, "
                 "summary.json); the results store is not read.", "", "## Protocol", ""]
        rows = [["tasks", ", ".join(self.tasks)], ["arms", ", ".join(self.arms)],
                ["seeds", _seeds(r.seed for r in runs)],
                ["runs", f"{len(runs)} ({len(self.finished)} finished)"],
                ["evaluation interval (samplings)", _distinct((r.config["eval_every"] for r in runs), _n)],
                ["episodes per evaluation", _distinct((r.config["eval_episodes"] for r in runs), _n)],
                ["budget (samplings per run)", _distinct((r.budget for r in runs), _n)],
                ["targets", ", ".join(f"{t}: {'none' if self.target(t) is None else f'{self.target(t):g}'}"
                                      for t in self.tasks)],
                ["commits (finished runs)", _distinct(commits) if commits else "—"]]
        lines += _table(["setting", "value"], rows)
        lines += ["## Runs", ""]
        rows = []
        for task in self.tasks:
            for arm in self.arms:
                members = [r for r in runs if (r.env, r.arm) == (task, arm)]
                if members:
                    done = [r for r in members if r.finished]
                    rows.append([task, arm, _seeds(r.seed for r in members), str(len(done)),
                                 str(len(members) - len(done))])
        lines += _table(["task", "arm", "seeds", "finished", "not finished"], rows)
        unfinished = [r for r in runs if not r.finished]
        if unfinished:
            lines += ["Runs not finished (left out of every statistic below):", ""]
            lines += [f"- {r.label}: {r.record.status.value}, {len(r.record.evaluations)} evaluation(s)"
                      for r in unfinished]
            lines.append("")
        return lines

    def curves(self, out: Path) -> list[str]:
        lines = ["## Learning curves (Fig. 6)", "",
                 "Mean evaluation return over seeds against samplings; the band is ± one standard deviation over "
                 "seeds. The table: the return of the last evaluation (at the budget) and the mean over every "
                 "evaluation (the curve mean), mean ± std over seeds.", "", "![learning curves](curves.png)", ""]
        panels, stds, rows = {}, {}, []
        for task in self.tasks:
            groups = self._task_groups(task)
            if not groups:
                continue
            panels[task] = {arm: seed_band([(r.steps, r.returns) for r in g]) for arm, g in groups.items()}
            stds[task] = {arm: seed_band([(r.steps, r.return_stds) for r in g]) for arm, g in groups.items()}
            for arm, g in groups.items():
                final, final_std = mean_std(final_return(r) for r in g)
                mean, mean_sd = mean_std(curve_mean(r) for r in g)
                rows.append([task, arm, str(len(g)), _r(final), _std(final_std, _r), _r(mean), _std(mean_sd, _r)])
        if not panels:
            return lines[:2] + ["No finished runs.", ""]
        targets = {t: self.target(t) for t in panels}
        curves_figure(panels, self.colors, out / "curves.png", title="Learning curves", ylabel="mean return",
                      targets=targets)
        lines += _table(["task", "arm", "seeds", "return at budget", "std", "curve mean", "std"], rows)
        lines += ["## Standard deviation of the return (Fig. 7)", "",
                  "The standard deviation of the return over one evaluation's episodes (evaluations.csv's "
                  "std_return), mean over seeds with a band of ± one standard deviation over seeds. The table: at "
                  "the last evaluation and averaged over training, mean over seeds.", "",
                  "![standard deviation of the return](return-std.png)", ""]
        curves_figure(stds, self.colors, out / "return-std.png", title="Standard deviation of the return",
                      ylabel="std of the return over episodes")
        rows = []
        for task in stds:
            for arm, g in self._task_groups(task).items():
                rows.append([task, arm, _r(float(np.mean([r.return_stds[-1] for r in g]))),
                             _r(float(np.mean([r.return_stds.mean() for r in g])))])
        lines += _table(["task", "arm", "at the last evaluation", "over training"], rows)
        return lines

    def complexity_rows(self, task: str, consecutive: int | None) -> dict[str, tuple[list[Complexity], Bar]]:
        if self.target(task) is None:
            return {}
        result = {}
        for arm, g in self._task_groups(task).items():
            values = [run_complexity(r, consecutive) for r in g]
            mean, std = mean_std(v.value for v in values)
            result[arm] = (values, Bar(mean, std or 0.0, sum(not v.censored for v in values), len(values)))
        return result

    def complexity(self, out: Path) -> list[str]:
        lines = ["## Sample complexity (Fig. 8)", "",
                 "Samplings until the mean evaluation return first reaches the task's target. A run that never "
                 "reached it is censored: it counts at its budget (marked ≥), so a mean over seeds that includes "
                 "one is a lower bound; std is the sample standard deviation over seeds (ddof 1).", ""]
        k = self.consecutive
        panels = {}
        for consecutive in (None, k):
            if consecutive is not None:
                lines += [f"### Robust variant: the target held for {k} consecutive evaluations", "",
                          f"The samplings of the first evaluation from which {k} evaluations in a row reach the "
                          f"target; a run with fewer than {k} evaluations left after reaching it is censored as well "
                          f"(`--consecutive`).", ""]
            rows = []
            for task in self.tasks:
                groups = self.complexity_rows(task, consecutive)
                if consecutive is None and groups:
                    panels[task] = {arm: bar for arm, (_, bar) in groups.items()}
                for arm, (values, bar) in groups.items():
                    seeds = [r.seed for r in self._task_groups(task)[arm]]
                    per_seed = ", ".join(f"{s}: {'≥' if v.censored else ''}{_n(v.value)}"
                                         for s, v in zip(seeds, values, strict=True))
                    lower = " (lower bound)" if bar.reached < bar.runs else ""
                    rows.append([task, arm, f"{bar.reached}/{bar.runs}", per_seed, _n(bar.mean) + lower,
                                 _std(None if bar.runs < 2 else bar.std, _n)])
            if not rows:
                lines += ["No finished run of a task with a target.", ""]
                continue
            lines += _table(["task", "arm", "reached", "per seed", "mean", "std"], rows)
            if consecutive is None:
                bars_figure(panels, self.colors, out / "sample-complexity.png",
                            title="Sample complexity to the target (mean ± std over seeds)")
                lines += ["![sample complexity](sample-complexity.png)", ""]
        return lines

    def levels(self, out: Path) -> list[str]:
        """Fig. 9 where the report has arms of at least two of SIAC's levels L1-L5."""
        level_of = {}
        for run in self.runs:
            preset = run.config.get("preset")
            if run.config.get("algo") == "siac" and preset in LEVELS:
                level_of[run.arm] = preset
        if len(set(level_of.values())) < 2:
            return []
        arms = sorted(level_of, key=lambda a: (LEVELS.index(level_of[a]), a))
        names = {a: f"{level_of[a].upper()} ({a})" if a != level_of[a] else level_of[a].upper() for a in arms}
        lines = ["## SIAC's levels L1-L5 (Fig. 9)", "",
                 "Sample complexity (first crossing, censored runs at their budget) of the arms that run one of "
                 "Table II's levels; change: relative to the level before it in the table.", ""]
        panels, rows = {}, []
        for task in self.tasks:
            groups = self.complexity_rows(task, None)
            bars = {names[a]: groups[a][1] for a in arms if a in groups}
            if not bars:
                continue
            panels[task] = bars
            previous = None
            for label, bar in bars.items():
                change = "—" if previous is None else f"{100 * (bar.mean - previous) / previous:+.1f}%"
                lower = " (lower bound)" if bar.reached < bar.runs else ""
                rows.append([task, label, f"{bar.reached}/{bar.runs}", _n(bar.mean) + lower, change])
                previous = bar.mean
        if not panels:
            return []
        colors = {names[a]: self.colors[a] for a in arms}
        bars_figure(panels, colors, out / "levels.png", title="SIAC's levels: sample complexity (mean ± std)")
        return lines + _table(["task", "level", "reached", "mean", "change"], rows) + [
            "![levels](levels.png)", ""]

    def comparisons(self, ref: str) -> list[str]:
        """Arm ``ref`` (one of ``against``) against each other arm of each task, in sample complexity (the
        paper's "fewer samples") and in the curve mean, each with an exact permutation p and the difference
        the comparison could detect."""
        k = self.consecutive
        lines = [f"## {ref} against each arm", "",
                 f"The samplings {ref} needs relative to each arm's, 1 − mean({ref}) / mean(arm), from the sample "
                 "complexities above (censored runs counted at their budget). Where one arm has censored runs its "
                 "mean is a lower bound, so the reduction is a bound too (\"at least\" where only the other arm's "
                 "runs are censored, \"at most\" where only "
                 f"{ref}'s are); where both have censored runs it is not bounded. p: the exact one-sided "
                 "permutation p-value over every relabelling of the two arms' seeds (the difference of means at "
                 f"least as favourable to {ref} as the observed one). Detectable: the true difference a two-sided "
                 "t-test at 5 % detects with 80 % power, at the pooled per-seed standard deviation and the smaller "
                 "arm's number of seeds; it is not given for sample complexities with censored runs (their spread "
                 "is not the task's) or for arms of one seed.", ""]
        complexity_rows, curve_rows = [], []
        measures = (("first crossing", None), (f"held for {k}", k))
        for task in self.tasks:
            groups = self._task_groups(task)
            if ref not in groups:
                continue
            complexities = {measure: self.complexity_rows(task, consecutive) for measure, consecutive in measures}
            for arm in groups:
                if arm == ref:
                    continue
                seeds = f"{len(groups[ref])} / {len(groups[arm])}"
                n = min(len(groups[ref]), len(groups[arm]))
                for measure, per_arm in complexities.items():
                    if not per_arm:  # a task without a target
                        break
                    mine, theirs = per_arm[ref][0], per_arm[arm][0]
                    a, b = [float(c.value) for c in mine], [float(c.value) for c in theirs]
                    censored = (any(c.censored for c in mine), any(c.censored for c in theirs))
                    mdd = "—"
                    if not any(censored) and n >= 2 and (pooled := pooled_std(a, b)) > 0:
                        value = minimum_detectable_difference(pooled, n)
                        mdd = f"{_n(value)} ({100 * value / np.mean(b):.0f} % of {arm}'s mean)"
                    if all(c.censored for c in mine + theirs):
                        needs, p = "— (no run reached the target)", "—"
                    else:
                        needs = _reduction(1 - np.mean(a) / np.mean(b), *censored)
                        p = _p(permutation_p_value(a, b, "less"))
                    complexity_rows.append([task, arm, measure, seeds, _n(np.mean(a)), _n(np.mean(b)), needs, p, mdd])
                a, b = [curve_mean(r) for r in groups[ref]], [curve_mean(r) for r in groups[arm]]
                mdd = "—"
                if n >= 2 and (pooled := pooled_std(a, b)) > 0:
                    mdd = _r(minimum_detectable_difference(pooled, n))
                curve_rows.append([task, arm, seeds, _r(np.mean(a)), _r(np.mean(b)), f"{np.mean(a) - np.mean(b):+.1f}",
                                   _p(permutation_p_value(a, b, "greater")), mdd])
        if not curve_rows:
            return lines + [f"{ref} has no finished runs on a task another arm has runs of.", ""]
        if complexity_rows:
            lines += ["### Sample complexity", ""]
            lines += _table(["task", "arm", "measure", f"seeds ({ref} / arm)", f"{ref} mean", "arm mean",
                             f"{ref} needs", f"p ({ref} fewer)", "detectable"], complexity_rows)
        lines += ["### Curve mean", "", "The mean over each run's evaluations (uncensored), mean over seeds.", ""]
        lines += _table(["task", "arm", f"seeds ({ref} / arm)", ref, "arm", "difference", f"p ({ref} above)",
                         "detectable"], curve_rows)
        return lines

    def parameters(self) -> list[str]:
        """Table V: each arm's trainable parameters per task. SIAC's are counted on its integrated network built
        from config.yaml (what `siac params` counts); the others are the count the run recorded in
        summary.json from its own networks."""
        from siac.algos.siac.config import SIACConfig
        from siac.core.nn import count_parameters
        from siac.params import TABLE_V, siac_network

        lines = ["## Trainable parameters (Table V)", "",
                 "siac arms: counted on the integrated network built from config.yaml's configuration (as "
                 "`siac params` counts); other arms: summary.json's trainable_params, counted by the run on its "
                 "own networks. The paper's SIAC value is given where the task's sizes are in Table V.", ""]
        rows = []
        for task in self.tasks:
            sample = next(r for r in self.runs if r.env == task)
            spaces = _task_spaces(sample)
            for arm in self.arms:
                members = [r for r in self.runs if (r.env, r.arm) == (task, arm)]
                if not members:
                    continue
                run = members[0]
                recorded = {(r.record.summary or {}).get("trainable_params") for r in members if r.finished}
                recorded.discard(None)
                section = run.config.get("siac") if run.config.get("algo") == "siac" else None
                if section is not None and spaces is not None:
                    fields = SIACConfig.__dataclass_fields__
                    cfg = SIACConfig(**{k: v for k, v in section.items() if k in fields})
                    net = siac_network(*spaces, cfg)
                    count, source = count_parameters(net), "network from config.yaml"
                    if recorded and recorded != {count}:
                        source += f" (summary.json: {', '.join(map(_n, sorted(recorded)))})"
                elif recorded:
                    count, source = (next(iter(recorded)), "the run's summary") if len(recorded) == 1 else (None, "")
                else:
                    count, source = None, ""
                row = TABLE_V.get((spaces[0].shape, spaces[1])) if spaces is not None and section is not None else None
                paper = None if row is None else row.siac
                rows.append([task, "—" if spaces is None else "x".join(map(str, spaces[0].shape)),
                             "—" if spaces is None else str(spaces[1]),
                             arm, "—" if count is None else _n(count), source or "—",
                             "—" if paper is None else _n(paper)])
        return lines + _table(["task", "state dim", "action dim", "arm", "parameters", "counted from",
                               "Table V (SIAC)"], rows)

    def aggregates(self, out: Path) -> list[str]:
        lines = ["## Aggregates over tasks and seeds (rliable)", "",
                 "In the manner of Agarwal et al. (2021): scores normalised per task to 0 at the lowest mean "
                 "evaluation return any run of this report recorded on the task and 1 at its target (the highest "
                 "return where the task has no target or every return is above it), so they depend on the runs "
                 "reported together. Interquartile mean (IQM: the middle half of the pooled runs, trimming "
                 f"int(n/4) from each end) with 95% stratified-bootstrap intervals ({BOOTSTRAP_RESAMPLES} "
                 f"replicates resampling each task's runs, seed {BOOTSTRAP_SEED}). Only uncensored quantities are "
                 "aggregated: the return at the budget and the curve mean; a sample complexity counted at the "
                 "budget would put its censored runs in the trimmed top quarter. An arm's aggregates pool the tasks "
                 "it has runs of (the tasks column).", ""]
        bounds = {}
        for task in self.tasks:
            members = [r for r in self.finished if r.env == task]
            if members and (b := normalisation(members)) is not None:
                bounds[task] = b
        if not bounds:
            return lines + ["No task with finished runs to normalise.", ""]
        lines += _table(["task", "score 0 (lowest return)", "score 1"],
                        [[t, _r(low), _r(high)] for t, (low, high) in bounds.items()])
        scores: dict[str, dict[str, dict[str, np.ndarray]]] = {"return at budget": {}, "curve mean": {}}
        for metric, of in (("return at budget", final_return), ("curve mean", curve_mean)):
            for arm in self.arms:
                per_task = {t: np.asarray([normalise(of(r), *bounds[t]) for r in self.groups[(t, arm)]])
                            for t in bounds if (t, arm) in self.groups}
                if per_task:
                    scores[metric][arm] = per_task
        estimates: dict[str, dict[str, tuple[float, float, float]]] = {}
        rows = []
        for arm in self.arms:
            row = [arm, str(len(scores["return at budget"].get(arm, {})))]
            for metric in scores:
                if arm not in scores[metric]:
                    row += ["—", "—"]
                    continue
                point, low, high = stratified_bootstrap_ci(scores[metric][arm], interquartile_mean,
                                                           resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED)
                estimates.setdefault(f"IQM of the normalised {metric}", {})[arm] = (point, low, high)
                row += [_p(point), f"{_p(low)} to {_p(high)}"]
            rows.append(row)
        lines += _table(["arm", "tasks", "IQM return at budget", "95% CI", "IQM curve mean", "95% CI"], rows)
        intervals_figure(estimates, self.colors, out / "iqm.png",
                         title="Interquartile mean (95% stratified-bootstrap CI)")
        lines += ["![IQM](iqm.png)", ""]
        finals = scores["return at budget"]
        values = np.concatenate([v for per_task in finals.values() for v in per_task.values()])
        taus = np.linspace(min(0.0, float(values.min())), max(1.0, float(values.max())), PROFILE_POINTS)
        profiles = {arm: performance_profile_band(per_task, taus, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED)
                    for arm, per_task in finals.items()}
        profile_figure(taus, profiles, self.colors, out / "profiles.png",
                       title="Performance profiles of the return at the budget", xlabel="normalised score τ")
        lines += ["### Performance profiles", "",
                  "The fraction of runs whose normalised return at the budget exceeds τ (averaged over tasks), "
                  "with a 95% pointwise stratified-bootstrap band. At τ = 1 it is the share of runs above the "
                  "target at the budget:", ""]
        rows = []
        for arm, per_task in finals.items():
            (point,), (low,), (high,) = performance_profile_band(per_task, [1.0], resamples=BOOTSTRAP_RESAMPLES,
                                                                 seed=BOOTSTRAP_SEED)
            rows.append([arm, _p(point), f"{_p(low)} to {_p(high)}"])
        lines += _table(["arm", "fraction above score 1", "95% CI"], rows)
        lines += ["![performance profiles](profiles.png)", ""]
        pairs = []
        arms = list(finals)
        for i, x in enumerate(arms):
            for y in arms[i + 1:]:
                common = sorted(set(finals[x]) & set(finals[y]))
                if common:
                    point, low, high = probability_of_improvement_ci(
                        {t: finals[x][t] for t in common}, {t: finals[y][t] for t in common},
                        resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED)
                    pairs.append((x, y, point, low, high))
        if pairs:
            lines += ["### Probability of improvement", "",
                      "P(X > Y): the probability that a run of X has a higher return at the budget than a run of Y on "
                      "a task drawn uniformly (ties count one half; the Mann-Whitney U over n·m per task, averaged "
                      "over the tasks both have), with a 95% bootstrap interval resampling each arm's runs per task.",
                      ""]
            lines += _table(["X", "Y", "P(X > Y)", "95% CI"],
                            [[x, y, _p(p), f"{_p(lo)} to {_p(hi)}"] for x, y, p, lo, hi in pairs])
            improvement_figure(pairs, out / "improvement.png", title="Probability of improvement (return at budget)")
            lines += ["![probability of improvement](improvement.png)", ""]
        return lines

    def write(self, out: Path | None = None) -> Path:
        """Write report.md and its PNGs into ``out`` (default DIR/report); the path of report.md."""
        out = Path(out) if out is not None else self.directory / "report"
        out.mkdir(parents=True, exist_ok=True)
        lines = self.header() + self.curves(out) + self.complexity(out) + self.levels(out)
        for arm in self.against:
            lines += self.comparisons(arm)
        lines += self.parameters()
        lines += self.aggregates(out)
        path = out / REPORT_NAME
        path.write_text("\n".join(lines).rstrip() + "\n")
        return path


def _task_spaces(run: Run) -> tuple[ObservationSpec, int] | None:
    """(observation spec, action dim) of the run's task, from an environment built as recorded in config.yaml;
    None where the recorded id is not one this process may build (an id from a file never imports a module)."""
    from siac.core.envs import env_spaces, make_env, task_from_file

    config = run.config
    try:
        task = task_from_file({"name": config.get("env_id"), "gym_id": config.get("gym_id", config.get("env_id")),
                               "make_kwargs": config.get("make_kwargs") or {}}, f"the configuration of run {run.label}")
        env = make_env(task)
    except UserError:
        return None
    try:
        return env_spaces(env)
    except UserError:
        return None
    finally:
        env.close()


def main(argv: list[str]) -> int:
    from siac.core.errors import OneLineParser

    parser = OneLineParser(prog="siac report", description="Write a grid's (or a directory of runs') "
                                     "results as markdown and PNGs in the paper's presentation, with rliable's "
                                     "aggregates.")
    parser.add_argument("directory", type=Path, help="grid directory (from siac bench) or directory of run directories")
    parser.add_argument("--out", type=Path, default=None, help="output directory (default: DIR/report)")
    parser.add_argument("--consecutive", type=int, default=3,
                        help="evaluations in a row that must reach the target for the robust sample complexity")
    parser.add_argument("--against", action="append", default=[], metavar="ARM",
                        help="add a section comparing this arm with each other arm: the samplings it needs relative "
                             "to theirs and its curve mean, each with a permutation p and the detectable difference "
                             "(repeat for more arms)")
    args = parser.parse_args(argv)
    path = Report(args.directory, consecutive=args.consecutive, against=args.against).write(args.out)
    print(f"report: {path}")
    return 0


__all__ = ["Complexity", "Report", "Run", "find_runs", "main", "mean_std", "normalisation", "run_complexity",
           "seed_band"]
