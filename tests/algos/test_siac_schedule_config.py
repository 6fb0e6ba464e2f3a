import math
from pathlib import Path

import pytest

from siac.algos.siac.config import PRESETS, SIACConfig, preset
from siac.algos.siac.schedule import growth_schedule
from siac.core.errors import ConfigError


def test_growth_schedule_hand_values():
    m = 2**20
    assert growth_schedule(0, m, 1000, 128) == (1.0, 1000, 128)
    assert growth_schedule(m // 2, m, 1000, 128) == (1.5, 1500, 192)
    assert growth_schedule(m, m, 1000, 128) == (2.0, 2000, 256)
    rho, k, n = growth_schedule(300_000, m, 1000, 128)
    assert rho == pytest.approx(1 + 300_000 / m) and k == 1286 and n == 164
    assert growth_schedule(m, m, 1000, 128, enabled=False) == (1.0, 1000, 128)
    with pytest.raises(ValueError):
        growth_schedule(m + 1, m, 1000, 128)


def test_paper_preset_holds_table_iii():
    cfg = preset("l5-no-mixed")
    assert (cfg.gamma, cfg.tau, cfg.lr, cfg.buffer_size, cfg.batch_size, cfg.iterations, cfg.round_steps,
            cfg.width, cfg.polyak, cfg.kappa) == (0.99, 0.5, 1e-4, 2**20, 128, 1000, 1000, 256, 5e-4, 5e-3)
    assert cfg.shared_lr_scale == 0.5 and cfg.warmup_steps == 1024
    assert cfg.resolved_target_entropy(4) == pytest.approx(math.log(4))
    assert SIACConfig(target_entropy="neg-dim").resolved_target_entropy(4) == -4.0
    assert SIACConfig(target_entropy=0.5).resolved_target_entropy(4) == 0.5


def test_levels_are_cumulative():
    assert PRESETS["l1"]["internal"] == "mlp" and PRESETS["l2"]["internal"] == "densenet"
    assert PRESETS["l3"]["mixed_exploration"] and not PRESETS["l2"]["mixed_exploration"]
    assert PRESETS["l4"]["activation"] == "hardswish" and PRESETS["l3"]["activation"] == "relu"
    assert PRESETS["l5"]["batch_growth"] and not PRESETS["l4"]["batch_growth"]
    assert {k: v for k, v in PRESETS["l5-no-mixed"].items() if k != "mixed_exploration"} == {
        k: v for k, v in PRESETS["l5"].items() if k != "mixed_exploration"}


@pytest.mark.parametrize("name, changes, screen_arm", [
    ("l5-sac-like", dict(target_entropy="neg-dim", polyak=0.01, lr=7.3e-4),
     'sac-like) echo "--target-entropy neg-dim --polyak 0.01 --lr 0.00073"'),
    ("l5-faster-rates", dict(polyak=0.01, lr=7.3e-4), 'eta-0.01-lr-7.3e-4) echo "--polyak 0.01 --lr 0.00073"'),
])
def test_each_candidate_is_l5_plus_the_settings_of_its_screen_arm_and_nothing_else(name, changes, screen_arm):
    """A candidate preset must be what its screen arm ran (l5 with the arm's options), or the confirmation
    would confirm something else."""
    candidate = preset(name).validate()
    paper = preset("l5").validate()
    changed = {k for k in vars(paper) if getattr(candidate, k) != getattr(paper, k)}
    assert changed == set(changes)
    assert {k: getattr(candidate, k) for k in changes} == changes
    screen = Path(__file__).resolve().parents[2] / "benchmarks" / "sample_efficiency.sh"
    assert screen_arm in screen.read_text()


@pytest.mark.parametrize("name", ["l1", "l2", "l3", "l4", "l5", "l5-no-mixed"])
def test_every_level_is_valid_and_l5_is_the_default(name):
    assert preset(name).validate()
    assert SIACConfig().mixed_exploration and SIACConfig().batch_growth and SIACConfig().activation == "hardswish"
    assert SIACConfig().helper_buffer_size == 2**14  # M_on, Table III


@pytest.mark.parametrize("overrides, message", [
    (dict(width=0), "width"), (dict(tau=1.0), "tau"), (dict(tau=0.0), "tau"), (dict(lr=-1.0), "lr"),
    (dict(buffer_size=100, batch_size=128), "buffer_size"), (dict(gamma=1.5), "gamma"),
    (dict(polyak=0.0), "polyak"), (dict(reward_scale=0.0), "reward_scale"),
])
def test_nonsense_hyperparameters_are_refused(overrides, message):
    with pytest.raises(ConfigError, match=message):
        SIACConfig(**overrides).validate()


def test_unknown_preset_and_unknown_fields():
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("l9")
    with pytest.raises(ConfigError, match="unknown SIAC config fields"):
        SIACConfig.from_dict({"bogus": 1})
