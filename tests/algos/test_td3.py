"""Our TD3: updates with and without the delayed actor step equal Stable-Baselines3's for the same
parameters, batch and smoothing noise; determinism, seed groups and the command line."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
import torch

from siac.algos.offpolicy_baselines import td3 as td3_module
from siac.algos.offpolicy_baselines.td3 import TD3, TD3Config, TD3Learner, preset
from siac.core.offpolicy_agent import learn_together

from .sb3_reference import (
    ACT_DIM,
    HIDDEN,
    OBS_DIM,
    BoxEnv,
    GradientRecorder,
    assert_same_grads,
    assert_same_params,
    copy_into,
    feed_batch,
    make_batch,
    silent_logger,
)

ACTOR_NAMES = {"net": "mu"}
CRITIC_NAMES = {"q1": "qf0", "q2": "qf1"}


def paired():
    sb3 = pytest.importorskip("stable_baselines3")
    cfg = TD3Config(hidden_sizes=HIDDEN, lr=1e-3, tau=0.005, gamma=0.99, policy_noise=0.2, noise_clip=0.5,
                    policy_delay=2)
    torch.manual_seed(0)
    ours = TD3Learner(OBS_DIM, ACT_DIM, cfg, torch.device("cpu"))
    with torch.no_grad():  # targets that differ from the online networks, so that the target path is checked
        for p in [*ours.state.critic_target.values(), *ours.state.actor_target.values()]:
            p.add_(0.01 * torch.randn_like(p))
    model = sb3.TD3("MlpPolicy", BoxEnv(), learning_rate=1e-3, batch_size=64, tau=0.005, gamma=0.99,
                    policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5, learning_starts=0, device="cpu",
                    policy_kwargs=dict(net_arch=list(HIDDEN)), seed=0)
    silent_logger(model)
    copy_into(model.actor, ours.state.actor, ACTOR_NAMES)
    copy_into(model.actor_target, ours.state.actor_target, ACTOR_NAMES)
    copy_into(model.critic, ours.state.critic, CRITIC_NAMES)
    copy_into(model.critic_target, ours.state.critic_target, CRITIC_NAMES)
    return ours, model


def sb3_smoothing_noise(monkeypatch, eps):
    """SB3 draws the smoothing noise as ``actions.clone().data.normal_(0, sigma)``: give it sigma * eps."""
    calls = []

    def normal_(self, mean=0.0, std=1.0, *, generator=None):
        calls.append(std)
        with torch.no_grad():
            return self.copy_(mean + std * eps)

    monkeypatch.setattr(torch.Tensor, "normal_", normal_)
    return calls


def recorded(learner):
    out = {}

    def critic_fn(*args):
        out["critic"] = td3_module.critic_gradients(*args)
        return out["critic"]

    def actor_fn(*args):
        out["actor"] = td3_module.actor_gradients(*args)
        return out["actor"]

    learner.critic_fn, learner.actor_fn = critic_fn, actor_fn
    return out


def snapshot(params):
    return {k: v.clone() for k, v in params.items()}


def test_updates_with_and_without_the_delayed_actor_step_equal_stable_baselines3s(monkeypatch):
    ours, model = paired()
    critic_grads, actor_grads = GradientRecorder(model.critic.optimizer), GradientRecorder(model.actor.optimizer)
    ours_out = recorded(ours)
    generator = torch.Generator().manual_seed(5)
    for step in range(1, 5):  # updates 1 and 3 step the critics only; 2 and 4 also the actor and the targets
        batch, eps = make_batch(step), ours.update_noise(64, generator)
        # large enough that the clip at 0.5 binds for some entries
        assert (0.2 * eps).abs().max() > 0.5 or step > 1
        feed_batch(model, batch)
        calls = sb3_smoothing_noise(monkeypatch, eps)
        actor_before, targets_before = snapshot(ours.state.actor), snapshot(ours.state.actor_target)
        model.train(gradient_steps=1, batch_size=64)
        monkeypatch.undo()
        assert calls == [0.2]
        terms = ours.update(batch, eps)
        logged = model.logger.name_to_value
        assert math.isclose(float(terms.critic), logged["train/critic_loss"], rel_tol=1e-5)
        assert_same_grads(critic_grads.grads[step - 1], list(ours_out["critic"][0].values()))
        delayed = step % 2 == 0
        assert float(terms.actor_updated) == float(delayed)
        assert len(actor_grads.grads) == step // 2
        if delayed:
            assert math.isclose(float(terms.actor), logged["train/actor_loss"], rel_tol=1e-5, abs_tol=1e-6)
            assert_same_grads(actor_grads.grads[-1], list(ours_out.pop("actor")[0].values()))
        else:
            assert "actor" not in ours_out
            for name, value in actor_before.items():
                assert torch.equal(ours.state.actor[name], value)
                assert torch.equal(ours.state.actor_target[name], targets_before[name])
        assert_same_params(model.actor, ours.state.actor, ACTOR_NAMES)
        assert_same_params(model.actor_target, ours.state.actor_target, ACTOR_NAMES)
        assert_same_params(model.critic, ours.state.critic, CRITIC_NAMES)
        assert_same_params(model.critic_target, ours.state.critic_target, CRITIC_NAMES)
    assert ours.state.critic_optimizer.step == 4 and ours.state.actor_optimizer.step == 2


def test_smoothing_noise_is_clipped_then_the_action():
    eps = torch.tensor([[-10.0, 0.5, 10.0]])
    action = td3_module.smoothed_target_action(torch.tensor([[0.9, 0.0, -0.9]]), eps, 0.2, 0.5)
    torch.testing.assert_close(action, torch.tensor([[0.4, 0.1, -0.4]]))
    action = td3_module.smoothed_target_action(torch.tensor([[0.9, 0.0, 0.9]]), eps, 0.2, 0.5)
    torch.testing.assert_close(action, torch.tensor([[0.4, 0.1, 1.0]]))


# -- behaviour -----------------------------------------------------------------------------------------------
def small(**overrides):
    values = dict(hidden_sizes=(16, 16), warmup_steps=64, round_steps=25, iterations=11, batch_size=16,
                  buffer_size=2048)
    return preset("td3-b", **{**values, **overrides})


def make(seed, run_dir=None, **overrides):
    return TD3("Pendulum-v1", small(**overrides), seed=seed, eval_every=100, eval_episodes=1, run_dir=run_dir,
               checkpoint_every=50, progress=False)


def test_presets_are_table_iv_and_sb3s_defaults():
    a, b, sb3 = preset("td3-a").validate(), preset("td3-b").validate(), preset("sb3-defaults").validate()
    assert (a.hidden_sizes, a.buffer_size, a.batch_size, a.lr) == ((256, 256, 256), 2**20, 128, 1e-4)
    assert (b.hidden_sizes, b.buffer_size, b.batch_size, b.lr) == ((256, 256), 2**17, 128, 2e-4)
    for cfg in (a, b):
        assert (cfg.warmup_steps, cfg.round_steps, cfg.iterations) == (1024, 1024, 1024)
        assert (cfg.exploration_noise, cfg.policy_noise, cfg.noise_clip, cfg.policy_delay) == (0.1, 0.2, 0.5, 2)
    stable_baselines3 = pytest.importorskip("stable_baselines3")
    defaults = {k: v.default for k, v in inspect.signature(stable_baselines3.TD3.__init__).parameters.items()}
    assert (sb3.lr, sb3.buffer_size, sb3.batch_size, sb3.tau, sb3.gamma, sb3.warmup_steps, sb3.policy_delay,
            sb3.policy_noise, sb3.noise_clip) == (
        defaults["learning_rate"], defaults["buffer_size"], defaults["batch_size"], defaults["tau"],
        defaults["gamma"], defaults["learning_starts"], defaults["policy_delay"], defaults["target_policy_noise"],
        defaults["target_noise_clip"])
    assert (sb3.round_steps, sb3.iterations) == (defaults["train_freq"], defaults["gradient_steps"])
    # SB3's MlpPolicy default for TD3 is [400, 300]; its constructor adds no exploration noise
    assert sb3.hidden_sizes == (400, 300) and defaults["action_noise"] is None


def test_same_seed_same_run():
    a, b = make(3), make(3)
    a.learn(150)
    b.learn(150)
    n = len(a.buffer)
    assert torch.equal(a.buffer.action[:n], b.buffer.action[:n])
    for x, y in zip(a.learner.state_dict()["actor"].values(), b.learner.state_dict()["actor"].values(), strict=True):
        assert torch.equal(x, y)


def test_resume_from_the_run_directory_is_bit_for_bit(tmp_path):
    full = make(1, tmp_path / "full", round_steps=34)
    full.learn(336)
    make(1, tmp_path / "part", round_steps=34).learn(200)
    resumed = make(1, tmp_path / "part", round_steps=34)
    resumed.learn(336)
    a, b = full.learner.state_dict(), resumed.learner.state_dict()
    for part in ("actor", "actor_target", "critic", "critic_target"):
        for name, value in a[part].items():
            assert torch.equal(value, b[part][name]), (part, name)
    assert a["actor_optimizer"]["step"] == b["actor_optimizer"]["step"] > 0
    for x, y in zip(a["critic_optimizer"]["exp_avg"], b["critic_optimizer"]["exp_avg"], strict=True):
        assert torch.equal(x, y)


def test_a_two_seed_group_equals_each_seed_alone(tmp_path):
    # 11 updates a round: the delayed actor step falls on odd and even round positions alike
    alone = [make(s, tmp_path / f"alone{s}") for s in (0, 1)]
    for agent in alone:
        agent.learn(200)
    group = [make(s, tmp_path / f"group{s}") for s in (0, 1)]
    learn_together(group, 200)
    for a, g in zip(alone, group, strict=True):
        assert a.run.state.updates == g.run.state.updates > 0
        assert a.learner.state.actor_optimizer.step == g.learner.state.actor_optimizer.step
        for part in ("actor", "actor_target", "critic_target"):
            for (name, x), y in zip(a.learner.state_dict()[part].items(), g.learner.state_dict()[part].values(),
                                    strict=True):
                torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=f"{part}.{name}")
        n = len(a.buffer)
        torch.testing.assert_close(g.buffer.action[:n], a.buffer.action[:n], rtol=1e-4, atol=1e-5)
    obs = np.zeros(3, dtype=np.float32)
    assert not np.allclose(group[0].predict(obs), group[1].predict(obs))


def test_cli_trains_a_tiny_run(tmp_path):
    from siac.cli import main

    out = tmp_path / "run"
    code = main(["train", "--env", "Pendulum-v1", "--algo", "td3", "--seeds", "0-1", "--total-steps", "150",
                 "--hidden-sizes", "16", "16", "--warmup-steps", "64", "--round-steps", "43", "--iterations", "5",
                 "--eval-every", "150", "--eval-episodes", "1", "--no-progress", "--out", str(out)])
    assert code == 0
    for seed in (0, 1):
        for name in ("config.yaml", "evaluations.csv", "progress.csv", "summary.json"):
            assert (out / f"seed{seed}" / name).is_file(), name
    assert "algo: td3" in (out / "seed0" / "config.yaml").read_text()


def test_cli_help_lists_the_hyperparameters(capsys):
    from siac.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--algo", "td3", "--help"])
    text = capsys.readouterr().out
    assert "--policy-noise" in text and "--policy-delay" in text and "--exploration-noise" in text


def test_compiled_update_matches_eager():
    pytest.importorskip("torch._inductor")
    eager, compiled = make(0, iterations=4), make(0, iterations=4, compile_update=True)
    try:
        compiled.learn(100)
    except Exception as exc:  # no C++ compiler here
        pytest.skip(f"torch.compile unavailable: {type(exc).__name__}")
    eager.learn(100)
    for x, y in zip(eager.learner.state_dict()["actor"].values(), compiled.learner.state_dict()["actor"].values(),
                    strict=True):
        torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_cuda_update_matches_cpu():
    cpu = make(0, iterations=4)
    gpu = TD3("Pendulum-v1", small(iterations=4), seed=0, device="cuda", eval_every=100, eval_episodes=1,
              progress=False)
    cpu.learn(120)
    gpu.learn(120)
    for x, y in zip(cpu.learner.actor.state_dict().values(), gpu.learner.actor.state_dict().values(), strict=True):
        torch.testing.assert_close(y.cpu(), x, rtol=1e-3, atol=1e-4)


@pytest.mark.slow
def test_sb3_defaults_learn_pendulum():
    agent = TD3("Pendulum-v1", preset("sb3-defaults"), seed=100, eval_every=10_000, eval_episodes=10, progress=False)
    agent.learn(10_000)
    assert agent.evaluate().mean_return > -600
