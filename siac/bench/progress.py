"""What the local and the Ray drivers of a grid show while they run and when they end: one progress line,
printed when it changes or once a minute, then the failed runs and the grid's exit status; and the one
condition on which both end (:func:`settled`)."""

from __future__ import annotations

import time
from typing import TextIO

from siac.bench.store import STATUSES, Store

#: A progress line that has not changed is printed again after this many seconds, to show the driver lives.
REPEAT_S = 60


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    hours, rest = divmod(seconds, 3600)
    return f"{hours}h{rest // 60:02d}m" if hours else f"{rest // 60}m{rest % 60:02d}s"


def progress_line(store: Store, workers: int, stale_after_s: float, arms: list[str] | None = None) -> str:
    """'grid: F/N done, R running, X failed, P pending[, S stale]; ETA ...'. The ETA is, for each arm, the
    mean wall time of its finished groups (a run alone, or the seeds one worker trained together, whose wall
    times overlap) times its groups left, summed over the arms and divided by the workers: arms differ in
    cost by a factor of 50 or more. An arm with no finished group yet counts at the mean over every arm's
    finished groups. ``arms`` (a bench that trains only those): the ETA is of their groups alone."""
    rows = store.rows()
    count = {s: sum(r.status == s for r in rows) for s in STATUSES}
    running = count["claimed"] + count["running"]
    stale = sum(r.stale(stale_after_s) for r in rows)
    groups: dict[str, list] = {}
    for r in rows:
        groups.setdefault(r.group, []).append(r)
    walls: dict[str, list[float]] = {}
    left: dict[str, int] = {}
    for members in groups.values():
        arm = members[0].arm
        if all(r.status == "finished" and r.wall_time_s for r in members):
            walls.setdefault(arm, []).append(max(r.wall_time_s for r in members))
        elif any(r.status in ("pending", "claimed", "running") for r in members) and (arms is None or arm in arms):
            left[arm] = left.get(arm, 0) + 1
    every = [w for arm_walls in walls.values() for w in arm_walls]
    if not left:
        eta = "done" if arms is None else "done for its arms"
    elif not every:
        eta = "ETA n/a"
    else:
        seconds = sum(n * (sum(walls[arm]) / len(walls[arm]) if arm in walls else sum(every) / len(every))
                      for arm, n in left.items())
        eta = f"ETA {_duration(seconds / max(1, workers))}" + ("" if arms is None else " for its arms")
    text = (f"grid: {count['finished']}/{len(rows)} done, {running} running, {count['failed']} failed, "
            f"{count['pending']} pending")
    return text + (f", {stale} stale" if stale else "") + f"; {eta}"


class ProgressDisplay:
    """Prints :func:`progress_line` to ``stream`` when it changes, or once every :data:`REPEAT_S` seconds."""

    def __init__(self, stream: TextIO):
        self.stream, self.shown, self.shown_at = stream, "", 0.0

    def show(self, store: Store, workers: int, stale_after_s: float, arms: list[str] | None = None) -> None:
        line = progress_line(store, workers, stale_after_s, arms)
        if line != self.shown or time.monotonic() - self.shown_at > REPEAT_S:
            print(line, file=self.stream, flush=True)
            self.shown, self.shown_at = line, time.monotonic()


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
