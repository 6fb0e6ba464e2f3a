"""``siac bench --backend ray --address HOST:PORT``: the grid's runs as Ray tasks on a running Ray cluster.

The driver (the bench process) connects to the cluster, claims runs in the results store as the local
backend does, and submits one task per claimed group (one run, or the seeds an arm trains together in one
process), declaring one CPU (and one GPU for runs on ``cuda``). A task trains the group's runs in a Ray
worker process and returns their summaries; the driver alone writes the results store: it marks the runs
running, refreshes the heartbeats of every run in flight, and records each summary, or the crash, when the
task ends. A task is never retried by Ray itself (``max_retries=0``): a crash (the training raised, or its
worker process died) counts as one of each of its runs' failures in the store, and the runs are claimed
again, up to ``--retries`` times, as with local workers.

Storage: a task writes the run directory at its absolute path under the grid directory, and resumes from
the checkpoint there. The workers therefore need the grid directory on storage they share with the driver
(the same path on every node). Without it a run directory, its checkpoints and its log are written on
whichever node ran the task: the driver cannot see the run finished, records a failure saying so, and a
retry on another node starts the run from the beginning rather than from its checkpoint.
"""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import time
from pathlib import Path
from typing import Any, TextIO

from siac.bench.grid import spec_from_json
from siac.bench.progress import ProgressDisplay, interrupted, outcome, settled
from siac.bench.store import Store
from siac.bench.worker import log_path, train_group
from siac.core.errors import UserError
from siac.core.rundir import RunDirectory, RunStatus

INSTALL_HINT = "pip install -e .[ray]"


class MissingRayError(UserError):
    """The ``ray`` extra is not installed."""


def require_ray() -> Any:
    """Import ray; a :class:`MissingRayError` naming the extra if it is absent."""
    try:
        import ray
    except ModuleNotFoundError as exc:
        if exc.name is None or exc.name.split(".")[0] != "ray":
            raise
        raise MissingRayError(f"ray is not installed; --backend ray needs the 'ray' extra: {INSTALL_HINT}") from None
    return ray


def parse_address(address: str) -> tuple[str, int]:
    """(host, port) of ``HOST:PORT`` or ``ray://HOST:PORT`` (Ray's client protocol).

    Raises:
        UserError: anything else.
    """
    bare = address.removeprefix("ray://")
    host, sep, port = bare.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--address {address!r}: expected HOST:PORT (or ray://HOST:PORT), e.g. 127.0.0.1:6379")
    return host.strip("[]"), int(port)


def check_address(address: str, timeout_s: float = 5.0) -> None:
    """Raise a one-line :class:`UserError` unless something accepts a TCP connection at ``address``: checked
    before any run starts, because Ray itself keeps retrying an address where nothing answers."""
    host, port = parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise UserError(f"--address {address}: no Ray cluster answers there ({reason}); start one with "
                        f"`ray start --head --port {port}` or give the address `ray start` printed") from None


def connect(address: str) -> Any:
    """Check ``address`` and connect this process to the Ray cluster there as its driver."""
    ray = require_ray()
    check_address(address)
    try:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False,
                 runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise UserError(f"--address {address}: cannot connect to a Ray cluster there: "
                        f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
    return ray


def train_remote(spec_jsons: list[str], keys: list[str], log: str) -> list[dict[str, Any]]:
    """The body of one Ray task: train (or resume) the runs of one group together and return their
    summaries; the output goes to ``log``. A run directory that has finished already is not trained again."""
    import torch

    torch.set_num_threads(1)
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as handle, contextlib.redirect_stdout(handle), contextlib.redirect_stderr(handle):
        return train_group([spec_from_json(s) for s in spec_jsons],
                           f"{', '.join(keys)} (pid {os.getpid()} on {socket.gethostname()}, ray)")


def _reason(exc: BaseException) -> str:
    """One line for the store: the training's own exception where Ray wraps one."""
    cause = getattr(exc, "cause", None)
    shown = cause if isinstance(cause, BaseException) else exc
    text = f"{type(shown).__name__}: {shown}".strip()
    return (text.splitlines() or [type(shown).__name__])[0][:500]


def drive(store: Store, directory: Path, ray: Any, *, workers: int | None, max_failures: int, stale_after_s: float,
          heartbeat_s: float, poll_s: float, stream: TextIO, arms: list[str] | None = None) -> int:
    """Train the grid's runs as Ray tasks until every run has finished or failed; the status as
    :func:`siac.bench.runner.run_grid` returns it."""
    pid = os.getpid()
    if workers is None:  # as many runs at once as the cluster has CPUs
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    remote = ray.remote(train_remote)
    logs = directory / "logs"
    logs.mkdir(exist_ok=True)
    in_flight: dict[Any, list[str]] = {}
    display, beat_at = ProgressDisplay(stream), time.monotonic()
    try:
        while True:
            while len(in_flight) < workers:
                rows = store.claim(stale_after_s, max_failures, pid=pid, arms=arms)
                if not rows:
                    break
                rows = [r for r in rows if store.start(r.key, pid, pid)]
                if not rows:
                    continue
                keys = [r.key for r in rows]
                gpus = 1 if spec_from_json(rows[0].spec).device.startswith("cuda") else 0
                ref = remote.options(num_cpus=1, num_gpus=gpus, max_retries=0, name=rows[0].group).remote(
                    [r.spec for r in rows], keys, str(log_path(logs, rows[0].group)))
                in_flight[ref] = keys
            if time.monotonic() - beat_at >= heartbeat_s:
                for keys in in_flight.values():
                    for key in keys:
                        store.heartbeat(key, pid)
                beat_at = time.monotonic()
            ready = ray.wait(list(in_flight), num_returns=1, timeout=poll_s)[0] if in_flight else []
            for ref in ready:
                keys = in_flight.pop(ref)
                _record(store, ray, ref, keys, pid, max_failures)
            display.show(store, workers, stale_after_s, arms)
            if not in_flight:
                if settled(store.rows(), arms):
                    break
                time.sleep(poll_s)  # the rest are held by another bench
    except KeyboardInterrupt:
        for ref in in_flight:
            ray.cancel(ref)  # a KeyboardInterrupt in the task: the run saves its checkpoint
        with contextlib.suppress(Exception):
            ray.wait(list(in_flight), num_returns=len(in_flight), timeout=60)
        for keys in in_flight.values():
            for key in keys:
                store.release(key, pid)
        return interrupted(stream)
    return outcome(store, stream)


def _record(store: Store, ray: Any, ref: Any, keys: list[str], pid: int, max_failures: int) -> None:
    """Record the end of one task: each run's summary, or the crash as one of each run's failures."""
    try:
        summaries = ray.get(ref)
    except Exception as exc:  # every way a task can end without a result is a failure of its runs
        for key in keys:
            store.fail(key, pid, _reason(exc), max_failures)
        return
    for key, summary in zip(keys, summaries, strict=True):
        spec = spec_from_json(store.row(key).spec)
        if RunDirectory(spec.out).load().status is not RunStatus.FINISHED:
            store.fail(key, pid, f"the task finished but {spec.out} is not a finished run here: the Ray workers "
                       "need the grid directory on storage shared with the driver", max_failures)
            continue
        store.finish(key, pid, summary, summary.get("wall_time_s"))


__all__ = ["INSTALL_HINT", "MissingRayError", "check_address", "connect", "drive", "parse_address", "require_ray",
           "train_remote"]

