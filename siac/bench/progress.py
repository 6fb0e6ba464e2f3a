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


def progress_line(store: Store, workers: int, stale_after_s: float) -> str:
    """'grid: F/N done, R running, X failed, P pending[, S stale]; ETA ...'. The ETA is the mean wall time of
    the finished groups (a run alone, or the seeds one worker trained together, whose wall times overlap)
    times the groups left, over the workers."""
    rows = store.rows()
    count = {s: sum(r.status == s for r in rows) for s in STATUSES}
    running = count["claimed"] + count["running"]
    stale = sum(r.stale(stale_after_s) for r in rows)
    groups: dict[str, list] = {}
    for r in rows:
        groups.setdefault(r.group, []).append(r)
    walls = [max(r.wall_time_s for r in members) for members in groups.values()
             if all(r.status == "finished" and r.wall_time_s for r in members)]
    left = sum(any(r.status in ("pending", "claimed", "running") for r in members) for members in groups.values())
    eta = (f"ETA {_duration(sum(walls) / len(walls) * left / max(1, workers))}" if walls and left
           else "ETA n/a" if left else "done")
    text = (f"grid: {count['finished']}/{len(rows)} done, {running} running, {count['failed']} failed, "
            f"{count['pending']} pending")
    return text + (f", {stale} stale" if stale else "") + f"; {eta}"


class ProgressDisplay:
    """Prints :func:`progress_line` to ``stream`` when it changes, or once every :data:`REPEAT_S` seconds."""

    def __init__(self, stream: TextIO):
        self.stream, self.shown, self.shown_at = stream, "", 0.0

    def show(self, store: Store, workers: int, stale_after_s: float) -> None:
        line = progress_line(store, workers, stale_after_s)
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
