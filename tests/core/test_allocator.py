"""siac.core.allocator: under ``flat`` the heap stays flat under the allocation pattern of training (large
short-lived tensors beside small long-lived ones); ``trim``, the default, only releases free pages; and the
tuning can be switched off. Each case runs in its own
interpreter, since glibc's settings hold for the whole process."""

import json
import os
import platform
import subprocess
import sys

import pytest

from siac.core import allocator
from siac.core.errors import ConfigError

glibc = platform.libc_ver()
pytestmark = pytest.mark.skipif(glibc[0] != "glibc", reason="the tuning applies to glibc only")

PATTERN = """
import json, torch
from siac.core import allocator

tuned = allocator.tune_for_long_runs()
big = [torch.ones(70_000) for _ in range(3)]
del big  # freeing large blocks is what raises glibc's own threshold
kept, before = [], allocator.heap_info().arena
for i in range(3000):  # an update's temporaries, freed at once, and one small tensor that outlives them
    a, b = torch.ones(65_536 + 16 * (i % 7)), torch.ones(40_000)
    kept.append(torch.ones(8))
    del a, b
allocator.release_free_heap()
print(json.dumps({"tuned": tuned, "heap_growth_mib": (allocator.heap_info().arena - before) / 2**20}))
"""


def run_pattern(tuning: str) -> dict:
    env = {**os.environ, allocator.TUNING_VARIABLE: tuning}
    out = subprocess.run([sys.executable, "-c", PATTERN], env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout)


def test_with_the_tuning_the_heap_does_not_grow_under_the_training_pattern():
    """Without the tuning, glibc 2.36 grew this heap by 16 to 457 MiB (free space inside it) in repeated runs,
    too variable to assert; with it, by under 0.2 MiB. The threshold at glibc's 32 MiB ceiling grows it by
    over 100 MiB, so the bound below fails for a threshold that is not fixed low."""
    result = run_pattern("flat")
    assert result["tuned"] is True
    assert result["heap_growth_mib"] < 4
    assert run_pattern("1")["tuned"] is True  # the older spelling of flat


def test_the_default_releases_free_pages_and_leaves_the_threshold_to_glibc(monkeypatch):
    """The default does not fix the threshold, since a fixed 128 KiB maps, zeroes and unmaps every large
    tensor each time it is made (about half again the CPU time of SB3's SAC with the zoo's networks)."""
    assert run_pattern("trim")["tuned"] is False
    env = {k: v for k, v in os.environ.items() if k != allocator.TUNING_VARIABLE}
    out = subprocess.run([sys.executable, "-c", PATTERN], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["tuned"] is False
    monkeypatch.delenv(allocator.TUNING_VARIABLE, raising=False)
    monkeypatch.setattr(allocator, "_last_release", -float("inf"))
    assert allocator.mode() == "trim" and allocator.release_free_heap(now=1e9)


def test_the_switch_turns_both_settings_off(monkeypatch):
    monkeypatch.setenv(allocator.TUNING_VARIABLE, "0")
    assert not allocator.enabled()
    assert not allocator.release_free_heap(now=1e9)
    assert run_pattern("0")["tuned"] is False
    monkeypatch.setenv(allocator.TUNING_VARIABLE, "flat")
    assert allocator.enabled()


def test_an_unknown_tuning_is_a_clear_error(monkeypatch):
    monkeypatch.setenv(allocator.TUNING_VARIABLE, "fast")
    with pytest.raises(ConfigError, match="SIAC_MALLOC_TUNING must be trim, flat or 0, got 'fast'"):
        allocator.mode()


def test_releases_are_at_least_the_interval_apart(monkeypatch):
    monkeypatch.setattr(allocator, "_last_release", -float("inf"))
    start = 1e6
    assert allocator.release_free_heap(now=start)
    assert not allocator.release_free_heap(now=start + allocator.RELEASE_INTERVAL_S / 2)
    assert allocator.release_free_heap(now=start + allocator.RELEASE_INTERVAL_S)


def test_a_training_session_applies_the_tuning_and_asks_for_a_release_once_a_round(monkeypatch, tmp_path):
    from siac import SIAC, preset

    calls = {"tune": 0, "release": 0}
    monkeypatch.setattr(allocator, "tune_for_long_runs", lambda: calls.__setitem__("tune", calls["tune"] + 1))
    monkeypatch.setattr(allocator, "release_free_heap", lambda: calls.__setitem__("release", calls["release"] + 1))
    config = preset("l5-no-mixed", width=16, warmup_steps=64, round_steps=50, iterations=5, batch_size=16,
                    buffer_size=1024)
    agent = SIAC("Pendulum-v1", config, seed=100, progress=False, eval_every=10**6)
    agent.learn(64 + 3 * 50)
    assert calls == {"tune": 1, "release": agent.run.state.rounds}
    assert agent.run.state.rounds == 3


def test_heap_info_reads_the_heap_in_use_growing_with_an_allocation():
    before = allocator.heap_info()
    kept = [bytearray(1000) for _ in range(1000)]  # small blocks: inside the heap, not mapped on their own
    after = allocator.heap_info()
    assert before.arena >= before.uordblks > 0
    assert 1000 * 1000 <= after.uordblks - before.uordblks < 2 * 1000 * 1000
    del kept
