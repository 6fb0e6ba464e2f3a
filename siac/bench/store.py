"""The results store of a grid directory: DIR/grid.sqlite, an SQLite database in WAL mode.

Schema::

    grid(id INTEGER PRIMARY KEY CHECK (id = 1), definition TEXT, created REAL)
    runs(key TEXT PRIMARY KEY,        -- <arm>/<env>/seed<s>
         arm, env, seed,
         spec TEXT,                   -- the RunSpec as JSON (its out is the run directory)
         run_dir TEXT,
         status TEXT,                 -- pending | claimed | running | finished | failed
         attempts INTEGER,            -- times a worker started the run
         failures INTEGER,            -- times it crashed (a stale claim left by a killed bench is not one)
         failure TEXT,                -- the last crash's reason
         summary TEXT,                -- summary.json's contents, once finished
         pid INTEGER, host TEXT, heartbeat REAL,   -- the claim: who holds the run, and when it last said so
         wall_time_s REAL, updated REAL,
         grp TEXT)                    -- the runs one worker trains together (NULL: the run alone)

Claim protocol: a claim is taken in one ``BEGIN IMMEDIATE`` transaction (one writer at a time), which picks
a pending run or one whose claim is stale, with every other claimable run of its group, and marks them
``claimed`` with the claimant's pid, host and a fresh heartbeat; so two processes never hold one run. The
worker that trains the runs takes the claims over (``running``, its own pid) and refreshes their heartbeats
periodically. A claim is stale when its heartbeat is older than the stale timeout or its pid is dead on this
host; reclaiming it does not count as a failure (the run resumes from its checkpoint). A crash (the
training raised, or its worker process died while the bench that started it was watching) counts as a
failure: the run goes back to pending until it has failed ``retries + 1`` times, then it is ``failed``.
"""

from __future__ import annotations

import json
import os
import socket
import sqlite3
import time
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from siac.core.errors import UserError

STORE_NAME = "grid.sqlite"
STATUSES = ("pending", "claimed", "running", "finished", "failed")
ACTIVE = ("claimed", "running")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS grid (id INTEGER PRIMARY KEY CHECK (id = 1), definition TEXT NOT NULL,
                                 created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    key TEXT PRIMARY KEY, arm TEXT NOT NULL, env TEXT NOT NULL, seed INTEGER NOT NULL, spec TEXT NOT NULL,
    run_dir TEXT NOT NULL, status TEXT NOT NULL DEFAULT 'pending', attempts INTEGER NOT NULL DEFAULT 0,
    failures INTEGER NOT NULL DEFAULT 0, failure TEXT, summary TEXT, pid INTEGER, host TEXT, heartbeat REAL,
    wall_time_s REAL, updated REAL, grp TEXT);
"""


# the keys of a grid's definition in which a grid may differ from the one its directory records, and grow
_GROWABLE = frozenset({"arms", "envs", "seeds"})


def _spec_difference(recorded: dict[str, Any], offered: dict[str, Any]) -> list[str]:
    """The fields in which two runs' specs (as JSON objects) differ, leaving out the run directory (an adopted
    run's lies elsewhere)."""
    return sorted(k for k in (set(recorded) | set(offered)) - {"out"} if recorded.get(k) != offered.get(k))


def hostname() -> str:
    return socket.gethostname()


def pid_alive(pid: int | None) -> bool:
    if pid is None or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass(frozen=True)
class RunRow:
    key: str
    arm: str
    env: str
    seed: int
    spec: str
    run_dir: str
    status: str
    attempts: int
    failures: int
    failure: str | None
    summary: dict[str, Any] | None
    pid: int | None
    host: str | None
    heartbeat: float | None
    wall_time_s: float | None
    group: str

    def stale(self, timeout_s: float, now: float | None = None) -> bool:
        """Whether this row's claim may be taken over: active, and no heartbeat for ``timeout_s`` or a dead pid
        on this host."""
        if self.status not in ACTIVE:
            return False
        now = time.time() if now is None else now
        if self.heartbeat is None or now - self.heartbeat > timeout_s:
            return True
        return self.host == hostname() and not pid_alive(self.pid)


class Store:
    """DIR/grid.sqlite. Every method opens its own short transaction; the object may be shared by threads of
    one process only through separate instances (one connection each)."""

    def __init__(self, directory: Path, *, create: bool = False):
        self.directory = Path(directory)
        self.path = self.directory / STORE_NAME
        if not create and not self.path.is_file():
            raise UserError(f"{self.directory} holds no grid ({STORE_NAME} not found)")
        self.directory.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, timeout=60.0, isolation_level=None)
        self._db.execute("PRAGMA busy_timeout = 60000")
        self._db.execute("PRAGMA journal_mode = WAL")
        self._db.execute("PRAGMA synchronous = NORMAL")
        with self.transaction():
            for statement in filter(None, (s.strip() for s in _SCHEMA.split(";"))):
                self._db.execute(statement)
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(runs)")}
            if "grp" not in columns:  # a store written before runs had groups: each run is its own
                self._db.execute("ALTER TABLE runs ADD COLUMN grp TEXT")

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """One write transaction, taken at once (BEGIN IMMEDIATE), committed or rolled back."""
        self._db.execute("BEGIN IMMEDIATE")
        try:
            yield self._db
        except BaseException:
            self._db.execute("ROLLBACK")
            raise
        self._db.execute("COMMIT")

    # -- the grid -----------------------------------------------------------------------------------
    def definition(self) -> dict[str, Any] | None:
        row = self._db.execute("SELECT definition FROM grid WHERE id = 1").fetchone()
        return None if row is None else json.loads(row[0])

    def initialise(self, definition: str, runs: list[tuple[str, str, str, int, str, str, str]]) -> list[str]:
        """Record the grid (definition JSON; runs as (key, arm, env, seed, spec JSON, run_dir, group), as
        :meth:`siac.bench.grid.GridRun.store_row` gives them) unless it is there already, or grow the
        recorded grid to this one (see :meth:`growth`); the keys of the runs added to a recorded grid.

        Raises:
            UserError: the directory holds a grid this one cannot grow from (naming what differs).
        """
        with self.transaction() as db:
            if self.definition() is None:
                db.execute("INSERT INTO grid (id, definition, created) VALUES (1, ?, ?)", (definition, time.time()))
                added = runs
            else:
                added = self._growth(definition, runs)
                db.execute("UPDATE grid SET definition = ? WHERE id = 1", (definition,))
            now = time.time()
            db.executemany("INSERT INTO runs (key, arm, env, seed, spec, run_dir, grp, updated) "
                           "VALUES (?, ?, ?, ?, ?, ?, ?, ?)", [(*r, now) for r in added])
            return [r[0] for r in added]

    def growth(self, definition: str, runs: list[tuple[str, str, str, int, str, str, str]]) -> list[str]:
        """The keys of the runs that :meth:`initialise` would add to the grid recorded here (all of them where
        none is), writing nothing. A recorded grid grows to another one with the same protocol (budget,
        evaluation, target, checkpoints) that keeps every recorded run as it is (spec and group) and adds
        arms, tasks or seeds; anything else is another grid.

        Raises:
            UserError: the directory holds a grid this one cannot grow from (naming what differs).
        """
        if self.definition() is None:
            return [r[0] for r in runs]
        return [r[0] for r in self._growth(definition, runs)]

    def _growth(self, definition: str, runs: list[tuple[str, str, str, int, str, str, str]]) -> list[tuple]:
        old, new = self.definition(), json.loads(definition)
        recorded = {key: (spec, group) for key, spec, group in
                    self._db.execute("SELECT key, spec, COALESCE(grp, key) FROM runs ORDER BY rowid")}
        if old == new:
            return [r for r in runs if r[0] not in recorded]
        differing = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))

        def refuse(why: str) -> UserError:
            return UserError(f"{self.directory} holds a different grid (differs in: {', '.join(differing)}); "
                             f"{why}; choose another --out")

        if set(differing) - _GROWABLE:
            fixed = ", ".join(sorted(set(differing) - _GROWABLE))
            raise refuse(f"a grid can gain arms, tasks and seeds, but not change its {fixed}")
        offered = {r[0]: r for r in runs}
        for key, (spec, group) in recorded.items():
            if key not in offered:
                raise refuse(f"its run {key} is not in the new one")
            changed = _spec_difference(json.loads(spec), json.loads(offered[key][4]))
            if changed:
                raise refuse(f"its run {key} would change in {', '.join(changed)}")
            if group != offered[key][6]:
                raise refuse(f"its run {key} would train in the group {offered[key][6]} instead of {group}")
        return [r for r in runs if r[0] not in recorded]

    # -- runs ---------------------------------------------------------------------------------------
    def rows(self) -> list[RunRow]:
        cursor = self._db.execute(
            "SELECT key, arm, env, seed, spec, run_dir, status, attempts, failures, failure, summary, pid, host, "
            "heartbeat, wall_time_s, COALESCE(grp, key) FROM runs ORDER BY rowid")
        return [RunRow(*r[:10], None if r[10] is None else json.loads(r[10]), *r[11:]) for r in cursor]

    def row(self, key: str) -> RunRow:
        for r in self.rows():
            if r.key == key:
                return r
        raise KeyError(key)

    def claim(self, stale_after_s: float, max_failures: int, pid: int | None = None,
              arms: Collection[str] | None = None) -> list[RunRow]:
        """Take a pending run (or one whose claim is stale) for ``pid`` (default: this process), with every
        other claimable run of its group, in one transaction; the runs taken, in the grid's order (none when
        there is nothing to take). ``arms``: take only runs of these arms (None: of any). A run that has
        failed ``max_failures`` times becomes ``failed`` instead."""
        pid = os.getpid() if pid is None else pid
        now = time.time()
        with self.transaction() as db:
            group = None
            taken = []
            for row in self.rows():
                if (group is not None and row.group != group) or (arms is not None and row.arm not in arms):
                    continue
                if row.status == "pending" or row.stale(stale_after_s, now):
                    if row.failures >= max_failures:
                        self._set(db, row.key, status="failed", pid=None, host=None, heartbeat=None)
                        continue
                    self._set(db, row.key, status="claimed", pid=pid, host=hostname(), heartbeat=now)
                    group = row.group
                    taken.append(row.key)
            claimed = {r.key: r for r in self.rows()}
            return [claimed[key] for key in taken]

    def start(self, key: str, claimant: int, pid: int) -> bool:
        """The worker ``pid`` takes over ``claimant``'s claim; False if the claim is no longer theirs."""
        with self.transaction() as db:
            cursor = db.execute("UPDATE runs SET status = 'running', pid = ?, heartbeat = ?, "
                                "attempts = attempts + 1, updated = ? WHERE key = ? AND pid = ? AND host = ? "
                                "AND status IN ('claimed', 'running')",
                                (pid, time.time(), time.time(), key, claimant, hostname()))
            return cursor.rowcount == 1

    def heartbeat(self, key: str, pid: int) -> bool:
        """Refresh ``pid``'s claim on ``key``; False if it no longer holds it."""
        with self.transaction() as db:
            cursor = db.execute("UPDATE runs SET heartbeat = ? WHERE key = ? AND pid = ? AND host = ? "
                                "AND status IN ('claimed', 'running')", (time.time(), key, pid, hostname()))
            return cursor.rowcount == 1

    def finish(self, key: str, pid: int | None, summary: dict[str, Any], wall_time_s: float | None) -> None:
        with self.transaction() as db:
            self._set(db, key, status="finished", summary=json.dumps(summary), wall_time_s=wall_time_s, pid=None,
                      host=None, heartbeat=None, failure=None)

    def fail(self, key: str, pid: int | None, reason: str, max_failures: int) -> str:
        """Record a crash of ``pid``'s attempt (if ``pid`` still holds the run; None: whoever holds it); the
        run's new status (pending to retry, or failed)."""
        with self.transaction() as db:
            row = self.row(key)
            if row.status not in ACTIVE or (pid is not None and row.pid != pid):
                return row.status
            status = "failed" if row.failures + 1 >= max_failures else "pending"
            self._set(db, key, status=status, failures=row.failures + 1, failure=reason, pid=None, host=None,
                      heartbeat=None)
            return status

    def release(self, key: str, pid: int) -> None:
        """Give ``pid``'s claim back without a failure (interrupted: the run resumes later)."""
        with self.transaction() as db:
            db.execute("UPDATE runs SET status = 'pending', pid = NULL, host = NULL, heartbeat = NULL, updated = ? "
                       "WHERE key = ? AND pid = ? AND status IN ('claimed', 'running')", (time.time(), key, pid))

    def adopt(self, key: str, run_dir: str, spec: str, summary: dict[str, Any] | None) -> None:
        with self.transaction() as db:
            self._set(db, key, run_dir=run_dir, spec=spec, status="finished" if summary is not None else "pending",
                      summary=None if summary is None else json.dumps(summary),
                      wall_time_s=None if summary is None else summary.get("wall_time_s"), failures=0, failure=None)

    def _set(self, db: sqlite3.Connection, key: str, **values: Any) -> None:
        values["updated"] = time.time()
        assignments = ", ".join(f"{k} = ?" for k in values)
        db.execute(f"UPDATE runs SET {assignments} WHERE key = ?", (*values.values(), key))


__all__ = ["Store", "RunRow", "STORE_NAME", "STATUSES", "hostname", "pid_alive"]
