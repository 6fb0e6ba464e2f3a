"""The zoo loader against the installed rl_zoo3's own YAML text, the literal parser and the schedules."""

from __future__ import annotations

import re

import pytest

from siac.anchors.zoo import (
    LinearSchedule,
    SB3Schedule,
    ZooError,
    parse_literal,
    sb3_schedule,
    zoo_file,
    zoo_hyperparameters,
    zoo_schedule,
)

from .conftest import need_zoo


def yml_block(algo: str, env_id: str) -> dict[str, str]:
    """The ``key: value`` lines of one entry of the zoo's file, as text (read without a YAML parser)."""
    lines = zoo_file(algo).read_text().splitlines()
    start = lines.index(f"{env_id}:")
    block = {}
    for line in lines[start + 1:]:
        if not line.startswith("  "):
            break
        match = re.match(r"\s+(\w+):\s*(.*?)\s*(#.*)?$", line)
        if match:
            block[match.group(1)] = match.group(2)
    return block


def as_text_value(text: str):
    """A YAML scalar of the zoo's file as the loader should give it."""
    text = text.removeprefix("!!float ").strip("'\"")
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return {"True": True, "true": True, "False": False, "false": False}.get(text, text)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_lunarlander_values_equal_the_yml_text(algo):
    need_zoo()
    block = yml_block(algo, "LunarLanderContinuous-v3")
    loaded = zoo_hyperparameters(algo, "LunarLanderContinuous-v3")
    assert set(loaded) == set(block)
    for key, text in block.items():
        if key == "policy_kwargs":
            assert text == '"dict(net_arch=[400, 300])"'
            assert loaded[key] == {"net_arch": [400, 300]}
        elif key == "n_timesteps":
            assert loaded[key] == int(float(as_text_value(text)))
        else:
            assert loaded[key] == as_text_value(text), key


def test_lunarlander_sac_and_td3_values():
    need_zoo()
    sac = zoo_hyperparameters("sac", "LunarLanderContinuous-v3")
    assert sac["learning_rate"] == "lin_7.3e-4" and sac["n_timesteps"] == 500_000
    assert (sac["batch_size"], sac["buffer_size"], sac["tau"], sac["learning_starts"]) == (256, 1_000_000, 0.01, 10_000)
    td3 = zoo_hyperparameters("td3", "LunarLanderContinuous-v3")
    assert (td3["noise_type"], td3["noise_std"], td3["learning_rate"], td3["n_timesteps"]) == ("normal", 0.1, 1e-3,
                                                                                              300_000)


def test_an_unknown_task_is_an_error_naming_the_file():
    need_zoo()
    with pytest.raises(ZooError, match=r"no sac hyperparameters for 'NoSuchTask-v0' \(hyperparams/sac.yml\)"):
        zoo_hyperparameters("sac", "NoSuchTask-v0")
    with pytest.raises(ZooError, match="no zoo hyperparameters for algorithm 'ddpgx'"):
        zoo_hyperparameters("ddpgx", "LunarLanderContinuous-v3")


def test_literal_parser_reads_the_zoo_forms_and_evaluates_nothing():
    assert parse_literal("dict(log_std_init=-3, net_arch=[400, 300], use_expln=True)") == {
        "log_std_init": -3, "net_arch": [400, 300], "use_expln": True}
    assert parse_literal("dict(net_arch=dict(pi=[256], qf=[1024]), activation_fn=nn.ReLU)") == {
        "net_arch": {"pi": [256], "qf": [1024]}, "activation_fn": "nn.ReLU"}
    assert parse_literal("{'norm_obs': True, 'norm_reward': False}") == {"norm_obs": True, "norm_reward": False}
    for text in ("__import__('os').system('true')", "dict(a=1 + 2)", "print(1)", "lambda: 0", "dict(**x)"):
        with pytest.raises(ZooError, match="not a literal expression"):
            parse_literal(text)


def test_linear_schedule_decays_over_the_zoos_horizon_not_the_run():
    schedule = zoo_schedule("lin_7.3e-4", 500_000)
    assert schedule == LinearSchedule(7.3e-4, 500_000)
    assert schedule.at(0) == 7.3e-4 and schedule.at(250_000) == pytest.approx(3.65e-4) and schedule.at(600_000) == 0
    assert zoo_schedule(1e-3, None) == 1e-3 and zoo_schedule("0.0003", None) == 3e-4
    # A run of 150,000 samplings: SB3's progress remaining p means (1 - p) * 150,000 samplings.
    sb3 = sb3_schedule("lin_7.3e-4", 500_000, 150_000)
    assert isinstance(sb3, SB3Schedule)
    assert sb3(1.0) == 7.3e-4
    assert sb3(0.0) == pytest.approx(7.3e-4 * (1 - 150_000 / 500_000))
    assert sb3(0.5) == pytest.approx(7.3e-4 * (1 - 75_000 / 500_000))
    assert sb3_schedule(2e-4, None, 10) == 2e-4
    with pytest.raises(ZooError):
        zoo_schedule("lin_7e-4", None)
    with pytest.raises(ZooError):
        zoo_schedule("cos_1e-3", 1000)
