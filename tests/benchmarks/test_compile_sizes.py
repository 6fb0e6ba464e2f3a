"""The compiled-update size benchmark's input handling (``benchmarks/compile_sizes.py``): the sizes it reads
and the shapes of the minibatches it builds. Its timings are measurements, not tested."""

from __future__ import annotations

import pytest
import torch

from tests.benchmarks.scripts import load


def _script():
    return load("compile_sizes")


def test_sizes_are_ranges_and_lists():
    parse = _script().parse_sizes
    assert parse("128-131") == [128, 129, 130, 131]
    assert parse("128,146") == [128, 146]
    assert parse("128-129,146") == [128, 129, 146]
    for bad in ("0-3", "131-128", "a"):
        with pytest.raises((SystemExit, ValueError)):
            parse(bad)


def test_minibatches_have_the_seed_dimension_only_when_several_seeds_update_together():
    script = _script()
    generator = torch.Generator().manual_seed(0)
    one, noise_one = script.batch(5, None, generator)
    many, noise_many = script.batch(5, 3, generator)
    assert one.obs.shape == (5, script.OBS) and one.action.shape == (5, script.ACT) and one.reward.shape == (5,)
    assert noise_one.shape == (2, 5, script.ACT)
    assert many.obs.shape == (3, 5, script.OBS) and many.terminated.shape == (3, 5)
    assert noise_many.shape == (3, 2, 5, script.ACT)
    assert one.action.abs().max() <= 1
