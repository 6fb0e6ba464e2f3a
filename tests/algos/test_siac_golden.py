"""SIAC's golden trajectory: tiny training runs through the command line reproduce bit for bit.

``scripts/golden_trajectory.py`` runs the scenarios (LunarLanderContinuous and Pendulum, presets ``l5`` with
the mixed-exploration helper switching on and ``l5-no-mixed``, a two-seed group, a run interrupted in the
middle of an exploration round and resumed) and records each round's losses, lambda, alpha, entropy, mean Q,
N, K, the helper's switch, each evaluation's mean return, and a hash of every action taken. This test
regenerates the record in-process and checks its SHA-256 against the hash below, which was written from the
code the record pins down; regenerating the committed file cannot make it pass. The committed file is there
for a readable difference when the test fails.

Floating-point results are only reproducible on the same kind of CPU with the same PyTorch build, so there is
one record per platform (the script's ``RECORDS``), each generated from the same pinned code on that
platform; on a platform without a record the test is skipped, not failed.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import sys
from pathlib import Path

import gymnasium
import pytest

REPO = Path(__file__).resolve().parents[2]
#: Each record's SHA-256, by file name.
GOLDEN_SHA256 = {
    "siac_trajectory.json": "b86e2189680805a3d8054531a9ffe2865221d473c8472f5b20e5f8520543da9b",
    "siac_trajectory-amd.json": "f73b81ad1ac0b73de184c9f84f4e191fb10d8372af6d8e5bd5aae8cd5073ce47",
    "siac_trajectory-amd-avx2.json": "bebd5dcf63b21900d9881ca61b5c62ecc4bd181853cfd2b2d30c11b61345cf50",
}


def _script():
    name = "golden_trajectory"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "scripts" / "golden_trajectory.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def _differences(expected, actual, where: str = "") -> list[str]:
    """Where two records differ, as 'path: expected -> actual' lines."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        out = []
        for key in [*expected, *(k for k in actual if k not in expected)]:
            if key not in actual or key not in expected:
                out.append(f"{where}/{key}: {'missing' if key not in actual else 'unexpected'}")
            else:
                out += _differences(expected[key], actual[key], f"{where}/{key}")
        return out
    if isinstance(expected, list) and isinstance(actual, list):
        out = [f"{where}: {len(expected)} entries -> {len(actual)}"] if len(expected) != len(actual) else []
        for i, (e, a) in enumerate(zip(expected, actual, strict=False)):
            out += _differences(e, a, f"{where}[{i}]")
        return out
    return [] if expected == actual else [f"{where}: {expected!r} -> {actual!r}"]


def test_golden_trajectory_reproduces_bit_for_bit(tmp_path):
    script = _script()
    path = script.golden_path()
    if path is None:
        pytest.skip(f"no golden record for this platform {script.current_platform()} (records: "
                    f"{sorted(script.RECORDS)}): floating-point kernels differ between CPUs and PyTorch builds")
    try:
        text = script.generate(tmp_path)
    finally:  # the recording environments are not for other tests (they would show in id suggestions)
        for env_id in (script.LUNAR_LANDER_ID, script.PENDULUM_ID):
            gymnasium.registry.pop(env_id, None)
    digest = hashlib.sha256(text.encode()).hexdigest()
    committed_text = path.read_text()
    committed = json.loads(committed_text)
    generated = json.loads(text)
    differences = _differences(committed, generated)
    assert not differences, (f"{len(differences)} differences from {path.relative_to(REPO)} "
                             "(committed -> now):\n" + "\n".join(differences[:40]))
    assert text == committed_text, "same content, different bytes: regenerate with the unchanged script"
    assert digest == GOLDEN_SHA256[path.name], "the committed record is not the one this test pins down"


def test_golden_record_covers_what_it_claims():
    """Every committed record exercises the helper, a group of two seeds and a resume mid-round."""
    paths = set(_script().RECORDS.values())
    assert {p.name for p in paths} == set(GOLDEN_SHA256)
    for path in paths:
        assert hashlib.sha256(path.read_bytes()).hexdigest() == GOLDEN_SHA256[path.name]
        scenarios = json.loads(path.read_text())["scenarios"]
        for name, scenario in scenarios.items():
            assert scenario["step_calls"] > 0 and len(scenario["actions_sha256"]) == 64, name
            for run in scenario["runs"].values():
                assert len(run["progress"]) >= 4 and len(run["evaluations"]) >= 2, name
            # lambda is strictly inside (0, 1) in some round, so the actor's objective takes part in Z
            assert any(0.01 < row["reliability"] < 0.999 for row in run["progress"]), name
        helper_runs = [run for name, s in scenarios.items() if "helper" in name for run in s["runs"].values()]
        assert len(helper_runs) == 5
        for run in helper_runs:
            switched = [row["helper_enabled"] for row in run["progress"]]
            # on in some rounds, and on for two rounds running somewhere (so the helper explored and learned)
            assert 1 in switched and any(a == b == 1 for a, b in zip(switched, switched[1:], strict=False)), switched
        assert set(scenarios["pendulum-l5-helper-two-seeds"]["runs"]) == {"seed100", "seed101"}
        resumed = scenarios["pendulum-l5-helper-resumed-mid-round"]
        assert resumed["return_codes"] == [130, 0]
        stop = resumed["interrupted_after_step"]
        logged = resumed["rounds_logged_at_interrupt"]
        steps = [row["env_steps"] for row in resumed["runs"]["run"]["progress"]]
        # the interrupt fell strictly inside a round, one the helper explored in
        assert logged == [s for s in steps if s < stop] and logged[-1] < stop < steps[len(logged)]
        assert resumed["runs"]["run"]["progress"][len(logged) - 1]["helper_enabled"] == 1
        assert all(run["progress"][0]["helper_enabled"] is None
                   for name, s in scenarios.items() if "no-mixed" in name for run in s["runs"].values())
