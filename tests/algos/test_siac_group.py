"""Seeds trained together in one process give what each gives alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from siac import SIAC, preset
from siac.algos.siac.agent import learn_together
from siac.algos.siac.learner import StackedPolicy


def make(seed, run_dir=None, **overrides):
    cfg = preset(overrides.pop("preset", "l5-no-mixed"), width=16, warmup_steps=64, round_steps=50, iterations=10,
                 batch_size=16, buffer_size=2048, **overrides)
    return SIAC("Pendulum-v1", cfg, seed=seed, eval_every=150, eval_episodes=1, run_dir=run_dir,
                checkpoint_every=100, progress=False)


def assert_close_agents(a: SIAC, b: SIAC) -> None:
    assert a.env_steps == b.env_steps and a.run.state.updates == b.run.state.updates
    for (name, x), y in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=name)
    n = len(a.buffer)
    torch.testing.assert_close(b.buffer.action[:n], a.buffer.action[:n], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("level", ["l5-no-mixed", "l5"])
def test_a_seed_in_a_group_of_three_matches_it_alone(level, tmp_path):
    extra = {} if level == "l5-no-mixed" else dict(kappa=1.0, helper_hidden_sizes=(16, 16), helper_fit_steps=10,
                                                    helper_buffer_size=64)
    total = 400
    alone = [make(s, tmp_path / f"alone{s}", preset=level, **extra) for s in (0, 1, 2)]
    for agent in alone:
        agent.learn(total)
    group = [make(s, tmp_path / f"group{s}", preset=level, **extra) for s in (0, 1, 2)]
    learn_together(group, total)
    for a, g in zip(alone, group, strict=True):
        assert_close_agents(a, g)
        assert (tmp_path / f"group{g.seed}" / "summary.json").is_file()
    if level == "l5":
        # the seeds' helpers switched at different times, so their updates had different shapes
        assert len({a.helper.samples for a in group}) > 1
        assert [a.helper.samples for a in alone] == [g.helper.samples for g in group]
    obs = np.zeros((1, 3), dtype=np.float32)
    assert not np.allclose(group[0].predict(obs), group[1].predict(obs))


def test_the_stacked_policy_gives_each_seed_its_own_action():
    agents = [make(s) for s in (0, 1, 2)]
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((3, 3)).astype(np.float32)
    noise = torch.randn((3, 1), generator=torch.Generator().manual_seed(1))
    stacked = StackedPolicy(agents[0].net).stack([a.learner for a in agents]).explore(obs, noise)
    assert stacked.shape == (3, 1) and np.all(np.abs(stacked) <= 1)
    for i, agent in enumerate(agents):
        expected_noise = torch.randn((1, 1), generator=torch.Generator().manual_seed(7))
        alone = agent.learner.explore(torch.as_tensor(obs[i : i + 1]), expected_noise).numpy()
        # the same draw through the stacked pass
        row = StackedPolicy(agent.net).stack([agent.learner]).explore(obs[i : i + 1], expected_noise)
        np.testing.assert_allclose(row, alone, rtol=1e-5, atol=1e-6)
        with torch.no_grad():
            mean, log_std = agent.net.policy(torch.as_tensor(obs[i : i + 1]))
            own = torch.tanh(mean + log_std.exp() * noise[i : i + 1]).numpy()
        np.testing.assert_allclose(stacked[i : i + 1], own, rtol=1e-5, atol=1e-6)
    assert not np.allclose(stacked[0], stacked[1])
