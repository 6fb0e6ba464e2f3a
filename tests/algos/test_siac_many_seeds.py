"""Several seeds in one vectorised update give each seed exactly the update it would get alone."""

import torch

from siac.algos.siac.learner import SIACLearner, UpdateHyper, stack_states
from siac.algos.siac.networks import IntegratedNetwork
from siac.core.types import Batch

OBS, ACT, N, SEEDS = 5, 2, 16, 3
HP = UpdateHyper(gamma=0.99, tau=0.5, polyak=0.01, target_entropy=0.5)


def learner(seed: int) -> SIACLearner:
    torch.manual_seed(seed)
    return SIACLearner(IntegratedNetwork(OBS, ACT, width=32), lr=1e-3, shared_lr_scale=0.5, initial_alpha=1.0,
                       hp=HP)


def batches(seed: int, steps: int):
    gen = torch.Generator().manual_seed(100 + seed)
    for _ in range(steps):
        yield (Batch(torch.randn(N, OBS, generator=gen), torch.rand(N, ACT, generator=gen) * 2 - 1,
                     torch.randn(N, generator=gen), torch.randn(N, OBS, generator=gen),
                     (torch.rand(N, generator=gen) < 0.1).float()),
               torch.randn(2, N, ACT, generator=gen))


def test_a_seed_in_a_group_matches_the_same_seed_alone():
    steps = 5
    alone = [learner(s) for s in range(SEEDS)]
    for s, agent in enumerate(alone):
        for batch, noise in batches(s, steps):
            agent.update(batch, noise)
    group = [learner(s) for s in range(SEEDS)]
    together = group[0].group(group)
    streams = [list(batches(s, steps)) for s in range(SEEDS)]
    for k in range(steps):
        batch = Batch(*(torch.stack([streams[s][k][0][f] for s in range(SEEDS)]) for f in range(5)))
        together.update(batch, torch.stack([streams[s][k][1] for s in range(SEEDS)]))
    together.close()
    for a, g in zip(alone, group, strict=True):
        for (name, x), y in zip(a.net.state_dict().items(), g.net.state_dict().values(), strict=True):
            torch.testing.assert_close(y, x, rtol=1e-5, atol=1e-6, msg=name)
        torch.testing.assert_close(g.state.loss_average, a.state.loss_average, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(g.state.log_alpha, a.state.log_alpha, rtol=1e-5, atol=1e-6)
    # and the seeds really differ from each other
    weights = [g.net.state_dict()["q1_head.2.weight"] for g in group]
    assert not torch.allclose(weights[0], weights[1])


def test_seeds_with_different_step_counts_are_refused():
    a, b = learner(0), learner(1)
    a.update(*next(batches(0, 1)))
    try:
        stack_states([a.state, b.state])
    except ValueError as exc:
        assert "step counts" in str(exc)
    else:
        raise AssertionError("expected a ValueError")
