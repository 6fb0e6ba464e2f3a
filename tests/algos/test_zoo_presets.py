"""The zoo presets of our SAC and TD3: their values are the zoo loader's for the entry, mapped key by key;
a key without a counterpart is an error; the learning-rate schedule, set before each round's updates and
shared by a seed group; a missing rl_zoo3 gives one clear line while the other presets keep working."""

from __future__ import annotations

import importlib.util
from types import SimpleNamespace

import pytest
import torch
import yaml

from siac.algos.offpolicy_baselines import sac, td3
from siac.algos.offpolicy_baselines.common import BaselineRounds, stack_states
from siac.algos.offpolicy_baselines.zoo_presets import ZOO_PRESETS, map_zoo_entry
from siac.anchors import zoo
from siac.anchors.extras import MissingExtraError
from siac.anchors.zoo import ZooError
from siac.core.offpolicy_agent import learn_together
from tests.anchors.conftest import need_zoo

MODULES = {"sac": sac, "td3": td3}
CASES = [(algo, name, spec.env_id) for algo, presets in ZOO_PRESETS.items() for name, spec in presets.items()]
#: The zoo keys each check below reads; every key of an entry must be one of them (or gSDE's, replaced).
CHECKED = {"n_timesteps", "policy", "learning_rate", "buffer_size", "batch_size", "gamma", "tau", "train_freq",
           "gradient_steps", "learning_starts", "policy_kwargs", "ent_coef", "noise_type", "noise_std"}


def rate_of(learner) -> float:
    """The one learning rate of every parameter of every optimizer of ``learner``."""
    rates = {lr for opt in learner.optimizers() for lr in opt.lrs}
    assert len(rates) == 1, rates
    return rates.pop()


def test_the_presets_are_the_four_asked_for():
    assert sorted(CASES) == [("sac", "zoo-bipedalwalker-gaussian", "BipedalWalker-v3"),
                             ("sac", "zoo-lunarlander", "LunarLanderContinuous-v3"),
                             ("td3", "zoo-bipedalwalker", "BipedalWalker-v3"),
                             ("td3", "zoo-lunarlander", "LunarLanderContinuous-v3")]
    for algo, name, _ in CASES:
        assert name in MODULES[algo].PRESET_DESCRIPTIONS


@pytest.mark.parametrize("algo,name,env_id", CASES)
def test_each_presets_values_are_the_loaders_for_its_entry(algo, name, env_id):
    need_zoo()
    module = MODULES[algo]
    entry = zoo.zoo_hyperparameters(algo, env_id)
    cfg = module.preset(name).validate()
    defaults = module.preset("sb3-defaults")  # SB3's value of a key the entry leaves out
    kwargs = dict(entry.get("policy_kwargs", {}))
    gsde = {"use_sde", "sde_sample_freq"} if name.endswith("-gaussian") else set()
    assert set(entry) <= CHECKED | gsde, sorted(set(entry) - CHECKED - gsde)
    assert entry.get("policy", "MlpPolicy") == "MlpPolicy"
    rate = entry["learning_rate"]
    if isinstance(rate, str):
        assert rate.startswith("lin_")
        assert (cfg.lr, cfg.lr_decay_steps) == (float(rate[4:]), entry["n_timesteps"])
    else:
        assert (cfg.lr, cfg.lr_decay_steps) == (rate, None)
    assert cfg.buffer_size == int(float(entry["buffer_size"]))
    assert cfg.batch_size == entry.get("batch_size", defaults.batch_size)
    assert cfg.gamma == entry.get("gamma", defaults.gamma)
    assert cfg.tau == entry.get("tau", defaults.tau)
    assert (cfg.round_steps, cfg.iterations) == (entry["train_freq"], entry["gradient_steps"])
    assert cfg.warmup_steps == entry["learning_starts"]
    assert cfg.hidden_sizes == tuple(kwargs.pop("net_arch"))
    assert cfg.activation == "relu"  # SB3's default activation_fn for SAC and TD3
    if gsde:
        assert entry["use_sde"] is True and set(kwargs) == {"log_std_init", "use_expln"}
        assert "without its gSDE settings (use_sde, policy_kwargs.log_std_init, policy_kwargs.use_expln)" in \
            cfg.zoo_source
    else:
        assert kwargs == {} and not entry.get("use_sde", False)
    if algo == "sac":
        assert entry["ent_coef"] == "auto"
        assert (cfg.target_entropy, cfg.initial_alpha) == ("neg-dim", 1.0)  # SB3's 'auto': -dim(a), from 1
        assert cfg.resolved_target_entropy(2) == -2.0
    else:
        assert entry["noise_type"] == "normal" and cfg.exploration_noise == entry["noise_std"]
        assert (cfg.policy_delay, cfg.policy_noise, cfg.noise_clip) == (2, 0.2, 0.5)  # SB3's TD3 defaults
    assert cfg.zoo_source.startswith(f"rl_zoo3 {zoo.zoo_version()} hyperparams/{algo}.yml {env_id}")


def test_the_lunarlander_values_spelled_out():
    need_zoo()
    s = sac.preset("zoo-lunarlander")
    assert (s.lr, s.lr_decay_steps, s.buffer_size, s.batch_size, s.gamma, s.tau, s.round_steps, s.iterations,
            s.warmup_steps, s.hidden_sizes) == (7.3e-4, 500_000, 1_000_000, 256, 0.99, 0.01, 1, 1, 10_000, (400, 300))
    t = td3.preset("zoo-lunarlander")
    assert (t.lr, t.lr_decay_steps, t.buffer_size, t.gamma, t.exploration_noise, t.warmup_steps) == (
        1e-3, None, 200_000, 0.98, 0.1, 10_000)


def test_the_preset_overrides_replace_the_zoos_values():
    need_zoo()
    cfg = sac.preset("zoo-lunarlander", hidden_sizes=(16, 16), lr_decay_steps=None)
    assert (cfg.hidden_sizes, cfg.lr_decay_steps, cfg.tau) == ((16, 16), None, 0.01)


BASE = sac.PRESETS["sb3-defaults"]


@pytest.mark.parametrize("algo,entry,named", [
    ("sac", {"frame_stack": 4}, "frame_stack"),
    ("sac", {"policy_kwargs": {"net_arch": [64], "log_std_init": -3}}, "policy_kwargs.log_std_init"),
    ("sac", {"use_sde": True}, "use_sde"),
    ("sac", {"ent_coef": 0.1}, "ent_coef 0.1"),
    ("sac", {"n_envs": 4}, "n_envs"),
    ("sac", {"normalize": {"norm_obs": True}}, "normalize"),
    ("sac", {"train_freq": [1, "episode"]}, "train_freq"),
    ("sac", {"policy_kwargs": {"net_arch": {"pi": [64], "qf": [400, 300]}}}, "policy_kwargs.net_arch"),
    ("td3", {"noise_type": "ornstein-uhlenbeck", "noise_std": 0.5}, "noise_type 'ornstein-uhlenbeck'"),
    ("td3", {"ent_coef": "auto"}, "ent_coef"),
])
def test_a_zoo_key_without_a_counterpart_is_an_error_naming_it(algo, entry, named):
    with pytest.raises(ZooError, match=f"hyperparams/x.yml E: zoo setting\\(s\\) {named}.* our {algo.upper()}"):
        map_zoo_entry(algo, {"n_timesteps": 1000, **entry}, BASE, where="hyperparams/x.yml E")


def test_mapping_edge_cases():
    values = map_zoo_entry("sac", {"ent_coef": "auto_0.1", "train_freq": [8, "step"], "gradient_steps": -1,
                                   "learning_rate": "lin_1e-3", "n_timesteps": 2e4, "target_entropy": -1.5,
                                   "policy_kwargs": {"net_arch": {"pi": [8], "qf": [8]}, "activation_fn": "nn.Tanh"},
                                   "use_sde": False, "buffer_size": "1e5"}, BASE, where="w")
    assert values == dict(initial_alpha=0.1, target_entropy=-1.5, round_steps=8, iterations=8, lr=1e-3,
                          lr_decay_steps=20_000, hidden_sizes=(8,), activation="tanh", buffer_size=100_000)
    assert map_zoo_entry("td3", {}, td3.PRESETS["sb3-defaults"], where="w") == {"exploration_noise": 0.0}
    with pytest.raises(ZooError, match="needs the number of samplings"):
        map_zoo_entry("sac", {"learning_rate": "lin_1e-3"}, BASE, where="w")


# -- the schedule ---------------------------------------------------------------------------------------------
def test_the_schedule_by_hand():
    cfg = sac.SACConfig(lr=7.3e-4, lr_decay_steps=500_000)
    for env_steps, expected in ((0, 7.3e-4), (10_001, 7.3e-4 * 489_999 / 500_000), (250_000, 3.65e-4),
                                (400_000, 1.46e-4), (500_000, 0.0), (600_000, 0.0)):
        assert cfg.learning_rate_at(env_steps) == pytest.approx(expected, rel=1e-12, abs=0.0), env_steps
    assert sac.SACConfig(lr=3e-4).learning_rate_at(10**9) == 3e-4
    with pytest.raises(Exception, match="lr_decay_steps must be >= 1"):
        sac.SACConfig(lr_decay_steps=0).validate()


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_the_rate_is_set_for_every_optimizer_at_the_end_of_exploration(algo):
    module = MODULES[algo]
    cfg = module.preset(f"{algo}-b", hidden_sizes=(8,), lr=1e-3, lr_decay_steps=1000)
    learner = (module.SACLearner if algo == "sac" else module.TD3Learner)(3, 1, cfg, torch.device("cpu"))
    hooks = BaselineRounds(learner, cfg)
    run = SimpleNamespace(state=SimpleNamespace(env_steps=250), settings=SimpleNamespace(iterations=7, batch_size=5))
    assert hooks.end_exploration(run) == (7, 5)
    assert rate_of(learner) == hooks.learning_rate() == pytest.approx(7.5e-4)
    assert len(learner.optimizers()) == 2  # actor (with SAC's log alpha) and critics
    if algo == "sac":
        assert len(learner.state.actor_optimizer.lrs) == len(learner.state.actor) + 1  # log alpha's rate too


def small(lr_decay_steps):
    return sac.preset("sac-b", hidden_sizes=(16, 16), warmup_steps=64, round_steps=25, iterations=10, batch_size=16,
                      buffer_size=2048, lr=1e-3, lr_decay_steps=lr_decay_steps, log_every=1)  # a row per round


def make(seed, run_dir, lr_decay_steps=150):
    return sac.SAC("Pendulum-v1", small(lr_decay_steps), seed=seed, eval_every=100, eval_episodes=1,
                   run_dir=run_dir, checkpoint_every=50, progress=False)


def test_a_two_seed_group_shares_the_rate_and_equals_each_seed_alone(tmp_path):
    # Rounds end their exploration at 89, 114, 139, 140 (the first budget), 165 (past the horizon: rate 0).
    alone = [make(s, tmp_path / f"alone{s}") for s in (0, 1)]
    for agent in alone:
        agent.learn(140)
        agent.learn(165)
    group = [make(s, tmp_path / f"group{s}") for s in (0, 1)]
    learn_together(group, 140)
    for agent in group:  # the last round ended its exploration at 140
        assert rate_of(agent.learner) == pytest.approx(1e-3 * 10 / 150)
    learn_together(group, 165)
    for a, g in zip(alone, group, strict=True):
        assert rate_of(g.learner) == rate_of(a.learner) == 0.0
        for (name, x), y in zip(a.learner.state_dict()["actor"].items(), g.learner.state_dict()["actor"].values(),
                                strict=True):
            torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=name)
        rows = (tmp_path / f"group{g.seed}" / "progress.csv").read_text().splitlines()
        column = rows[0].split(",").index("learning_rate")
        logged = [float(r.split(",")[column]) for r in rows[1:]]
        assert logged == pytest.approx([1e-3 * (1 - e / 150) for e in (89, 114, 139, 140)] + [0.0])


def test_members_with_different_rates_cannot_share_an_update(tmp_path):
    a, b = make(0, None), make(1, None)
    b.learner.state.critic_optimizer.lrs[0] = 5e-4
    with pytest.raises(ValueError, match="different learning rates"):
        stack_states([a.learner.state, b.learner.state])


# -- without rl_zoo3 ------------------------------------------------------------------------------------------
@pytest.fixture
def no_zoo(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rl_zoo3" else real(name, *a))


def test_without_rl_zoo3_a_zoo_preset_names_the_extra(no_zoo, capsys):
    for algo, name, _ in CASES:
        with pytest.raises(MissingExtraError) as caught:
            MODULES[algo].preset(name)
        message = str(caught.value)
        assert "\n" not in message and "rl_zoo3" in message and "pip install -e .[anchors]" in message
    assert sac.preset("sac-b").validate().lr == 2e-4 and td3.preset("sb3-defaults").validate().lr == 1e-3
    from siac.cli import main

    assert main(["train", "--algo", "sac", "--preset", "zoo-lunarlander", "--env", "Pendulum-v1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install -e .[anchors]" in err


def test_config_yaml_records_where_the_values_came_from(tmp_path):
    need_zoo()
    from siac.cli import main

    out = tmp_path / "run"
    code = main(["train", "--env", "Pendulum-v1", "--algo", "sac", "--preset", "zoo-lunarlander",
                 "--total-steps", "110", "--hidden-sizes", "16", "16", "--batch-size", "16", "--warmup-steps", "100",
                 "--buffer-size", "1000", "--eval-every", "110", "--eval-episodes", "1", "--no-progress",
                 "--out", str(out)])
    assert code == 0
    recorded = yaml.safe_load((out / "config.yaml").read_text())["sac"]
    assert recorded["zoo_source"] == f"rl_zoo3 {zoo.zoo_version()} hyperparams/sac.yml LunarLanderContinuous-v3"
    assert (recorded["lr"], recorded["lr_decay_steps"], recorded["tau"]) == (7.3e-4, 500_000, 0.01)
