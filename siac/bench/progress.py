"""What the local and the Ray drivers of a grid show while they run and when they end: one progress line,
printed when its counts change or once a minute, then the failed runs and the grid's exit status; and the one
condition on which both end (:func:`settled`)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

from siac.bench.store import STATUSES, RunRow, Store
from siac.core.errors import RunDirectoryError
from siac.core.rundir import RunDirectory

#: (samplings done, wall seconds so far) of a running run, or None where that is not known here.
LiveProgress = Callable[[RunRow], "tuple[float, float] | None"]

#: A progress line that has not changed is printed again after this many seconds, to show the driver lives.
REPEAT_S = 60
#: A running run's progress.csv is read again for the ETA after this many seconds.
LIVE_EVERY_S = 30


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


def live_progress(row: RunRow) -> tuple[float, float] | None:
    """(samplings done, wall seconds so far) from the last row of the run's progress.csv, or None where the
    run directory is not readable here (a Ray run on another machine), has no progress yet, or its last row
    is being written."""
    try:
        rows = RunDirectory(Path(row.run_dir)).read_progress()
    except (OSError, RunDirectoryError):
        return None
    if not rows:
        return None
    steps, wall = rows[-1].get("env_steps"), rows[-1].get("wall_time_s")
    return (steps, wall) if steps and wall and steps > 0 and wall > 0 else None


def _remaining(members: list[RunRow], live: LiveProgress | None) -> tuple[float, float] | None:
    """A running group's projected (whole wall time, wall time left) at its own pace so far, or None."""
    running = [r for r in members if r.status == "running"]
    if live is None or not running:
        return None
    progress = live(running[0])  # a group's seeds share one process and advance together
    if progress is None:
        return None
    total = json.loads(running[0].spec).get("total_steps")
    if not total:
        return None
    steps, wall = progress
    whole = wall * max(float(total), steps) / steps
    return whole, whole - wall


def progress_line(store: Store, workers: int, stale_after_s: float, arms: list[str] | None = None,
                  live: LiveProgress | None = None) -> str:
    """'grid: F/N done, R running, X failed, P pending[, S stale]; ETA ...'. The ETA sums, over the arms, the
    wall time each arm's groups left (a run alone, or the seeds one worker trains together) will take, and
    divides it by the workers: arms differ in cost by a factor of 50 or more. A running group whose progress
    ``live`` reports takes what its own pace so far leaves; every other group left takes its arm's wall time
    per group: at the pace of the arm's running groups where there are some (this machine's pace now, which
    may differ from that of the machine that trained the finished ones), else the mean wall time of its
    finished groups, else the mean over every arm's groups. ``arms`` (a bench that trains only those): the
    ETA is of their groups alone."""
    rows = store.rows()
    count = {s: sum(r.status == s for r in rows) for s in STATUSES}
    running = count["claimed"] + count["running"]
    stale = sum(r.stale(stale_after_s) for r in rows)
    groups: dict[str, list[RunRow]] = {}
    for r in rows:
        groups.setdefault(r.group, []).append(r)
    walls: dict[str, list[float]] = {}  # per arm: wall time per group, finished
    paced: dict[str, list[float]] = {}  # per arm: wall time per group projected from running groups' pace
    left: dict[str, list[float | None]] = {}  # per arm, per group left: its wall time left where known
    for members in groups.values():
        arm = members[0].arm
        if all(r.status == "finished" and r.wall_time_s for r in members):
            walls.setdefault(arm, []).append(max(r.wall_time_s for r in members))
            continue
        projected = _remaining(members, live)
        if projected is not None:
            paced.setdefault(arm, []).append(projected[0])
        if any(r.status in ("pending", "claimed", "running") for r in members) and (arms is None or arm in arms):
            left.setdefault(arm, []).append(None if projected is None else projected[1])
    every = [w for per_arm in (*walls.values(), *paced.values()) for w in per_arm]
    if not left:
        eta = "done" if arms is None else "done for its arms"
    elif not every:
        eta = "ETA n/a"
    else:
        def per_group(arm: str) -> float:
            known = paced.get(arm) or walls.get(arm) or every
            return sum(known) / len(known)

        seconds = sum(per_group(arm) if s is None else s for arm, groups_left in left.items() for s in groups_left)
        eta = f"ETA {_duration(seconds / max(1, workers))}" + ("" if arms is None else " for its arms")
    text = (f"grid: {count['finished']}/{len(rows)} done, {running} running, {count['failed']} failed, "
            f"{count['pending']} pending")
    return text + (f", {stale} stale" if stale else "") + f"; {eta}"


class ProgressDisplay:
    """Prints :func:`progress_line` to ``stream`` when the runs' counts change, or once every
    :data:`REPEAT_S` seconds (the ETA alone, which moves with the running runs' pace, does not print it). A
    running run's progress (``live``) is read at most once every :data:`LIVE_EVERY_S` seconds."""

    def __init__(self, stream: TextIO, live: LiveProgress | None = live_progress):
        self.stream, self.shown, self.shown_at = stream, "", 0.0
        self.live, self.read_at = live, {}

    def _live(self, row: RunRow) -> tuple[float, float] | None:
        now = time.monotonic()
        at, progress = self.read_at.get(row.key, (None, None))
        if at is None or now - at >= LIVE_EVERY_S:
            progress = self.live(row)
            self.read_at[row.key] = (now, progress)
        return progress

    def show(self, store: Store, workers: int, stale_after_s: float, arms: list[str] | None = None) -> None:
        line = progress_line(store, workers, stale_after_s, arms, None if self.live is None else self._live)
        counts = line.split("; ")[0]
        if counts != self.shown or time.monotonic() - self.shown_at > REPEAT_S:
            print(line, file=self.stream, flush=True)
            self.shown, self.shown_at = counts, time.monotonic()


def settled(rows: list, arms: list[str] | None) -> bool:
    """Whether every run a bench waits for (the rows of ``arms``; all where None) has finished or failed."""
    return all(r.status in ("finished", "failed") for r in rows if arms is None or r.arm in arms)


def interrupted(stream: TextIO) -> int:
    """Say how to continue an interrupted grid; its exit status."""
    print("\ninterrupted: run `siac bench` again to continue", file=stream)
    return 130


def outcome(store: Store, stream: TextIO) -> int:
    """List the failed runs; the grid's exit status: 1 if some failed, else 0."""
    failed = [r for r in store.rows() if r.status == "failed"]
    for r in failed:
        print(f"failed: {r.key} after {r.failures} attempt(s): {r.failure}", file=stream)
    return 1 if failed else 0
