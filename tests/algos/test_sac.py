"""Our SAC: one update equals Stable-Baselines3's for the same parameters, batch and noise; determinism,
checkpoints, seed groups and the command line."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from siac.algos.offpolicy_baselines import sac as sac_module
from siac.algos.offpolicy_baselines.sac import SAC, SACConfig, SACLearner, preset
from siac.core.distributions import tanh_gaussian_sample
from siac.core.offpolicy_agent import learn_together
from tests.anchors.conftest import need_zoo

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

ACTOR_NAMES = {"latent": "latent_pi", "mean": "mu"}
CRITIC_NAMES = {"q1": "qf0", "q2": "qf1"}


def paired(initial_alpha=0.3, epsilon=0.0, cfg=None, learning_rate=3e-4):
    """Our learner and an SB3 SAC with the same parameters (ours copied into it; our target critics perturbed
    first so that the target path is checked). SB3's squash epsilon is set to ``epsilon``. ``cfg`` replaces
    our configuration (its lr, tau, gamma and entropy settings must be the ones SB3 is given)."""
    sb3 = pytest.importorskip("stable_baselines3")
    cfg = cfg or SACConfig(hidden_sizes=HIDDEN, lr=3e-4, tau=0.005, gamma=0.99, target_entropy="neg-dim",
                           initial_alpha=initial_alpha)
    torch.manual_seed(0)
    ours = SACLearner(OBS_DIM, ACT_DIM, cfg, torch.device("cpu"))
    with torch.no_grad():
        for p in ours.state.critic_target.values():
            p.add_(0.01 * torch.randn_like(p))
    model = sb3.SAC("MlpPolicy", BoxEnv(), learning_rate=learning_rate, batch_size=64, tau=cfg.tau, gamma=cfg.gamma,
                    ent_coef=f"auto_{initial_alpha}", target_entropy="auto", learning_starts=0, device="cpu",
                    policy_kwargs=dict(net_arch=list(HIDDEN)), seed=0)
    silent_logger(model)
    copy_into(model.actor, ours.state.actor, ACTOR_NAMES)
    copy_into(model.critic, ours.state.critic, CRITIC_NAMES)
    copy_into(model.critic_target, ours.state.critic_target, CRITIC_NAMES)
    with torch.no_grad():
        model.log_ent_coef.copy_(ours.state.log_alpha.reshape(1))
    model.actor.action_dist.epsilon = epsilon
    return ours, model


def sb3_noise(monkeypatch, noise):
    """SB3 draws eps for pi(s) first, then for pi(s'): hand it our rows in that order."""
    queue = [noise[0].clone(), noise[1].clone()]
    monkeypatch.setattr(torch.distributions.normal, "_standard_normal", lambda shape, dtype, device: queue.pop(0))
    return queue


def recorded(learner):
    """Wrap our gradient functions to keep their outputs."""
    out = {}

    def critic_fn(*args):
        out["critic"] = sac_module.critic_gradients(*args)
        return out["critic"]

    def actor_fn(*args):
        out["actor"] = sac_module.actor_gradients(*args)
        return out["actor"]

    learner.critic_fn, learner.actor_fn = critic_fn, actor_fn
    return out


def test_one_update_equals_stable_baselines3s(monkeypatch):
    ours, model = paired()
    assert model.target_entropy == ours.hp.target_entropy == -ACT_DIM
    optimizers = {"critic": model.critic.optimizer, "actor": model.actor.optimizer,
                  "alpha": model.ent_coef_optimizer}
    grads = {name: GradientRecorder(opt) for name, opt in optimizers.items()}
    ours_out = recorded(ours)
    generator = torch.Generator().manual_seed(5)
    for step in range(3):  # three steps: Adam's moments and bias correction beyond the first step
        batch, noise = make_batch(step), ours.update_noise(64, generator)
        feed_batch(model, batch)
        queue = sb3_noise(monkeypatch, noise)
        alpha_before = ours.alpha
        model.train(gradient_steps=1, batch_size=64)
        assert queue == []
        terms = ours.update(batch, noise)
        logged = model.logger.name_to_value
        # the losses, and the alpha used by both (its value before this update's temperature step)
        assert math.isclose(float(terms.critic), logged["train/critic_loss"], rel_tol=1e-5)
        assert math.isclose(float(terms.actor), logged["train/actor_loss"], rel_tol=1e-5, abs_tol=1e-6)
        assert math.isclose(float(terms.temperature), logged["train/ent_coef_loss"], rel_tol=1e-5, abs_tol=1e-7)
        assert math.isclose(float(terms.alpha), logged["train/ent_coef"], rel_tol=1e-6)
        assert math.isclose(float(terms.alpha), alpha_before, rel_tol=1e-6)
        # the gradients each optimizer stepped with
        assert_same_grads(grads["critic"].grads[step], list(ours_out["critic"][0].values()))
        (actor_grads, alpha_grad), _ = ours_out["actor"]
        assert_same_grads(grads["actor"].grads[step], list(actor_grads.values()))
        assert_same_grads(grads["alpha"].grads[step], [alpha_grad])
        # the parameters after the full step: Adam, the temperature, the targets' Polyak update
        assert_same_params(model.actor, ours.state.actor, ACTOR_NAMES)
        assert_same_params(model.critic, ours.state.critic, CRITIC_NAMES)
        assert_same_params(model.critic_target, ours.state.critic_target, CRITIC_NAMES)
        torch.testing.assert_close(ours.state.log_alpha.reshape(1), model.log_ent_coef.detach(), rtol=1e-5, atol=1e-7)
    assert ours.state.critic_optimizer.step == 3


def test_one_update_at_the_zoo_presets_scheduled_rate_equals_stable_baselines3s(monkeypatch):
    """The zoo-lunarlander preset's lin_7.3e-4 over the zoo's 500,000 samplings, in a run of 150,000: ours set
    by the round hook from env_steps, SB3's by its own _update_learning_rate (in train()) from
    _current_progress_remaining = 1 - num_timesteps / total_timesteps, with the schedule the SB3 adapter
    passes; the same rate in all three optimizers and the same parameters after each update."""
    need_zoo()
    from types import SimpleNamespace

    from siac.algos.offpolicy_baselines.common import BaselineRounds
    from siac.anchors.zoo import sb3_schedule, zoo_hyperparameters

    entry = zoo_hyperparameters("sac", "LunarLanderContinuous-v3")
    zoo = preset("zoo-lunarlander", hidden_sizes=HIDDEN, initial_alpha=0.3)
    assert (zoo.lr, zoo.lr_decay_steps) == (7.3e-4, 500_000)
    total = 150_000
    ours, model = paired(cfg=zoo, learning_rate=sb3_schedule(entry["learning_rate"], entry["n_timesteps"], total))
    hooks = BaselineRounds(ours, zoo)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.ent_coef_optimizer]
    generator = torch.Generator().manual_seed(5)
    for step, env_steps in enumerate((10_001, 10_002, 120_000)):
        run = SimpleNamespace(state=SimpleNamespace(env_steps=env_steps), settings=SimpleNamespace(iterations=1,
                                                                                                   batch_size=64))
        hooks.end_exploration(run)
        model.num_timesteps = env_steps
        model._current_progress_remaining = 1.0 - env_steps / total
        batch, noise = make_batch(step), ours.update_noise(64, generator)
        feed_batch(model, batch)
        sb3_noise(monkeypatch, noise)
        model.train(gradient_steps=1, batch_size=64)  # calls model._update_learning_rate(optimizers) first
        ours.update(batch, noise)
        expected = 7.3e-4 * (1 - env_steps / 500_000)
        assert model.logger.name_to_value["train/learning_rate"] == pytest.approx(expected, rel=1e-12)
        for optimizer in optimizers:
            assert [g["lr"] for g in optimizer.param_groups] == [pytest.approx(expected, rel=1e-12)]
        assert [lr for opt in ours.optimizers() for lr in opt.lrs] == pytest.approx(
            [model.actor.optimizer.param_groups[0]["lr"]] * sum(len(opt.lrs) for opt in ours.optimizers()), rel=1e-12)
        assert_same_params(model.actor, ours.state.actor, ACTOR_NAMES)
        assert_same_params(model.critic, ours.state.critic, CRITIC_NAMES)
        assert_same_params(model.critic_target, ours.state.critic_target, CRITIC_NAMES)
        torch.testing.assert_close(ours.state.log_alpha.reshape(1), model.log_ent_coef.detach(), rtol=1e-5, atol=1e-7)


def test_deliberate_difference_the_squash_correction(monkeypatch):
    """SB3 uses log(1 - tanh(u)^2 + 1e-6); we use the exact, stable 2 (log 2 - u - softplus(-2u)). With its
    default epsilon the log-probabilities differ by sum_i log(1 + 1e-6 / (1 - a_i^2)) and nothing else."""
    _, model = paired(epsilon=1e-6)
    g = torch.Generator().manual_seed(3)
    mean, log_std, noise = torch.randn(256, ACT_DIM, generator=g), torch.randn(256, ACT_DIM, generator=g) * 0.5, \
        torch.randn(256, ACT_DIM, generator=g)
    action, ours = tanh_gaussian_sample(mean, log_std, noise)
    monkeypatch.setattr(torch.distributions.normal, "_standard_normal", lambda shape, dtype, device: noise)
    theirs_action, theirs = model.actor.action_dist.log_prob_from_params(mean, log_std)
    torch.testing.assert_close(theirs_action, action)
    a = action.double()
    explained = torch.log1p(1e-6 / (1 - a.square())).sum(-1)
    far = (a.abs() < 0.99).all(-1)  # near |a| = 1 float32's 1 - a^2 itself is inexact
    torch.testing.assert_close((ours.double() - theirs.double())[far], explained[far], rtol=0.0, atol=2e-5)


def a_rates_equal(a, b) -> bool:
    return [opt.lrs for opt in a.learner.optimizers()] == [opt.lrs for opt in b.learner.optimizers()]


# -- behaviour -----------------------------------------------------------------------------------------------
def small(**overrides):
    values = dict(hidden_sizes=(16, 16), warmup_steps=64, round_steps=25, iterations=10, batch_size=16,
                  buffer_size=2048)
    return preset("sac-b", **{**values, **overrides})


def make(seed, run_dir=None, **overrides):
    return SAC("Pendulum-v1", small(**overrides), seed=seed, eval_every=100, eval_episodes=1, run_dir=run_dir,
               checkpoint_every=50, progress=False)


def test_presets_are_table_iv_and_sb3s_defaults():
    a, b, sb3 = preset("sac-a").validate(), preset("sac-b").validate(), preset("sb3-defaults").validate()
    assert (a.hidden_sizes, a.buffer_size, a.batch_size, a.lr) == ((256, 256, 256), 2**20, 128, 1e-4)
    assert (b.hidden_sizes, b.buffer_size, b.batch_size, b.lr) == ((256, 256), 2**17, 128, 2e-4)
    for cfg in (a, b):
        assert (cfg.warmup_steps, cfg.round_steps, cfg.iterations, cfg.activation) == (1024, 1024, 1024, "relu")
        assert cfg.resolved_target_entropy(4) == pytest.approx(math.log(4))
    assert sb3.resolved_target_entropy(4) == -4.0
    stable_baselines3 = pytest.importorskip("stable_baselines3")
    import inspect

    defaults = {k: v.default for k, v in inspect.signature(stable_baselines3.SAC.__init__).parameters.items()}
    assert (sb3.lr, sb3.buffer_size, sb3.batch_size, sb3.tau, sb3.gamma, sb3.warmup_steps) == (
        defaults["learning_rate"], defaults["buffer_size"], defaults["batch_size"], defaults["tau"],
        defaults["gamma"], defaults["learning_starts"])
    assert (sb3.round_steps, sb3.iterations) == (defaults["train_freq"], defaults["gradient_steps"])


def test_same_seed_same_run():
    runs = []
    for _ in range(2):
        agent = make(3)
        agent.learn(150)
        runs.append(agent)
    a, b = runs
    n = len(a.buffer)
    assert torch.equal(a.buffer.action[:n], b.buffer.action[:n])
    for x, y in zip(a.learner.actor.state_dict().values(), b.learner.actor.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    assert a.learner.alpha == b.learner.alpha


def test_save_load_gives_identical_predict(tmp_path):
    agent = make(2)
    agent.learn(120)
    loaded = SAC.load(agent.save(tmp_path / "agent.pt"), progress=False)
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict(obs), loaded.predict(obs))
    np.testing.assert_array_equal(agent.predict(obs, deterministic=False), loaded.predict(obs, deterministic=False))


@pytest.mark.parametrize("lr_decay_steps", [None, 300])
def test_resume_from_the_run_directory_is_bit_for_bit(tmp_path, lr_decay_steps):
    # Cut at 200 samplings: a round boundary (64 + 4 x 34) and a Pendulum episode boundary, so the resumed
    # run starts the same fresh episode the uninterrupted one does. With a schedule, the resumed run goes on
    # decaying it from env_steps (and past its horizon of 300, to 0).
    full = make(1, tmp_path / "full", round_steps=34, lr_decay_steps=lr_decay_steps)
    full.learn(336)
    make(1, tmp_path / "part", round_steps=34, lr_decay_steps=lr_decay_steps).learn(200)
    resumed = make(1, tmp_path / "part", round_steps=34, lr_decay_steps=lr_decay_steps)
    resumed.learn(336)
    rates = {lr for opt in resumed.learner.optimizers() for lr in opt.lrs}
    assert rates == ({0.0} if lr_decay_steps else {resumed.config.lr})
    assert a_rates_equal(full, resumed)
    a, b = full.learner.state_dict(), resumed.learner.state_dict()
    for part in ("actor", "critic", "critic_target"):
        for name, value in a[part].items():
            assert torch.equal(value, b[part][name]), (part, name)
    assert torch.equal(a["log_alpha"], b["log_alpha"])
    for x, y in zip(a["actor_optimizer"]["exp_avg_sq"], b["actor_optimizer"]["exp_avg_sq"], strict=True):
        assert torch.equal(x, y)
    assert full.run.state.updates == resumed.run.state.updates


def test_a_two_seed_group_equals_each_seed_alone(tmp_path):
    alone = [make(s, tmp_path / f"alone{s}") for s in (0, 1)]
    for agent in alone:
        agent.learn(200)
    group = [make(s, tmp_path / f"group{s}") for s in (0, 1)]
    learn_together(group, 200)
    for a, g in zip(alone, group, strict=True):
        assert a.run.state.updates == g.run.state.updates > 0
        for (name, x), y in zip(a.learner.state_dict()["actor"].items(), g.learner.state_dict()["actor"].values(),
                                strict=True):
            torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=name)
        torch.testing.assert_close(g.learner.state.log_alpha, a.learner.state.log_alpha, rtol=1e-5, atol=1e-6)
        n = len(a.buffer)
        torch.testing.assert_close(g.buffer.action[:n], a.buffer.action[:n], rtol=1e-4, atol=1e-5)
        assert (tmp_path / f"group{g.seed}" / "summary.json").is_file()
    obs = np.zeros(3, dtype=np.float32)
    assert not np.allclose(group[0].predict(obs), group[1].predict(obs))


def test_cli_trains_a_tiny_run(tmp_path):
    from siac.cli import main

    out = tmp_path / "run"
    code = main(["train", "--env", "Pendulum-v1", "--algo", "sac", "--preset", "sb3-defaults", "--total-steps", "160",
                 "--hidden-sizes", "16", "16", "--batch-size", "16", "--warmup-steps", "100", "--eval-every", "160",
                 "--eval-episodes", "1", "--no-progress", "--out", str(out)])
    assert code == 0
    for name in ("config.yaml", "evaluations.csv", "progress.csv", "summary.json"):
        assert (out / name).is_file(), name
    assert "alpha" in (out / "progress.csv").read_text().splitlines()[0]


def test_cli_help_lists_the_hyperparameters(capsys):
    from siac.cli import main

    with pytest.raises(SystemExit):
        main(["train", "--algo", "sac", "--help"])
    text = capsys.readouterr().out
    assert "--target-entropy" in text and "--initial-alpha" in text and "Table IV" in text


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_cuda_update_matches_cpu():
    cpu, gpu = make(0, iterations=4), SAC("Pendulum-v1", small(iterations=4), seed=0, device="cuda", eval_every=100,
                                           eval_episodes=1, progress=False)
    cpu.learn(120)
    gpu.learn(120)
    for x, y in zip(cpu.learner.actor.state_dict().values(), gpu.learner.actor.state_dict().values(), strict=True):
        torch.testing.assert_close(y.cpu(), x, rtol=1e-3, atol=1e-4)


@pytest.mark.slow
def test_sb3_defaults_learn_pendulum():
    agent = SAC("Pendulum-v1", preset("sb3-defaults"), seed=100, eval_every=10_000, eval_episodes=10, progress=False)
    agent.learn(10_000)
    assert agent.evaluate().mean_return > -600


def test_compiled_group_update_matches_eager(tmp_path):
    pytest.importorskip("torch._inductor")
    eager = [make(s, iterations=4) for s in (0, 1)]
    compiled = [make(s, iterations=4, compile_update=True) for s in (0, 1)]
    try:
        learn_together(compiled, 120)
    except Exception as exc:  # no C++ compiler here
        pytest.skip(f"torch.compile unavailable: {type(exc).__name__}")
    learn_together(eager, 120)
    for e, c in zip(eager, compiled, strict=True):
        for x, y in zip(e.learner.state_dict()["actor"].values(), c.learner.state_dict()["actor"].values(),
                        strict=True):
            torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5)
