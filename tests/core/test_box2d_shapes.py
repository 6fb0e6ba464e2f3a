"""pybox2d's fixture definitions free their shapes once the fix of siac.core.box2d_shapes is in place.

The leak and the fix are measured in fresh interpreters, so that each starts without the fix and without the
other's heap; the bytes in use come from glibc's ``mallinfo2``.
"""

from __future__ import annotations

import gc
import json
import os
import platform
import subprocess
import sys
import weakref
from pathlib import Path

import pytest

pytest.importorskip("Box2D")
import Box2D  # noqa: E402

from siac.core.box2d_shapes import DISABLE_VARIABLE, own_fixture_shapes  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
glibc_only = pytest.mark.skipif(platform.system() != "Linux" or not platform.libc_ver()[0] == "glibc",
                                reason="the bytes in use are read with glibc's mallinfo2")

# Resets LunarLanderContinuous N times after a warm-up and prints the bytes in use it gained per reset, then a
# checksum of a 300-step trajectory from a fixed seed and fixed actions.
PROBE = """
import gc, json
import numpy as np
from siac.core.allocator import heap_info
from siac.core.envs import TASKS, make_env
env = make_env(TASKS["LunarLanderContinuous"])
env.reset(seed=0)
for _ in range(100):
    env.reset()
gc.collect()
before = heap_info().uordblks
for _ in range(1000):
    env.reset()
gc.collect()
per_reset = (heap_info().uordblks - before) / 1000
env.reset(seed=3)
actions = np.random.default_rng(3).uniform(-1, 1, size=(300, 2)).astype(np.float32)
trajectory = []
for action in actions:
    obs, reward, terminated, truncated, _ = env.step(action)
    trajectory.append([float(x) for x in obs] + [float(reward)])
    if terminated or truncated:
        env.reset()
print(json.dumps({"bytes_per_reset": per_reset, "trajectory": trajectory}))
"""


def _probe(fix: bool) -> dict:
    environment = {**os.environ, "PYTHONPATH": str(REPO), DISABLE_VARIABLE: "1" if fix else "0"}
    result = subprocess.run([sys.executable, "-c", PROBE], env=environment, capture_output=True, text=True,
                            timeout=300, check=True)
    return json.loads(result.stdout.strip().splitlines()[-1])


@glibc_only
def test_lunar_lander_resets_keep_no_memory_with_the_fix_and_the_same_trajectories():
    leaking, fixed = _probe(fix=False), _probe(fix=True)
    # Without the fix pybox2d keeps the lander's, the legs' and the terrain's shapes: about 1.6 KiB a reset.
    # If this fails, pybox2d no longer leaks and the fix may be unnecessary.
    assert leaking["bytes_per_reset"] > 1000, leaking["bytes_per_reset"]
    assert fixed["bytes_per_reset"] < 50, fixed["bytes_per_reset"]
    assert fixed["trajectory"] == leaking["trajectory"]


def _in_a_fresh_interpreter(check: str) -> str:
    """The standard output of ``check`` run by a new Python, with the fix enabled (not disabled by the variable)."""
    environment = {**os.environ, "PYTHONPATH": str(REPO)}
    environment.pop(DISABLE_VARIABLE, None)
    return subprocess.run([sys.executable, "-c", check], env=environment, capture_output=True, text=True,
                          timeout=120, check=True).stdout


def test_make_env_puts_the_fix_in_place():
    # A fresh interpreter, as this one may have the fix in place already.
    check = ("import Box2D\n"
             "from siac.core.envs import TASKS, make_env\n"
             "shape = Box2D.b2PolygonShape(box=(1, 2)); Box2D.b2FixtureDef(shape=shape); print(shape.thisown)\n"
             "make_env(TASKS['LunarLanderContinuous']).close()\n"
             "shape = Box2D.b2PolygonShape(box=(1, 2)); Box2D.b2FixtureDef(shape=shape); print(shape.thisown)\n")
    assert _in_a_fresh_interpreter(check).split() == ["False", "True"]


def test_an_agent_given_an_environment_instance_puts_the_fix_in_place():
    check = ("import Box2D, gymnasium\n"
             "from siac import SIAC, SIACConfig\n"
             "env = gymnasium.make('LunarLanderContinuous-v3')\n"
             "SIAC(env, SIACConfig(width=16, mixed_exploration=False), progress=False).close()\n"
             "shape = Box2D.b2PolygonShape(box=(1, 2)); Box2D.b2FixtureDef(shape=shape); print(shape.thisown)\n")
    stdout = _in_a_fresh_interpreter(check)
    assert stdout.split()[-1:] == ["True"], stdout


def test_a_shape_lives_as_long_as_its_definition_and_no_longer():
    assert own_fixture_shapes()
    shape = Box2D.b2PolygonShape(box=(1, 2))
    alive = weakref.ref(shape)
    definition = Box2D.b2FixtureDef(shape=shape, density=1.0)
    assert shape.thisown  # handed back to Python, which frees it
    del shape
    gc.collect()
    assert alive() is not None  # the definition still points to it
    world = Box2D.b2World(gravity=(0, -10))
    body = world.CreateDynamicBody(position=(0, 0))
    body.CreateFixture(definition)
    del definition
    gc.collect()
    assert alive() is None
    # The fixture has its own copy, which outlives the definition's shape.
    corners = sorted(tuple(round(c, 6) for c in vertex) for vertex in body.fixtures[0].shape.vertices)
    assert corners == [(-1.0, -2.0), (-1.0, 2.0), (1.0, -2.0), (1.0, 2.0)]


def test_a_shape_box2d_owns_is_left_to_box2d():
    assert own_fixture_shapes()
    world = Box2D.b2World(gravity=(0, -10))
    body = world.CreateDynamicBody(position=(0, 0))
    body.CreateFixture(shape=Box2D.b2PolygonShape(box=(1, 1)))
    borrowed = body.fixtures[0].shape  # owned by the fixture
    assert not borrowed.thisown
    Box2D.b2FixtureDef(shape=borrowed)
    assert not borrowed.thisown  # taking it over would free it twice
    world.DestroyBody(body)


def test_the_fix_is_installed_once_and_can_be_turned_off(monkeypatch):
    assert own_fixture_shapes()
    setter = Box2D.b2FixtureDef.shape
    assert own_fixture_shapes()
    assert Box2D.b2FixtureDef.shape is setter
    monkeypatch.setenv(DISABLE_VARIABLE, "0")
    assert not own_fixture_shapes()
