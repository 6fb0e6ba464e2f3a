"""Learning tests (marked slow: about ten minutes per run on one CPU core). Run with scripts/test-slow.sh."""

from __future__ import annotations

import pytest

from siac import SIAC, preset

BUDGET = 20_000  # environment samplings, random warm-up included


def final_return(seed: int, **overrides) -> float:
    agent = SIAC("Pendulum-v1", preset("l5-no-mixed", **overrides), seed=seed, eval_every=BUDGET,
                 eval_episodes=20, progress=False)
    agent.learn(BUDGET)
    result = agent.evaluate()
    agent.close()
    return result.mean_return


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_paper_preset_learns_pendulum(seed):
    # Known to fail for seed 0 with the paper's eta = 5e-4 (mean return -957 at 20,000 samplings); with
    # eta = 5e-3 a development seed reaches -400 by 8,024. See docs/results.md, "Pendulum".
    assert final_return(seed) >= -400.0


@pytest.mark.slow
def test_without_the_actor_term_it_does_not_learn():
    # Control: lambda forced to 0 leaves Z = L, so the policy never improves.
    assert final_return(0, reliability_override=0.0) < -900.0
