"""The results store: exclusive claims under concurrency, stale claims reclaimed and shown, bounded retries."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

from siac.bench.runner import status_text
from siac.bench.store import Store, hostname


def _store(tmp_path, n=6) -> Store:
    store = Store(tmp_path, create=True)
    store.initialise('{"grid": 1}', [(f"a/E/seed{i}", "a", "E", i, "{}", f"runs/{i}") for i in range(n)])
    return store


def test_concurrent_claims_take_each_run_once(tmp_path):
    _store(tmp_path, n=40).close()
    taken: list[str] = []

    def claimer():
        store = Store(tmp_path)
        while (row := store.claim(600, 2)) is not None:  # this (live) process's pid: the claims stay fresh
            taken.append(row.key)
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
    claimed = [store.claim(600, 2).key for _ in range(2)]
    assert claimed == ["a/E/seed0", "a/E/seed1"] and store.claim(600, 2) is None
    assert all(r.failures == 0 for r in store.rows())  # reclaiming is not a failure
    store.close()


def test_a_crash_is_retried_then_failed(tmp_path):
    store = _store(tmp_path, n=1)
    for expected in ("pending", "failed"):
        row = store.claim(600, 2)
        assert store.start(row.key, row.pid, 4242)
        assert store.fail(row.key, 4242, "RuntimeError: boom", max_failures=2) == expected
    assert store.claim(600, 2) is None
    row = store.rows()[0]
    assert (row.status, row.failures, row.attempts, row.failure) == ("failed", 2, 2, "RuntimeError: boom")
    assert "failed: a/E/seed0 (2 failure(s)): RuntimeError: boom" in status_text(tmp_path)
    store.close()
