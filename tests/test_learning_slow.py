"""Learning tests (marked slow: ten to twenty minutes per run on one CPU core). Run with scripts/test-slow.sh.

Pendulum-v1 is not one of the paper's tasks. With Table III's target-network rate eta = 5e-4 SIAC does not
learn it within 20,000 samplings (seed 0 ends near -1,000, with or without mixed exploration); with the rate
of the authors' public code, eta = 2^-8, it does. docs/paper-fidelity.md (row A8) and docs/results.md
("Pendulum") hold the measurements. The presets keep the paper's value; these tests pin the rate.
"""

from __future__ import annotations

import pytest

from siac import SIAC, preset

BUDGET = 20_000  # environment samplings, random warm-up and the helper's samples included
AUTHORS_POLYAK = 2**-8  # the target-network rate of the authors' public InterSAC code


def final_return(seed: int, level: str = "l5", **overrides) -> float:
    agent = SIAC("Pendulum-v1", preset(level, **overrides), seed=seed, eval_every=BUDGET, eval_episodes=20,
                 progress=False)
    agent.learn(BUDGET)
    result = agent.evaluate()
    agent.close()
    return result.mean_return


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_full_siac_learns_pendulum_with_the_authors_target_rate(seed):
    assert final_return(seed, polyak=AUTHORS_POLYAK) >= -400.0


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="Table III's eta = 5e-4 is too slow for Pendulum in 20,000 samplings "
                                       "(docs/results.md, 'Pendulum'); strict, so a change that makes it pass shows")
def test_the_paper_preset_as_printed_learns_pendulum():
    assert final_return(0) >= -400.0


@pytest.mark.slow
def test_without_the_actor_term_it_does_not_learn():
    # Control: lambda forced to 0 leaves Z = L, so the policy never improves.
    assert final_return(0, "l5-no-mixed", reliability_override=0.0) < -900.0
