"""Mixed on-off policy exploration: the switch, the fit to phi*, routing and accounting, persistence."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from siac import SIAC, preset
from siac.algos.siac.helper import HelperSettings, MixedExplorationHelper, gaussian_kl, helper_switch
from siac.algos.siac.networks import IntegratedNetwork
from siac.core.buffer import ReplayBuffer
from siac.core.envs import make_env, resolve_task
from siac.core.loop import ActionScaler, EnvRunner


def run_switch(rewards, best0):
    """Drive the switch over a scripted sequence of exploration rewards R, as Algorithm 1 lines 18-25."""
    enabled, best, events = False, best0, []
    for r in rewards:
        d = helper_switch(enabled, r, best)
        if d.update_best:
            best = r
        events.append((d.enable, d.fit, best))
        enabled = d.enable
    return events


def test_switch_fits_only_on_the_switch_and_updates_best_only_in_the_else_branch():
    events = run_switch([1.0, 2.0, 1.5, 1.4, 1.9, 2.5, 2.4, 2.6], best0=1.0)
    assert events == [
        (False, False, 1.0),  # R = R*: else-branch, R* <- R
        (False, False, 2.0),  # improvement: R* <- 2.0
        (True, True, 2.0),    # worse: enable and fit (disabled -> enabled)
        (True, False, 2.0),   # still worse: stays on, no refit, R* unchanged
        (True, False, 2.0),
        (False, False, 2.5),  # better than R*: off, R* <- R
        (True, True, 2.5),    # worse again: a new switch, a new fit
        (False, False, 2.6),
    ]


def test_gaussian_kl_hand_values():
    zero = torch.zeros(1, 1)
    assert float(gaussian_kl(zero, zero, zero, zero)) == 0.0
    # KL(N(1, 1) || N(0, 1)) = 0.5 ; KL(N(0, e^2) || N(0, 1)) = (e^2 - 1)/2 - 1
    assert float(gaussian_kl(torch.ones(1, 1), zero, zero, zero)) == pytest.approx(0.5)
    assert float(gaussian_kl(zero, torch.ones(1, 1), zero, zero)) == pytest.approx((np.e**2 - 1) / 2 - 1, rel=1e-6)


def _helper_and_buffer(fit_steps: int):
    task = resolve_task("Pendulum-v1")
    env = make_env(task)
    runner = EnvRunner(env, 0, ActionScaler(env.action_space))
    helper = MixedExplorationHelper(3, 1, runner, HelperSettings(hidden_sizes=(64, 64), fit_steps=fit_steps,
                                                                 value_samples=1),
                                    torch.device("cpu"), init_seed=0)
    buffer = ReplayBuffer(4096, 3, 1)
    rng = np.random.default_rng(0)
    for _ in range(4096):  # Pendulum observations: (cos, sin, angular velocity)
        theta, omega = rng.uniform(-np.pi, np.pi), rng.uniform(-8, 8)
        obs = np.array([np.cos(theta), np.sin(theta), omega], dtype=np.float32)
        buffer.add(obs, np.zeros(1), 0.0, obs, False)
    return helper, buffer


def test_fit_brings_the_helper_within_002_nats_of_phi_star():
    torch.manual_seed(0)
    net = IntegratedNetwork(3, 1, width=64)
    with torch.no_grad():  # a policy whose mean and spread vary with the state, not a near-constant one
        net.mean_head[-1].weight.mul_(8)
        net.log_std_head[-1].weight.mul_(8)
    best = {k: v.clone() for k, v in net.state_dict().items()}
    helper, buffer = _helper_and_buffer(fit_steps=600)
    gen = torch.Generator().manual_seed(0)
    held_out = buffer.sample(1000, torch.Generator().manual_seed(123)).obs
    assert helper.kl_to(net, best, held_out) > 0.02  # an unfitted helper fails the check
    result = helper.fit(net, best, alpha=0.2, buffer=buffer, generator=gen)
    assert helper.kl_to(net, best, held_out) <= 0.02
    assert result["fit_kl"] <= 0.02 and helper.fits == 1


def _tiny_l5(run_dir=None, **overrides):
    cfg = preset("l5", width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16, buffer_size=4096,
                 kappa=1.0, helper_hidden_sizes=(32, 32), helper_fit_steps=20, helper_buffer_size=64,
                 **overrides)
    return SIAC("Pendulum-v1", cfg, seed=0, eval_every=10_000, eval_episodes=1, run_dir=run_dir,
                checkpoint_every=50, progress=False)


def test_routing_and_accounting(monkeypatch):
    agent = _tiny_l5()
    helper = agent.helper
    d_on = helper.on_policy_buffer
    shared_adds = []  # the observation of every transition stored in the shared buffer, in order
    rounds = []  # per enabled round: D_on's size before the round's start emptied it, the helper's steps
    checked_updates = []
    original_add, original_start = agent.buffer.add, helper.start_round
    original_step, original_update = helper.step, helper.update

    def counting_add(*args, **kwargs):
        shared_adds.append(np.array(args[0], copy=True))
        return original_add(*args, **kwargs)

    def recording_start(seed):
        rounds.append({"d_on_before_start": d_on.size, "steps": []})
        original_start(seed)

    def checking_step(generator):
        steps = rounds[-1]["steps"]
        # Line 10: D_on holds nothing from earlier rounds, at the helper's first step and at every later one.
        assert d_on.size == len(steps)
        stored_before = len(shared_adds)
        transition = original_step(generator)
        steps.append((np.array(transition.obs, copy=True), stored_before))
        return transition

    def checking_update(generator, batch_size):
        # Lines 37-38: the helper learns from exactly the transitions it collected in this round, in order.
        steps = rounds[-1]["steps"]
        assert d_on.size == len(steps) > 0
        np.testing.assert_array_equal(d_on.obs[: d_on.size].numpy(), np.stack([obs for obs, _ in steps]))
        checked_updates.append(d_on.size)
        return original_update(generator, batch_size)

    monkeypatch.setattr(agent.buffer, "add", counting_add)
    monkeypatch.setattr(helper, "start_round", recording_start)
    monkeypatch.setattr(helper, "step", checking_step)
    monkeypatch.setattr(helper, "update", checking_update)
    agent.learn(1200)
    assert helper.rounds_enabled == len(rounds) >= 2 and helper.fits >= 1
    # every sampling, SIAC's or the helper's, is counted once and stored once in the shared buffer
    assert agent.env_steps == 1200 == len(shared_adds)
    assert helper.samples == sum(len(r["steps"]) for r in rounds) > 0
    assert agent.env_steps - helper.samples >= 64  # the warm-up is SIAC's alone
    # each helper transition goes into the shared buffer, right after SIAC's transition of the same step
    for r in rounds:
        for obs, stored_before in r["steps"]:
            np.testing.assert_array_equal(shared_adds[stored_before], obs)
    # The checks above had something to check: the helper learned in some round, and some enabled round
    # followed another, so D_on was full of the previous round's transitions until the round's start.
    assert checked_updates
    assert any(r["d_on_before_start"] > 0 for r in rounds)


def test_siac_transitions_never_enter_d_on(monkeypatch):
    agent = _tiny_l5()
    calls = []
    original = agent.helper.on_policy_buffer.add
    monkeypatch.setattr(agent.helper.on_policy_buffer, "add", lambda *a, **k: (calls.append(1), original(*a, **k)))
    agent.learn(800)
    # one D_on insertion per helper sampling (while D_on has room), none for SIAC's own steps
    assert 0 < len(calls) <= agent.helper.samples < agent.env_steps


def test_determinism_and_resume_with_the_helper_enabled(tmp_path):
    a, b = _tiny_l5(), _tiny_l5()
    a.learn(900)
    b.learn(900)
    for (k, x), y in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
        assert torch.equal(x, y), k
    assert a.helper.samples == b.helper.samples
    # save mid-run with the helper on, reload: the switch state, D_on and the helper's networks come back
    run = _tiny_l5(tmp_path / "run", reset_each_round=True)
    run.learn(700)
    path = run.save(tmp_path / "agent.pt", include_buffer=True)
    loaded = SIAC.load(path, progress=False)
    assert loaded.helper.enabled == run.helper.enabled and loaded.helper.samples == run.helper.samples
    assert loaded.helper.on_policy_buffer.size == run.helper.on_policy_buffer.size
    for (k, x), y in zip(run.helper.policy.state_dict().items(), loaded.helper.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(x, y), k
    # A run stopped at a round boundary with the helper on, then resumed, continues exactly as the
    # uninterrupted run (environment reset at round starts).
    import csv

    full = _tiny_l5(tmp_path / "full", reset_each_round=True)
    full.learn(1100)
    rows = list(csv.DictReader((tmp_path / "full" / "progress.csv").open()))
    stop = next(int(r["env_steps"]) for r in rows if r["helper_enabled"] == "1" and int(r["env_steps"]) < 900)
    part = _tiny_l5(tmp_path / "part", reset_each_round=True)
    part.learn(stop)
    assert part.helper.enabled
    resumed = _tiny_l5(tmp_path / "part", reset_each_round=True)
    resumed.learn(1100)
    for (k, x), y in zip(full.net.state_dict().items(), resumed.net.state_dict().values(), strict=True):
        assert torch.equal(x, y), k
    for (k, x), y in zip(full.helper.policy.state_dict().items(), resumed.helper.policy.state_dict().values(),
                         strict=True):
        assert torch.equal(x, y), k
    assert full.helper.samples == resumed.helper.samples
