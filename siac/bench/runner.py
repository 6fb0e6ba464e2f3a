"""``siac bench``: train a grid with local worker processes (or, with ``--backend ray``, as tasks on a Ray
cluster: :mod:`siac.bench.ray_backend`), resumably; ``siac bench status``, ``siac bench adopt`` and
``siac bench export``.

The bench process (the driver) validates the grid, records it in the results store (see
:mod:`siac.bench.store`), then keeps up to ``--workers`` worker processes busy: it claims a run (with the
other runs of its group, where the arm trains several seeds per process), spawns a worker process (one torch
thread, :mod:`siac.bench.worker`) that takes the claims over, refreshes their heartbeats and calls
:func:`siac.run.train_seeds` on the runs' specs, which resumes each run directory from its checkpoint where
there is one. The worker records the results itself, so a worker outlives a killed driver and still
records its runs. Killed at any moment and started again, a bench resumes every unfinished run and never
touches a finished one.

``siac bench export DIR DEST`` copies the record of each finished run (its run directory without the
checkpoints) to DEST/<arm>/<env>/seed<s>, the layout of DIR/runs: a grid trained in pieces on machines that
do not keep their files keeps its finished runs that way (committed, for instance), and a fresh directory
whose runs/ is restored from DEST trains only the rest, since a worker only reopens a finished run.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path
from typing import TextIO

from siac.bench.grid import Grid, GridRun, run_path, spec_from_json, spec_to_json
from siac.bench.progress import ProgressDisplay, interrupted, live_progress, outcome, progress_line, settled
from siac.bench.store import STATUSES, STORE_NAME, Store
from siac.bench.worker import already_finished, log_path, work
from siac.core.errors import OneLineParser, RunDirectoryError, UserError
from siac.core.interrupt import sigterm_as_keyboard_interrupt
from siac.core.rundir import RunDirectory, RunStatus

# -- the driver ---------------------------------------------------------------------------------------
BACKENDS = ("local", "ray")


def check_driver_options(*, workers: int | None, retries: int, stale_after_s: float, heartbeat_s: float,
                         backend: str, address: str | None) -> None:
    """Raise a one-line :class:`UserError` for a driver setting that cannot work (``--dry-run`` checks them too):
    workers below 1, negative retries, a heartbeat or stale time that is not a positive finite number, a stale
    time not above the heartbeat, an unknown backend, or an address that is missing, malformed or given
    without the ray backend."""
    if workers is not None and workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    if retries < 0:
        raise UserError(f"--retries must be at least 0, got {retries}")
    for option, value in (("--heartbeat", heartbeat_s), ("--stale-after", stale_after_s)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{option} must be a positive number of seconds, got {value}")
    if stale_after_s <= heartbeat_s:
        raise UserError(f"--stale-after ({stale_after_s} s) must be above --heartbeat ({heartbeat_s} s)")
    if backend not in BACKENDS:
        raise UserError(f"--backend {backend!r}: choose one of {', '.join(BACKENDS)}")
    if backend == "ray" and address is None:
        raise UserError("--backend ray needs --address HOST:PORT, the address of a running Ray cluster")
    if backend == "local" and address is not None:
        raise UserError("--address is the Ray cluster's: give it with --backend ray")
    if address is not None:
        from siac.bench import ray_backend

        ray_backend.parse_address(address)  # a malformed address is bad input whether or not ray is installed


def run_grid(grid: Grid, directory: Path, *, workers: int | None = None, retries: int = 1,
             stale_after_s: float = 600.0, heartbeat_s: float = 30.0, poll_s: float = 2.0,
             stream: TextIO | None = None, backend: str = "local", address: str | None = None,
             arms: list[str] | None = None) -> int:
    """Train ``grid`` in ``directory`` until every run has finished or failed; 0 if all finished, 1 if some
    failed, 130 if interrupted. ``backend`` "local" runs ``workers`` (default 1) local worker processes;
    "ray" runs the runs as tasks on the Ray cluster at ``address`` (see :mod:`siac.bench.ray_backend`), at
    most ``workers`` at once (default: the cluster's CPUs). ``arms`` (names) trains only those arms' runs,
    the whole grid being recorded all the same; this bench then ends when they have all finished or failed.

    Raises:
        UserError: the grid is invalid, an arm of ``arms`` is not in it, the directory holds another grid,
            or the Ray cluster cannot be reached (before any run starts).
    """
    check_driver_options(workers=workers, retries=retries, stale_after_s=stale_after_s, heartbeat_s=heartbeat_s,
                         backend=backend, address=address)
    check_arms(grid, arms)
    stream = sys.stderr if stream is None else stream
    directory = Path(directory).resolve()
    runs = grid.validate(directory)
    with sigterm_as_keyboard_interrupt():
        return _run(grid, directory, runs, workers, retries, stale_after_s, heartbeat_s, poll_s, stream, backend,
                    address, arms)


def _run(grid: Grid, directory: Path, runs: list[GridRun], workers: int | None, retries: int,
         stale_after_s: float, heartbeat_s: float, poll_s: float, stream: TextIO, backend: str,
         address: str | None, arms: list[str] | None) -> int:
    if backend == "ray":
        from siac.bench import ray_backend

        ray_backend.require_ray()
        ray_backend.check_address(address)
        with Store(directory, create=True) as store:
            record_grid(store, grid, runs, stream)
            record_finished(store, stream)
        ray = ray_backend.connect(address)
        try:  # ray.init makes SIGTERM exit the driver at once, without giving the claims back
            with Store(directory) as store, sigterm_as_keyboard_interrupt():
                return ray_backend.drive(store, directory, ray, workers=workers, max_failures=retries + 1,
                                         stale_after_s=stale_after_s, heartbeat_s=heartbeat_s, poll_s=poll_s,
                                         stream=stream, arms=arms)
        finally:
            ray.shutdown()
    with Store(directory, create=True) as store:
        record_grid(store, grid, runs, stream)
        record_finished(store, stream)
        return _drive(store, directory, workers or 1, retries + 1, stale_after_s, heartbeat_s, poll_s, stream,
                      arms)


def check_arms(grid: Grid, arms: list[str] | None) -> None:
    """Refuse (UserError) an ``--arms`` selection that is empty or names an arm the grid does not have."""
    if arms is None:
        return
    names = [arm.name for arm in grid.arms]
    unknown = [a for a in arms if a not in names]
    if not arms or unknown:
        raise UserError(f"--arms: {'no arm given' if not arms else 'unknown arm ' + ', '.join(unknown)}; "
                        f"the grid's arms are {', '.join(names)}")


def record_grid(store: Store, grid: Grid, runs: list[GridRun], stream: TextIO) -> None:
    """Record ``grid`` in its directory's store (see :meth:`Store.initialise`), saying which runs it adds
    where it grows the grid recorded there."""
    recorded = store.definition() is not None
    added = store.initialise(grid.definition_json(), [r.store_row() for r in runs])
    if recorded and added:
        print(f"grid {store.directory}: grows by {len(added)} runs ({', '.join(added)}); the runs recorded there "
              "are kept", file=stream)


def record_finished(store: Store, stream: TextIO) -> None:
    """Mark finished the pending runs whose run directories already hold a run finished at their budget
    (restored from kept records, or finished before the store heard of it), so that no worker starts for
    them and the counts and the ETA say so from the start. A directory that cannot be read is left to the
    worker, which reports it as the run's failure."""
    found = []
    for row in store.rows():
        if row.status != "pending":
            continue
        try:
            summary = already_finished(spec_from_json(row.spec))
        except RunDirectoryError:
            continue
        if summary is not None:
            store.finish(row.key, None, summary, summary.get("wall_time_s"))
            found.append(row.key)
    if found:
        print(f"grid {store.directory}: {len(found)} run(s) found finished in their run directories",
              file=stream)


def _drive(store: Store, directory: Path, workers: int, max_failures: int, stale_after_s: float,
           heartbeat_s: float, poll_s: float, stream: TextIO, arms: list[str] | None = None) -> int:
    context = multiprocessing.get_context("spawn")
    os.environ["OMP_NUM_THREADS"] = "1"  # inherited by the workers
    logs = directory / "logs"
    logs.mkdir(exist_ok=True)
    active: dict[tuple[str, ...], multiprocessing.process.BaseProcess] = {}
    display = ProgressDisplay(stream)
    try:
        while True:
            for keys, process in list(active.items()):
                if process.exitcode is not None:
                    del active[keys]
                    if process.exitcode != 0:
                        for key in keys:
                            store.fail(key, process.pid, f"worker process exited with code {process.exitcode}",
                                       max_failures)
            while len(active) < workers:
                rows = store.claim(stale_after_s, max_failures, arms=arms)
                if not rows:
                    break
                keys = tuple(r.key for r in rows)
                process = context.Process(target=work, args=(str(directory), list(keys), os.getpid(), heartbeat_s,
                                                             max_failures, str(log_path(logs, rows[0].group))),
                                          daemon=False)
                process.start()
                active[keys] = process
            display.show(store, workers, stale_after_s, arms)
            if not active and settled(store.rows(), arms):
                break
            time.sleep(poll_s)
    except KeyboardInterrupt:
        _stop_workers(store, active)
        return interrupted(stream)
    return outcome(store, stream)


def _stop_workers(store: Store, active: dict[tuple[str, ...], multiprocessing.process.BaseProcess]) -> None:
    """Ask every live worker to stop and wait for it: each saves its checkpoint and gives its claims back.
    SIGTERM reaches the workers however the bench was stopped (Ctrl-C in a terminal reaches them too, a
    ``kill`` of the bench alone does not), and a worker that has had Ctrl-C already is not hurried by it. The
    claims of a worker that died before it could give them back are given back here."""
    for process in active.values():
        if process.exitcode is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(process.pid, signal.SIGTERM)
    for keys, process in active.items():
        process.join(timeout=120)
        if process.exitcode is not None:
            for key in keys:
                for holder in (process.pid, os.getpid()):  # the worker's claim, or the bench's before it started
                    store.release(key, holder)


def plan_text(grid: Grid, directory: Path) -> str:
    """What ``run_grid`` would train in ``directory``, after the checks it makes before the first run (the
    grid's validation, and a store there holding this grid or none), writing nothing: one line per arm and
    task, then one per run.

    Raises:
        UserError: the grid is invalid or the directory holds a different grid.
    """
    directory = Path(directory).resolve()
    runs = grid.validate(directory)
    state = "new directory"
    statuses: dict[str, str] = {}
    if (directory / STORE_NAME).is_file():
        with Store(directory) as store:
            if store.definition() is not None:
                added = store.growth(grid.definition_json(), [r.store_row() for r in runs])
                statuses = {r.key: r.status for r in store.rows()}
                state = ("resumes the grid recorded there" if not added else
                         f"grows the grid recorded there by {len(added)} runs")
    lines = [f"grid {directory} ({state}): {len(runs)} runs of {grid.total_steps:,} samplings, evaluation every "
             f"{grid.eval_every:,} with {grid.eval_episodes or 'the task default'} episodes, target "
             f"{'the task default' if grid.target is None else grid.target}", ""]
    for arm in grid.arms:
        members = [r for r in runs if r.arm == arm.name]
        seeds = sorted({r.seed for r in members})
        lines.append(f"{arm.name:<20} {arm.algo} ({members[0].spec.preset}) seeds {','.join(map(str, seeds))}"
                     + (f", {arm.seeds_per_process} per process" if arm.seeds_per_process > 1 else "")
                     + (f" overrides {dict(arm.overrides)}" if arm.overrides else ""))
    lines.append("")
    lines += [f"{r.key:<52} {statuses.get(r.key, 'pending'):<9} {r.spec.out}" for r in runs]
    return "\n".join(lines)


# -- status and adopt ---------------------------------------------------------------------------------
def status_text(directory: Path, stale_after_s: float = 600.0) -> str:
    """The grid's state. Its ETA assumes as many workers as hold live claims now (groups running, not
    stale), or one where none does: the store does not know how many benches will train the rest."""
    with Store(directory) as store:
        rows = store.rows()
        claimants = len({r.group for r in rows if r.status in ("claimed", "running") and not r.stale(stale_after_s)})
        workers = max(1, claimants)
        line = progress_line(store, workers, stale_after_s, live=live_progress).removeprefix("grid: ")
        if "ETA" in line:
            plural = "s" if workers > 1 else ""
            line += f" at {workers} worker{plural} ({'as many as train now' if claimants else 'none trains now'})"
        lines = [f"grid {directory}: {line}", ""]
    header = f"{'arm':<20} {'env':<28} {'finished':>8} {'running':>8} {'pending':>8} {'failed':>7} {'stale':>6}"
    lines.append(header)
    groups: dict[tuple[str, str], list] = {}
    for r in rows:
        groups.setdefault((r.arm, r.env), []).append(r)
    for (arm, env), members in groups.items():
        n = {s: sum(r.status == s for r in members) for s in STATUSES}
        stale = sum(r.stale(stale_after_s) for r in members)
        lines.append(f"{arm:<20} {env:<28} {n['finished']:>8} {n['claimed'] + n['running']:>8} {n['pending']:>8} "
                     f"{n['failed']:>7} {stale:>6}")
    now = time.time()
    for r in rows:
        if r.stale(stale_after_s, now):
            age = "never" if r.heartbeat is None else f"{now - r.heartbeat:.0f}s ago"
            lines.append(f"stale claim: {r.key} ({r.status}) by pid {r.pid} on {r.host}, last heartbeat {age}")
    for r in rows:
        if r.failure:
            lines.append(f"{'failed' if r.status == 'failed' else 'crashed'}: {r.key} ({r.failures} failure(s)): "
                         f"{r.failure}")
    return "\n".join(lines)


def _normalised(value):
    import yaml

    return yaml.safe_load(yaml.safe_dump(value))


def protocol_mismatch(spec, config: dict) -> str | None:
    """The first protocol field in which a run directory's config.yaml differs from ``spec``, as 'field:
    theirs != ours', or None where it matches.

    The budget must be the grid's: a longer run is not, up to the grid's budget, the run the grid would
    train: the off-policy loop cuts its last round to end at the budget (SIAC's helper halving what is left),
    so the longer run evaluates at another sampling after another round there; and the budget is where the
    report counts a censored run."""
    from siac.core.envs import resolve_task

    task = resolve_task(spec.env, spec.target, spec.eval_episodes)
    expected = {"algo": spec.algo, "env_id": task.name, "seed": spec.seed, "eval_every": spec.eval_every,
                "eval_episodes": task.eval_episodes, "target_return": task.target_return}
    for field, ours in expected.items():
        if config.get(field) != ours:
            return f"{field}: {config.get(field)!r} != {ours!r}"
    budget = config.get("total_steps")
    if budget != spec.total_steps:
        return f"total_steps: {budget!r} != {spec.total_steps!r}"
    algo_config = spec.config()
    theirs = config.get(spec.algo) or {}
    ours = _normalised(algo_config.to_dict())
    if "given" in theirs:  # Stable-Baselines3's configurations record their preset and the values given
        ours = {"preset": algo_config.base, "given": _normalised(algo_config.given())}
    for name, value in ours.items():
        if theirs.get(name) != value:
            return f"{spec.algo}.{name}: {theirs.get(name)!r} != {value!r}"
    return None


def adopt(directory: Path, run_dirs: list[Path], stream: TextIO | None = None) -> int:
    """Take existing run directories into the grid where every protocol field matches one of its runs;
    0 if all were adopted, 2 if some were refused (each refusal says why)."""
    import dataclasses

    stream = sys.stdout if stream is None else stream
    directory = Path(directory).resolve()
    refused = 0
    with Store(directory) as store:
        rows = store.rows()
        for path in run_dirs:
            path = Path(path).resolve()
            record = RunDirectory(path).load()
            if record.config is None:
                print(f"refused {path}: no config.yaml (not a run directory)", file=stream)
                refused += 1
                continue
            mismatches = []
            chosen = None
            for row in rows:
                spec = spec_from_json(row.spec)
                if record.config.get("seed") != spec.seed or record.config.get("algo") != spec.algo:
                    continue
                why = protocol_mismatch(spec, record.config)
                if why is None:
                    chosen = (row, spec)
                    break
                mismatches.append(f"{row.key}: {why}")
            if chosen is None:
                reason = "; ".join(mismatches) if mismatches else (
                    f"no run of the grid has algo {record.config.get('algo')!r} and seed {record.config.get('seed')!r}")
                print(f"refused {path}: {reason}", file=stream)
                refused += 1
                continue
            row, spec = chosen
            finished = record.status is RunStatus.FINISHED
            if row.status == "finished":
                print(f"refused {path}: {row.key} has finished already (in {row.run_dir})", file=stream)
                refused += 1
            elif row.status in ("claimed", "running") and not row.stale(float("inf")):
                print(f"refused {path}: {row.key} is being trained (pid {row.pid} on {row.host})", file=stream)
                refused += 1
            else:
                spec = dataclasses.replace(spec, out=path)
                store.adopt(row.key, str(path), spec_to_json(spec), record.summary if finished else None)
                print(f"adopted {path} as {row.key} ({'finished' if finished else 'to resume'})", file=stream)
    return 2 if refused else 0


def export(directory: Path, destination: Path, stream: TextIO | None = None) -> int:
    """Copy the record of every finished run of the grid in ``directory`` to
    ``destination``/<arm>/<env>/seed<s> (see the module's docstring); the number of runs copied."""
    stream = sys.stdout if stream is None else stream
    with Store(Path(directory)) as store:
        rows = store.rows()
    copied = 0
    for row in rows:
        if row.status != "finished" or row.run_dir is None:
            continue
        run = RunDirectory(row.run_dir)
        if run.status() is not RunStatus.FINISHED:
            print(f"not copied: {row.key}: {row.run_dir} no longer holds a finished run", file=stream)
            continue
        run.copy_record(run_path(Path(destination), row.arm, row.env, row.seed))
        copied += 1
    unfinished = sum(r.status != "finished" for r in rows)
    print(f"copied {copied} finished run(s) of {directory} to {destination} ({unfinished} not finished)",
          file=stream)
    return copied


# -- command line -------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="siac bench", description="Train a grid of algorithms x tasks x seeds under one evaluation protocol "
        "(resumable); `siac bench status DIR`, `siac bench adopt DIR RUN_DIR...`, `siac bench export DIR DEST` (the "
        "finished runs without their checkpoints).")
    parser.add_argument("--grid", type=Path, help="YAML grid file (arms with presets and overrides)")
    parser.add_argument("--algos", help="comma-separated algorithms, one arm each with its default preset")
    parser.add_argument("--envs", help="comma-separated environment ids")
    parser.add_argument("--seeds", help="seeds, e.g. 0-4 or 0,3,5")
    parser.add_argument("--total-steps", type=int, help="environment samplings per run")
    parser.add_argument("--eval-every", type=int)
    parser.add_argument("--eval-episodes", type=int)
    parser.add_argument("--target", type=float)
    parser.add_argument("--checkpoint-every", type=int)
    parser.add_argument("--out", type=Path, required=True, help="grid directory (DIR/grid.sqlite, DIR/runs/...)")
    parser.add_argument("--workers", type=int, default=None,
                        help="runs at once: local worker processes (one torch thread each; default 1), or Ray tasks "
                        "in flight (default: the cluster's CPUs)")
    parser.add_argument("--backend", choices=BACKENDS, default="local",
                        help="local: worker processes on this machine; ray: one Ray task per run on the cluster at "
                        "--address (the ray extra)")
    parser.add_argument("--address", help="the Ray cluster's address, HOST:PORT (as `ray start --head` prints it)")
    parser.add_argument("--arms", help="comma-separated arm names: train only these arms' runs (the whole grid is "
                        "recorded; this bench ends when they are done), e.g. to give a core short runs")
    parser.add_argument("--retries", type=int, default=1, help="retries of a crashed run before it is failed")
    parser.add_argument("--stale-after", type=float, default=600.0, help="seconds without heartbeat for a stale claim")
    parser.add_argument("--heartbeat", type=float, default=30.0, help="seconds between a worker's heartbeats")
    parser.add_argument("--dry-run", action="store_true",
                        help="check the grid as a bench would before its first run and list its runs; train and "
                        "write nothing")
    return parser


def _attach_negative_numbers(argv: list[str]) -> list[str]:
    """``--option -1e3`` as ``--option=-1e3``: argparse takes a negative number written with an exponent for an
    option of its own and refuses it."""
    out: list[str] = []
    for token in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and token.startswith("-"):
            try:
                float(token)
            except ValueError:
                pass
            else:
                out[-1] = f"{out[-1]}={token}"
                continue
        out.append(token)
    return out


def main(argv: list[str]) -> int:
    if argv and argv[0] == "status":
        if len(argv) != 2:
            raise UserError("usage: siac bench status DIR")
        print(status_text(Path(argv[1])))
        return 0
    if argv and argv[0] == "adopt":
        if len(argv) < 3:
            raise UserError("usage: siac bench adopt DIR RUN_DIR [RUN_DIR ...]")
        return adopt(Path(argv[1]), [Path(p) for p in argv[2:]])
    if argv and argv[0] == "export":
        if len(argv) != 3:
            raise UserError("usage: siac bench export DIR DEST")
        export(Path(argv[1]), Path(argv[2]))
        return 0
    parser = _parser()
    parser.__class__ = OneLineParser
    args = parser.parse_args(_attach_negative_numbers(argv))
    protocol = {"eval_every": args.eval_every, "eval_episodes": args.eval_episodes, "target": args.target,
                "checkpoint_every": args.checkpoint_every}
    if args.grid is not None:
        if args.algos:
            raise UserError("give the arms either with --algos or in --grid, not both")
        grid = Grid.from_yaml(args.grid, envs=args.envs, seeds=args.seeds, total_steps=args.total_steps, **protocol)
    else:
        missing = [o for o, v in (("--algos", args.algos), ("--envs", args.envs), ("--seeds", args.seeds),
                                  ("--total-steps", args.total_steps)) if v is None]
        if missing:
            raise UserError(f"siac bench needs {', '.join(missing)} (or --grid FILE)")
        grid = Grid.from_options(args.algos, args.envs, args.seeds, args.total_steps,
                                 **{k: v for k, v in protocol.items() if v is not None})
    check_driver_options(workers=args.workers, retries=args.retries, stale_after_s=args.stale_after,
                         heartbeat_s=args.heartbeat, backend=args.backend, address=args.address)
    arms = None if args.arms is None else [a for a in args.arms.split(",") if a]
    check_arms(grid, arms)
    if args.dry_run:
        print(plan_text(grid, args.out))
        return 0
    return run_grid(grid, args.out, workers=args.workers, retries=args.retries, stale_after_s=args.stale_after,
                    heartbeat_s=args.heartbeat, backend=args.backend, address=args.address, arms=arms)


__all__ = ["main", "check_arms", "check_driver_options", "run_grid", "plan_text", "status_text", "adopt", "export",
           "protocol_mismatch", "progress_line"]
