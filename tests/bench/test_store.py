"""The results store: exclusive claims under concurrency, stale claims reclaimed and shown, bounded retries."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import threading
import time

from siac.bench.runner import status_text
from siac.bench.store import Store, hostname


def _store(tmp_path, n=6, group=None, arm=lambda i: "a", spec="{}") -> Store:
    group = group or (lambda i: f"{arm(i)}/E/seed{i}")
    store = Store(tmp_path, create=True)
    store.initialise('{"grid": 1}', [(f"{arm(i)}/E/seed{i}", arm(i), "E", i, spec, f"runs/{i}", group(i))
                                     for i in range(n)])
    return store


def test_concurrent_claims_take_each_run_once(tmp_path):
    _store(tmp_path, n=40).close()
    taken: list[str] = []

    def claimer():
        store = Store(tmp_path)
        while rows := store.claim(600, 2):  # this (live) process's pid: the claims stay fresh
            assert len(rows) == 1
            taken.append(rows[0].key)
        store.close()

    threads = [threading.Thread(target=claimer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(taken) == sorted(f"a/E/seed{i}" for i in range(40))
    with Store(tmp_path) as store:
        assert store.definition() == {"grid": 1}
        assert {r.status for r in store.rows()} == {"claimed"}


def test_stale_claims_are_shown_and_reclaimed(tmp_path):
    store = _store(tmp_path, n=3)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    with store.transaction() as db:  # a claim by a dead pid, one with an old heartbeat, one alive and fresh
        db.execute("UPDATE runs SET status='running', pid=?, host=?, heartbeat=? WHERE seed=0",
                   (dead.pid, hostname(), time.time()))
        db.execute("UPDATE runs SET status='running', pid=1, host='elsewhere', heartbeat=? WHERE seed=1",
                   (time.time() - 10_000,))
        db.execute("UPDATE runs SET status='running', pid=?, host=?, heartbeat=? WHERE seed=2",
                   (subprocess.os.getpid(), hostname(), time.time()))
    text = status_text(tmp_path, stale_after_s=600)
    assert f"stale claim: a/E/seed0 (running) by pid {dead.pid}" in text
    assert "stale claim: a/E/seed1 (running) by pid 1 on elsewhere" in text and "seed2 (running)" not in text
    assert "2 stale" in text
    claimed = [r.key for _ in range(2) for r in store.claim(600, 2)]
    assert claimed == ["a/E/seed0", "a/E/seed1"] and store.claim(600, 2) == []
    assert all(r.failures == 0 for r in store.rows())  # reclaiming is not a failure
    store.close()


def test_a_crash_is_retried_then_failed(tmp_path):
    store = _store(tmp_path, n=1)
    for expected in ("pending", "failed"):
        (row,) = store.claim(600, 2)
        assert store.start(row.key, row.pid, 4242)
        assert store.fail(row.key, 4242, "RuntimeError: boom", max_failures=2) == expected
    assert store.claim(600, 2) == []
    row = store.rows()[0]
    assert (row.status, row.failures, row.attempts, row.failure) == ("failed", 2, 2, "RuntimeError: boom")
    assert "failed: a/E/seed0 (2 failure(s)): RuntimeError: boom" in status_text(tmp_path)
    store.close()


def test_a_claim_takes_every_claimable_run_of_a_group_and_nothing_else(tmp_path):
    store = _store(tmp_path, n=5, group=lambda i: "a/E/seeds0,1,2" if i < 3 else f"a/E/seed{i}")
    store.finish("a/E/seed1", None, {"done": True}, 1.0)  # e.g. adopted: not trained again
    first = store.claim(600, 2)
    assert [r.key for r in first] == ["a/E/seed0", "a/E/seed2"] and {r.status for r in first} == {"claimed"}
    assert {r.group for r in first} == {"a/E/seeds0,1,2"}
    assert [r.key for r in store.claim(600, 2)] == ["a/E/seed3"]
    assert [r.key for r in store.claim(600, 2)] == ["a/E/seed4"]
    assert store.claim(600, 2) == []
    for r in first:  # a crashed group: each of its runs failed once and is claimed again together
        store.start(r.key, r.pid, 4242)
        assert store.fail(r.key, 4242, "RuntimeError: boom", max_failures=2) == "pending"
    assert [r.key for r in store.claim(600, 2)] == ["a/E/seed0", "a/E/seed2"]
    store.close()


def test_a_claim_limited_to_some_arms_takes_only_their_runs(tmp_path):
    store = Store(tmp_path, create=True)
    store.initialise('{"grid": 1}', [(f"{arm}/E/seed{i}", arm, "E", i, "{}", f"runs/{arm}{i}", f"{arm}/E/seed{i}")
                                     for arm in ("slow", "quick") for i in range(2)])
    assert [r.key for r in store.claim(600, 2, arms=["quick"])] == ["quick/E/seed0"]
    assert [r.key for r in store.claim(600, 2, arms=["quick"])] == ["quick/E/seed1"]
    assert store.claim(600, 2, arms=["quick"]) == []
    assert [r.key for r in store.claim(600, 2)] == ["slow/E/seed0"]
    store.close()


def test_a_store_written_before_groups_opens_with_each_run_its_own_group(tmp_path):
    import sqlite3

    db = sqlite3.connect(tmp_path / "grid.sqlite")
    db.executescript("""
        CREATE TABLE grid (id INTEGER PRIMARY KEY CHECK (id = 1), definition TEXT NOT NULL, created REAL NOT NULL);
        CREATE TABLE runs (key TEXT PRIMARY KEY, arm TEXT NOT NULL, env TEXT NOT NULL, seed INTEGER NOT NULL,
            spec TEXT NOT NULL, run_dir TEXT NOT NULL, status TEXT NOT NULL DEFAULT 'pending',
            attempts INTEGER NOT NULL DEFAULT 0, failures INTEGER NOT NULL DEFAULT 0, failure TEXT, summary TEXT,
            pid INTEGER, host TEXT, heartbeat REAL, wall_time_s REAL, updated REAL);
        INSERT INTO grid VALUES (1, '{"grid": 1}', 0);
        INSERT INTO runs (key, arm, env, seed, spec, run_dir) VALUES ('a/E/seed0', 'a', 'E', 0, '{}', 'r0'),
                                                                   ('a/E/seed1', 'a', 'E', 1, '{}', 'r1');
    """)
    db.close()
    with Store(tmp_path) as store:
        assert [r.group for r in store.rows()] == ["a/E/seed0", "a/E/seed1"]
        assert [r.key for r in store.claim(600, 2)] == ["a/E/seed0"]


def test_the_eta_counts_a_group_trained_together_once(tmp_path):
    from siac.bench.progress import progress_line

    # two groups of three seeds, then two runs alone; a group's seeds share one process, so their wall overlaps
    store = _store(tmp_path, n=8, group=lambda i: f"a/E/seeds{i // 3}" if i < 6 else f"a/E/seed{i}")
    for i in range(3):
        store.finish(f"a/E/seed{i}", None, {}, 3600.0 + i)  # the first group: 1 h 00 min 02 s at most
    store.finish("a/E/seed6", None, {}, 1200.0)  # a run alone: 20 min
    # finished groups: 3602 s and 1200 s, mean 2401 s; left: the second group and seed7, 2 groups on 2 workers
    assert progress_line(store, 2, 600) == "grid: 4/8 done, 0 running, 0 failed, 4 pending; ETA 40m01s"
    assert progress_line(store, 1, 600).endswith("; ETA 1h20m")
    store.close()


def test_the_eta_weighs_each_arm_by_its_own_wall_times_and_a_bench_by_its_arms(tmp_path):
    from siac.bench.progress import progress_line

    arm = {0: "cheap", 1: "cheap", 2: "cheap", 3: "dear", 4: "dear", 5: "dear", 6: "new"}
    store = _store(tmp_path, n=7, arm=lambda i: arm[i])
    for i in range(3):
        store.finish(f"{arm[i]}/E/seed{i}", None, {}, 100.0)  # cheap: all three done, 100 s each
    store.finish("dear/E/seed3", None, {}, 3600.0)  # dear: one of three done, 1 h
    # left: dear's 2 runs at its own 3600 s, new's 1 at the mean of every finished group (3900 / 4 = 975 s);
    # one mean over all finished groups would say (2 + 1) x 975 s = 48m45s
    assert progress_line(store, 1, 600).endswith("; ETA 2h16m")  # 7200 + 975 = 8175 s
    assert progress_line(store, 2, 600).endswith("; ETA 1h08m")
    assert progress_line(store, 1, 600, ["dear"]).endswith("; ETA 2h00m for its arms")
    assert progress_line(store, 1, 600, ["cheap"]).endswith("; done for its arms")
    store.close()


def _running(store, *seeds):
    with store.transaction() as db:
        db.execute(f"UPDATE runs SET status='running', pid=?, host=?, heartbeat=? WHERE seed IN "
                   f"({', '.join('?' * len(seeds))})", (subprocess.os.getpid(), hostname(), time.time(), *seeds))


def test_the_eta_takes_the_pace_of_the_running_runs_over_the_finished_ones(tmp_path):
    from siac.bench.progress import progress_line

    # one seed finished in 1 h on a faster machine; seed 1 trains here at half that pace: 500 of 1,000
    # samplings in 1 h. It has 1 h left, and seeds 2 and 3 will take 2 h each at its pace: 5 h, not the
    # 2 h 30 min the finished seed's hour gives
    arm = {0: "a", 1: "a", 2: "a", 3: "a", 4: "b"}
    store = _store(tmp_path, n=5, arm=lambda i: arm[i], spec='{"total_steps": 1000}')
    store.finish("a/E/seed0", None, {}, 3600.0)
    _running(store, 1)
    live = {"a/E/seed1": (500.0, 3600.0)}
    pace = lambda row: live.get(row.key)  # noqa: E731
    assert progress_line(store, 1, 600, ["a"], pace).endswith("; ETA 5h00m for its arms")
    assert progress_line(store, 1, 600, ["a"]).endswith("; ETA 3h00m for its arms")  # no pace: 3 x 1 h
    # an arm with no group of its own finished or running takes the mean over every arm's groups, the
    # projected 2 h of the running one included: (1 h + 2 h) / 2
    assert progress_line(store, 1, 600, ["b"], pace).endswith("; ETA 1h30m for its arms")
    live["a/E/seed1"] = (1000.0, 7200.0)  # at its budget, not yet finished: nothing left of it
    assert progress_line(store, 1, 600, ["a"], pace).endswith("; ETA 4h00m for its arms")
    store.close()


def test_live_progress_reads_the_last_progress_row_of_the_run_directory(tmp_path):
    from siac.bench.progress import live_progress
    from siac.core.rundir import RunDirectory

    store = _store(tmp_path / "grid", n=1, spec='{"total_steps": 1000}')
    row = store.rows()[0]
    assert live_progress(row) is None  # no run directory here (a Ray run elsewhere, say)
    store.close()
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    log = RunDirectory(run_dir).progress(["env_steps", "loss", "wall_time_s"])
    log.append({"env_steps": 100, "loss": 1.0, "wall_time_s": 12.5})
    log.append({"env_steps": 300, "loss": None, "wall_time_s": 40.0})
    moved = dataclasses.replace(row, run_dir=str(run_dir))
    assert live_progress(moved) == (300.0, 40.0)
    with open(run_dir / "progress.csv", "a") as half_written:
        half_written.write("400,0.5,55.0,7\n")  # a row longer than the header: unreadable, so no pace
    assert live_progress(moved) is None


def test_the_progress_display_prints_when_the_counts_change_not_the_eta(tmp_path):
    import io

    from siac.bench.progress import ProgressDisplay

    store = _store(tmp_path, n=3, spec='{"total_steps": 1000}')
    store.finish("a/E/seed0", None, {}, 3600.0)
    _running(store, 1)
    pace = {"steps": 100.0}
    reads: list[str] = []

    def live(row):
        reads.append(row.key)
        return pace["steps"], 360.0

    stream = io.StringIO()
    display = ProgressDisplay(stream, live)
    display.show(store, 1, 600)
    pace["steps"] = 900.0
    display.show(store, 1, 600)  # the same counts, read again only after LIVE_EVERY_S: not printed
    assert stream.getvalue().count("\n") == 1 and reads == ["a/E/seed1"]
    store.finish("a/E/seed1", None, {}, 3000.0)
    display.show(store, 1, 600)
    assert stream.getvalue().splitlines()[1].startswith("grid: 2/3 done, 0 running")
    store.close()


def test_status_gives_the_eta_at_as_many_workers_as_hold_live_claims(tmp_path):
    store = _store(tmp_path, n=6)
    store.finish("a/E/seed0", None, {}, 3600.0)
    assert "; ETA 5h00m at 1 worker (none trains now)" in status_text(tmp_path)
    _running(store, 1, 2)  # two live claims and one stale: two workers train now
    with store.transaction() as db:
        db.execute("UPDATE runs SET status='running', pid=1, host='elsewhere', heartbeat=? WHERE seed=3",
                   (time.time() - 10_000,))
    # five runs left at the one finished run's hour, on two workers
    assert "; ETA 2h30m at 2 workers (as many as train now)" in status_text(tmp_path, stale_after_s=600)
    store.close()
