"""What every algorithm's training run needs beyond its own loop: the run directory and its logs, the
evaluation and checkpoint schedule, progress output, Ctrl-C, the summary and the learning-curve figure.

An agent's ``learn`` opens a :class:`TrainingSession` around its loop and reports to it::

    with TrainingSession(agent, total_steps, PROGRESS_FIELDS) as session:
        while agent.env_steps < total_steps:
            ...                      # the algorithm's own steps and updates
            session.advance(1)       # progress bar; Ctrl-C is noticed here, between two steps
            ...
            session.end_round(row)   # logs the row (None: none); evaluates and checkpoints when due

On a normal exit the session evaluates once more (if the last evaluation is not at the final step),
checkpoints and writes the summary. After Ctrl-C it checkpoints where training stands and raises
:class:`TrainingInterrupted` (a second Ctrl-C while that checkpoint is written changes nothing; one that
stopped a step half done keeps the last checkpoint instead). Any other exception (a non-finite loss, a full
disk) leaves the last good checkpoint untouched.

Resuming, the session restores the newest intact checkpoint of the run directory (saying so where a newer one
was corrupt) and cuts the logs back to what that checkpoint had logged: the evaluations it holds and the
progress rows its clock counts, so the rows of the work about to be redone are not logged twice.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from . import allocator, faults
from .errors import NonFiniteStateError, RunDirectoryError, writing
from .evaluation import EvalResult
from .interrupt import GracefulInterrupt, Interrupted
from .progress import ProgressBar, TensorBoardLog
from .rundir import LoadedCheckpoint, RunDirectory, commits_of, sample_complexity


class TrainingInterrupted(KeyboardInterrupt):
    """Raised by ``learn`` after Ctrl-C, once the checkpoint is written. ``checkpoint`` is the file the run
    resumes from; with ``mid_step`` it is the last one written before, the state in memory having been left
    half updated (by a second Ctrl-C) or non-finite, and ``reason`` says which."""

    def __init__(self, checkpoint: Path | None, reason: str | None = None, *, mid_step: bool = False):
        if reason is not None:
            message = f"interrupted; {reason}"
        else:
            message = f"interrupted; checkpoint saved to {checkpoint}" if checkpoint else "interrupted"
        super().__init__(message)
        self.checkpoint, self.reason, self.mid_step = checkpoint, reason, mid_step


@dataclass
class RunClock:
    """The session's schedule, saved with the agent's checkpoints."""

    next_eval_at: int
    last_eval_at: int = -1
    last_checkpoint_at: int = 0
    wall_time_s: float = 0.0
    progress_rows: int | None = 0  # rows of progress.csv so far; None: not known (a version-2 checkpoint's)


class SessionAgent(Protocol):
    """What a session needs of an agent: its context (``ctx``: task, seed, run directory, schedule,
    evaluations; see :class:`siac.core.context.AgentContext`) and these methods."""

    algo: str
    ctx: Any

    @property
    def env_steps(self) -> int: ...
    @property
    def trainable_params(self) -> int: ...
    def run_config(self, total_steps: int | None = None) -> dict[str, Any]: ...
    def evaluate(self, n_episodes: int | None = None) -> EvalResult: ...
    def save(self, path: str | Path, include_buffer: bool = False) -> Path: ...
    def restore(self, state: dict[str, Any]) -> None: ...
    def summary_extras(self) -> dict[str, Any]: ...


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, with ``-dirty`` if tracked files differ from it."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, cwd=here)
        if out.returncode != 0 or not out.stdout.strip():
            return None
        dirty = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", "."], capture_output=True, timeout=5,
                               cwd=here.parent).returncode != 0
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() + ("-dirty" if dirty else "")


#: summary.json's ``commits`` entry for sessions whose code no record names (a checkpoint written before
#: checkpoints carried the list, of a run that had written no summary yet).
UNRECORDED_COMMIT = "unrecorded"


def with_commit(commits: list[str], commit: str | None) -> list[str]:
    """``commits`` then ``commit``, unless it is None or already the last."""
    return [*commits, commit] if commit is not None and commits[-1:] != [commit] else list(commits)


def summarise(agent: SessionAgent, commit: str | None = None) -> dict[str, Any]:
    """The contents of summary.json. ``commit`` is the code the (last) session ran; ``commits`` every code
    the run has run under, oldest first (the context's, which its checkpoints carry from session to session,
    then ``commit`` where it differs from the last of them)."""
    ctx = agent.ctx
    commit = commit if commit is not None else git_commit()
    commits = with_commit(ctx.commits, commit)
    task, evaluations = ctx.task, ctx.evaluations
    return {
        "env_id": task.name, "algo": agent.algo, "seed": ctx.seed, "target_return": task.target_return,
        "sample_complexity": sample_complexity(evaluations, task.target_return),
        "total_env_steps": agent.env_steps, **agent.summary_extras(),
        "trainable_params": agent.trainable_params, "wall_time_s": round(ctx.clock.wall_time_s, 2),
        "final_mean_return": evaluations[-1]["mean_return"] if evaluations else None,
        "best_mean_return": max((e["mean_return"] for e in evaluations), default=None),
        "commit": commit, "commits": commits,
    }


class TrainingSession:
    def __init__(self, agent: SessionAgent, total_steps: int, progress_fields: list[str]):
        self.agent, self.total_steps, self.progress_fields = agent, total_steps, progress_fields
        self._interrupt = GracefulInterrupt()
        self.last_eval: EvalResult | None = None
        self.commit = git_commit()  # the code that runs now, not whatever is checked out at the end

    # -- opening and closing -------------------------------------------------------------------------
    def __enter__(self) -> TrainingSession:
        agent, ctx = self.agent, self.agent.ctx
        allocator.tune_for_long_runs()
        self._evaluations_log = self._progress_log = None
        if ctx.run_dir is not None:
            config = agent.run_config(self.total_steps)
            if ctx.run_dir.resumes(config) and agent.env_steps == 0:
                loaded = ctx.run_dir.read_checkpoint(algo=agent.algo)
                agent.restore(loaded.state)
                # The checkpoint's list also has the sessions that were killed before they wrote a summary;
                # a checkpoint from before the list was kept leaves the summary's, and where there is none
                # either, the code that trained up to the checkpoint is said to be unrecorded, not left out.
                ctx.commits = ctx.commits or commits_of(ctx.run_dir.read_summary()) or [UNRECORDED_COMMIT]
                if loaded.notice() is not None:
                    print(f"{loaded.notice()}, at {agent.env_steps:,} samplings; the rows logged after it are "
                          f"dropped", file=sys.stderr)
            ctx.commits = with_commit(ctx.commits, self.commit)  # so that this session's checkpoints name it
            self._check_budget(ctx.run_dir)
            ctx.run_dir.prepare(config)
            self._evaluations_log = ctx.run_dir.evaluations()
            self._progress_log = ctx.run_dir.progress(self.progress_fields)
            self._cut_logs()
        self.tb = TensorBoardLog(str(ctx.run_dir.tensorboard_path) if ctx.tensorboard and ctx.run_dir else None)
        self.bar = ProgressBar(self.total_steps, agent.env_steps, ctx.progress_enabled, desc=ctx.task.name)
        self._start_clocks()
        self._interrupt.__enter__()
        return self

    def _check_budget(self, run_dir: RunDirectory) -> None:
        """Refuse to lower a run's budget below the samplings it has done: config.yaml would then record a
        budget the run has overshot. (A run may end a little beyond its budget, at a whole step of a vector
        of environments, so that alone is not refused.)"""
        done, recorded = self.agent.env_steps, (run_dir.read_config() or {}).get("total_steps")
        if isinstance(recorded, int) and self.total_steps < recorded and done > self.total_steps:
            raise RunDirectoryError(
                f"{run_dir.path} holds a run that has done {done:,} samplings, more than --total-steps "
                f"{self.total_steps:,}; give --total-steps {recorded:,} (its budget) or more to resume or extend it, "
                f"or evaluate it with siac eval")

    def _cut_logs(self) -> None:
        """Drop the rows logged after the checkpoint the agent stands at: work about to be redone."""
        ctx = self.agent.ctx
        self._evaluations_log.truncate(self.agent.env_steps, rows=len(ctx.evaluations))
        ctx.clock.progress_rows = self._progress_log.truncate(self.agent.env_steps, rows=ctx.clock.progress_rows)
        ctx.evaluations = ctx.run_dir.read_evaluations().rows()

    def _start_clocks(self) -> None:
        self._started = time.perf_counter()
        self._wall_at_start = self.agent.ctx.clock.wall_time_s
        self._round_clock = (self._started, self.agent.env_steps)

    def kept_checkpoint(self, accept: Callable[[dict[str, Any]], bool]) -> LoadedCheckpoint | None:
        """The newest intact checkpoint of the run directory whose state ``accept`` takes (None where there is
        none, or no run directory)."""
        run_dir = self.agent.ctx.run_dir
        return None if run_dir is None else run_dir.kept_checkpoint(self.agent.algo, accept)

    def go_back_to(self, loaded: LoadedCheckpoint, reason: str) -> None:
        """Continue from ``loaded``, an older checkpoint of this run, instead (``reason`` says why)."""
        agent, ctx = self.agent, self.agent.ctx
        agent.restore(loaded.state)
        self._cut_logs()
        self.bar.close()
        self.bar = ProgressBar(self.total_steps, agent.env_steps, ctx.progress_enabled, desc=ctx.task.name)
        self._start_clocks()
        print(f"warning: {reason}; {ctx.run_dir.path} continues from {loaded.path}, at {agent.env_steps:,} "
              f"samplings; the rows logged after it are dropped", file=sys.stderr)

    def __exit__(self, exc_type, exc, tb) -> bool:
        interrupted = exc_type is not None and issubclass(exc_type, (Interrupted, KeyboardInterrupt))
        if not interrupted:
            self._interrupt.__exit__(exc_type, exc, tb)
        # After Ctrl-C the handler stays while the checkpoint is written: a second Ctrl-C then only asks again
        # for what is under way, so pressing it twice ends like pressing it once.
        try:
            self.tick()
            if exc_type is None:
                if self.agent.ctx.clock.last_eval_at != self.agent.env_steps:
                    self.evaluate()
                self.checkpoint()
                self.finish()
                return False
            if not interrupted:
                return False
            if not issubclass(exc_type, (Interrupted, TrainingInterrupted)) or getattr(exc, "mid_step", False):
                # A second Ctrl-C stopped a step half done (here, or in another session of a group of seeds).
                raise self._keeping("interrupted again in the middle of a step") from None
            # Also when another session of the same process (a group of seeds) saw the Ctrl-C.
            try:
                path = self.checkpoint()
            except NonFiniteStateError as bad:
                # A NaN appeared since the last check: keep the last good checkpoint, not this state.
                interruption = self._keeping(f"the learner's state had become non-finite, so no checkpoint was "
                                             f"written ({bad})", mid_step=False)
                self.write(f"warning: {interruption.reason}")
                raise interruption from None
            self.finish()
            raise TrainingInterrupted(path) from None
        except TrainingInterrupted:
            raise
        except KeyboardInterrupt:
            # Ctrl-C during the final evaluation or a checkpoint's write (which replaces the file only once
            # it is complete), or pressed a third time.
            raise self._keeping("interrupted while the run was being saved") from None
        finally:
            if interrupted:
                self._interrupt.__exit__(exc_type, exc, tb)
            self.bar.close()
            self.tb.close()

    def _keeping(self, what: str, mid_step: bool = True) -> TrainingInterrupted:
        """The interruption that keeps the last checkpoint on disk, whose message says ``what`` happened;
        ``mid_step``: the other sessions of a group of seeds keep theirs too (their state may be half updated)."""
        run_dir = self.agent.ctx.run_dir
        kept = run_dir.checkpoint_path if run_dir is not None and run_dir.checkpoint_path.is_file() else None
        return TrainingInterrupted(kept, f"{what}; " + (f"the last good checkpoint {kept} is kept" if kept
                                                         else "there is no checkpoint"), mid_step=mid_step)

    # -- during training -----------------------------------------------------------------------------
    def tick(self) -> float:
        """Bring the agent's wall-clock total up to date; return it."""
        clock = self.agent.ctx.clock
        clock.wall_time_s = self._wall_at_start + time.perf_counter() - self._started
        return clock.wall_time_s

    def advance(self, steps: int = 1) -> None:
        """Count environment samplings on the progress bar; notice Ctrl-C."""
        self.bar.advance(steps)
        self._interrupt.check()

    def check_interrupt(self) -> None:
        self._interrupt.check()

    def write(self, message: str) -> None:
        self.bar.write(message)

    def round_rate(self) -> tuple[float, float]:
        """(seconds since the last round ended, samplings since then), and restart that clock."""
        now = time.perf_counter()
        t0, steps0 = self._round_clock
        self._round_clock = (now, self.agent.env_steps)
        return max(now - t0, 1e-9), self.agent.env_steps - steps0

    def end_round(self, row: dict[str, Any] | None, **postfix: Any) -> None:
        """Log one progress row (none for ``None``: a round between two rows); evaluate and checkpoint when
        due; update the progress bar."""
        agent, ctx = self.agent, self.agent.ctx
        clock = ctx.clock
        if row is not None:
            row = {**row, "wall_time_s": self.tick()}
            if self._progress_log is not None:
                self._progress_log.append(row)
                clock.progress_rows += 1
            self.tb.scalars(agent.env_steps, {k: v for k, v in row.items() if v is not None}, "train")
        if agent.env_steps >= clock.next_eval_at:
            self.evaluate()
        last = None if self.last_eval is None else f"{self.last_eval.mean_return:.1f}"
        self.bar.show(eval=last, **postfix)
        if ctx.run_dir is not None and agent.env_steps - clock.last_checkpoint_at >= ctx.checkpoint_every:
            self.checkpoint()
        # Once a round, so that the heap's free pages do not accumulate over a long run (siac.core.allocator).
        allocator.release_free_heap()

    def evaluate(self) -> EvalResult:
        agent, ctx = self.agent, self.agent.ctx
        clock = ctx.clock
        faults.point("evaluate", agent.env_steps)
        result = agent.evaluate()
        self.last_eval = result
        clock.last_eval_at = agent.env_steps
        while clock.next_eval_at <= agent.env_steps:
            clock.next_eval_at += ctx.eval_every
        row = {"env_steps": agent.env_steps, "mean_return": result.mean_return, "std_return": result.std_return,
               "n_episodes": result.n_episodes, "wall_time_s": self.tick()}
        ctx.evaluations.append(row)
        if self._evaluations_log is not None:
            self._evaluations_log.append({**row, "episode_returns": result.returns})
        self.tb.scalars(agent.env_steps, {"mean_return": result.mean_return}, "eval")
        return result

    def checkpoint(self) -> Path | None:
        agent, ctx = self.agent, self.agent.ctx
        if ctx.run_dir is None:
            return None
        self.tick()
        ctx.clock.last_checkpoint_at = agent.env_steps
        return ctx.run_dir.write_checkpoint(lambda path: agent.save(path, include_buffer=True))

    def finish(self) -> None:
        agent, ctx = self.agent, self.agent.ctx
        if ctx.run_dir is None:
            return
        ctx.run_dir.write_summary(summarise(agent, self.commit))
        if ctx.evaluations:
            from .plotting import plot_learning_curve

            title = f"{agent.algo.upper()} on {ctx.task.name} (seed {ctx.seed})"
            with writing(ctx.run_dir.curve_path):
                plot_learning_curve(ctx.run_dir.read_evaluations(), ctx.run_dir.curve_path, title=title,
                                    target=ctx.task.target_return)
