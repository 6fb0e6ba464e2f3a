"""The kill-by-phase hook (SIAC_FAULT_KILL): a run killed in any phase resumes to exactly the files and state
of a run that was never killed. ``scripts/kill_by_phase.py`` does the same through ``siac train`` processes,
at least ten kills per phase; here one kill per phase, in forked processes so that no interpreter starts."""

from __future__ import annotations

import csv
import os
import signal

import pytest
import torch

from siac.core import faults
from siac.core.checkpoint import load_checkpoint
from siac.core.rundir import RunDirectory
from siac.run import RunSpec, train_seeds

OVERRIDES = dict(width=16, warmup_steps=64, round_steps=50, iterations=5, batch_size=16, buffer_size=1024,
                 mixed_exploration=False, reset_each_round=True)
TIMINGS = {"wall_time_s", "steps_per_s", "updates_per_s"}


def test_the_hook_reads_phase_and_count_and_is_an_empty_function_when_unset(monkeypatch):
    assert faults.parse("update:12") == ("update", 12)
    for bad in ("update", "update:0", "warm-up:3", "explore:x", ":4"):
        with pytest.raises(ValueError, match="SIAC_FAULT_KILL"):
            faults.parse(bad)
    monkeypatch.delenv(faults.ENVIRONMENT_VARIABLE, raising=False)
    assert faults._from_environment() is faults._unset
    monkeypatch.setenv(faults.ENVIRONMENT_VARIABLE, "rotate:2")
    switch = faults._from_environment().__self__
    assert (switch.phase, switch.n, switch.hits) == ("rotate", 2, 0)


def in_child(spec: RunSpec | list[RunSpec], kill: tuple[str, int] | None = None) -> int | None:
    """Train ``spec`` (or a group of seeds) in a forked process with one thread (as every run compared here), armed
    to SIGKILL itself at ``kill`` = (phase, N); the signal that ended it, or None where it exited (its exit
    status must be 0)."""
    pid = os.fork()
    if pid == 0:
        status = 1
        try:
            torch.set_num_threads(1)
            if kill is not None:
                faults.point = faults.KillSwitch(*kill).point
            train_seeds(spec if isinstance(spec, list) else [spec])
            status = 0
        finally:
            os._exit(status)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        return os.WTERMSIG(status)
    assert os.WEXITSTATUS(status) == 0
    return None


def assert_equal(a, b, where: str) -> None:
    """``a`` and ``b`` (nested dicts, lists, tensors, numbers) are equal, tensors bit for bit."""
    assert type(a) is type(b), where
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_equal(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_equal(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


def logged(path) -> list[dict[str, str]]:
    with path.open() as handle:
        return [{k: v for k, v in row.items() if k not in TIMINGS} for row in csv.DictReader(handle)]


def test_a_run_killed_once_in_every_phase_resumes_to_the_uninterrupted_result(tmp_path):
    """Rounds of 50 after 64 warm-up samplings, an evaluation and a checkpoint at the end of each. The kills,
    one after another on the same run directory, and the checkpoint each resume starts from:

    warmup:40      at sampling 40 of the warm-up                                   none (a fresh start)
    explore:70     in the second round (the first checkpoint is at 114)            114
    update:4       the 4th update of the round ending at 164                       114
    evaluate:1     the evaluation at 164 (its progress row is written)            114
    checkpoint:1   midway through writing the checkpoint at 164                    114
    rotate:2       putting the checkpoint at 214 in place (last.pt is missing)     164, from last.1.pt
    """

    def spec(out) -> RunSpec:
        return RunSpec(env="Pendulum-v1", overrides=OVERRIDES, seed=100, total_steps=264, eval_every=50,
                       eval_episodes=1, checkpoint_every=50, progress=False, out=out)

    reference, killed = tmp_path / "reference", tmp_path / "killed"
    assert in_child(spec(reference)) is None
    resumed_from = []
    for kill in (("warmup", 40), ("explore", 70), ("update", 4), ("evaluate", 1), ("checkpoint", 1), ("rotate", 2)):
        assert in_child(spec(killed), kill) == signal.SIGKILL, kill
        run = RunDirectory(killed)
        intact = [path for path in run.checkpoint_paths() if path.is_file()]
        resumed_from.append(run.read_checkpoint().state["loop"]["env_steps"] if intact else None)
    assert resumed_from == [None, 114, 114, 114, 114, 164]
    assert in_child(spec(killed)) is None
    for name in ("evaluations.csv", "progress.csv"):
        assert logged(killed / name) == logged(reference / name), name
    a, b = (load_checkpoint(RunDirectory(path).checkpoint_path) for path in (killed, reference))
    for part in ("learner", "buffer", "rng", "loop", "hooks", "runner"):
        assert_equal(a[part], b[part], part)
    assert sorted(p.name for p in (killed / "checkpoints").iterdir()) == sorted(
        p.name for p in (reference / "checkpoints").iterdir())


def test_a_group_killed_between_its_seeds_checkpoints_resumes_in_lockstep(tmp_path):
    """Two seeds, rounds of 50: at each round's end seed 100 evaluates and checkpoints, then seed 101. Killed in
    seed 101's evaluation at 164, the group resumes with seed 100 a round ahead; seed 100 goes back to its
    checkpoint at 114, kept beside the newest, and the group trains as if it had never been killed."""

    def specs(out) -> list[RunSpec]:
        return RunSpec(env="Pendulum-v1", overrides=OVERRIDES, total_steps=214, eval_every=50, eval_episodes=1,
                       checkpoint_every=50, progress=False, out=out).for_seeds([100, 101])

    reference, killed = tmp_path / "reference", tmp_path / "killed"
    assert in_child(specs(reference)) is None
    assert in_child(specs(killed), ("evaluate", 4)) == signal.SIGKILL
    seeds = [killed / "seed100", killed / "seed101"]
    assert [RunDirectory(d).read_checkpoint().state["loop"]["env_steps"] for d in seeds] == [164, 114]
    assert in_child(specs(killed)) is None
    for seed in ("seed100", "seed101"):
        for name in ("evaluations.csv", "progress.csv"):
            assert logged(killed / seed / name) == logged(reference / seed / name), (seed, name)
        a, b = (load_checkpoint(RunDirectory(path / seed).checkpoint_path) for path in (killed, reference))
        for part in ("learner", "buffer", "rng", "loop"):
            assert_equal(a[part], b[part], f"{seed}: {part}")


def test_a_run_killed_between_two_progress_rows_resumes_to_the_same_rows(tmp_path):
    """SAC with rounds of 34 after 64 warm-up samplings (ending at 98, 132, 166, ...) and a progress row at most
    every 100 samplings: rows at 132, 234 and 336 (the last round); checkpoints every 50 at 98, 166, 234 and 302.
    Killed in the round after the checkpoint at 166, the run resumes from it with the metric sums of the
    updates since the row at 132, so the row at 234 averages the same 102 updates as the uninterrupted run's."""

    def spec(out) -> RunSpec:
        overrides = dict(hidden_sizes=(16, 16), warmup_steps=64, round_steps=34, iterations=34, batch_size=16,
                         buffer_size=1024, log_every=100, reset_each_round=True)
        return RunSpec(env="Pendulum-v1", algo="sac", overrides=overrides, seed=100, total_steps=336, eval_every=100,
                       eval_episodes=1, checkpoint_every=50, progress=False, out=out)

    reference, killed = tmp_path / "reference", tmp_path / "killed"
    assert in_child(spec(reference)) is None
    rows = logged(reference / "progress.csv")
    assert [(int(r["env_steps"]), int(r["updates"])) for r in rows] == [(132, 68), (234, 170), (336, 272)]
    assert in_child(spec(killed), ("explore", 110)) == signal.SIGKILL  # exploration step 110: sampling 174
    assert RunDirectory(killed).read_checkpoint().state["loop"]["env_steps"] == 166
    assert in_child(spec(killed)) is None
    assert logged(killed / "progress.csv") == rows
    assert logged(killed / "evaluations.csv") == logged(reference / "evaluations.csv")
