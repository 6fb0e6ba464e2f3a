"""A grid's worker: the process (local, or a Ray task's) that trains one group of a grid's runs and, as a
local worker, records them in the results store itself, so that it outlives a killed driver.

A local worker takes the claims its driver made over (``running``, its own pid), refreshes their
heartbeats from a thread, calls :func:`siac.run.train_seeds` on the runs' specs (which resumes each run
directory from its checkpoint) and records each summary, or the crash, in the store.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any

from siac.bench.grid import spec_from_json
from siac.bench.store import Store
from siac.core.rundir import RunDirectory, RunStatus
from siac.run import RunSpec


def _heartbeats(directory: Path, keys: list[str], pid: int, every_s: float, stop: threading.Event) -> None:
    store = Store(directory)
    try:
        while not stop.wait(every_s):
            for key in keys:
                store.heartbeat(key, pid)
    finally:
        store.close()


def already_finished(spec: RunSpec) -> dict[str, Any] | None:
    """The summary of ``spec``'s run directory where it has finished at the spec's budget or beyond (it
    finished before its result reached the store: nothing to redo), else None."""
    record = RunDirectory(spec.out).load()
    budget = (record.config or {}).get("total_steps")
    if record.status is RunStatus.FINISHED and isinstance(budget, int) and budget >= spec.total_steps:
        return record.summary
    return None


def train_group(specs: list[RunSpec], label: str) -> list[dict[str, Any]]:
    """Train (or resume) runs that differ only in seed together, as ``siac train --seeds`` does, and return
    their summaries in order; a run that has finished already is not trained again."""
    from siac.run import train_seeds

    summaries = [already_finished(spec) for spec in specs]
    todo = [spec for spec, summary in zip(specs, summaries, strict=True) if summary is None]
    if todo:
        print(f"{time.strftime('%Y-%m-%d %H:%M:%S')} training {label}", flush=True)
        trained = iter(train_seeds(todo))
        summaries = [next(trained) if summary is None else summary for summary in summaries]
    return summaries


def work(directory: str, keys: list[str], claimant: int, heartbeat_s: float, max_failures: int, log: str) -> None:
    """Train the runs ``keys`` (one group) of the grid in ``directory`` together (a worker process's target)."""
    with open(log, "a") as handle:
        os.dup2(handle.fileno(), 1)
        os.dup2(handle.fileno(), 2)
    import torch

    torch.set_num_threads(1)
    pid, store = os.getpid(), Store(Path(directory))
    keys = [key for key in keys if store.start(key, claimant, pid)]
    if not keys:
        return
    stop = threading.Event()
    beat = threading.Thread(target=_heartbeats, args=(Path(directory), keys, pid, heartbeat_s, stop), daemon=True)
    beat.start()
    try:
        started = time.monotonic()
        summaries = train_group([spec_from_json(store.row(key).spec) for key in keys],
                                f"{', '.join(keys)} (pid {pid})")
        for key, summary in zip(keys, summaries, strict=True):
            store.finish(key, pid, summary, summary.get("wall_time_s", time.monotonic() - started))
    except KeyboardInterrupt:
        for key in keys:
            store.release(key, pid)
        raise SystemExit(130) from None
    except BaseException as exc:
        import traceback

        traceback.print_exc()
        for key in keys:
            store.fail(key, pid, f"{type(exc).__name__}: {exc}".splitlines()[0][:500], max_failures)
        raise SystemExit(1) from None
    finally:
        stop.set()
        store.close()



def log_path(logs: Path, group: str) -> Path:
    """The log file of the worker that trains ``group`` (its runs' output, attempt after attempt)."""
    return logs / f"{group.replace('/', '__')}.log"


__all__ = ["already_finished", "log_path", "train_group", "work"]
