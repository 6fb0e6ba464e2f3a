"""The algorithm registry: each algorithm names its config class, its presets and its agent class.

The CLI, and later the benchmark harness, treat every registered algorithm alike.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from siac.core.errors import UserError


@dataclass(frozen=True)
class AlgorithmEntry:
    name: str
    description: str
    config_class: type
    presets: dict[str, str]  # preset name -> one-line description
    default_preset: str
    make_config: Callable[[str], Any]  # preset name -> config (unvalidated)
    agent_class: type  # SIAC-like: agent(env, config, *, seed, ...); .load(path, env=None, ...)
    #: Trains several agents of this algorithm in one process, their updates batched: learn(agents, n).
    #: None: the seeds of ``--seeds`` train one after another in the process.
    learn_together: Callable[[list, int], None] | None = None


def train_together(entry: AlgorithmEntry, agents: list, total_steps: int) -> None:
    """Train ``agents`` (seeds of one algorithm and configuration) to ``total_steps`` samplings each."""
    if entry.learn_together is not None:
        entry.learn_together(agents, total_steps)
        return
    for agent in agents:
        agent.learn(total_steps)


ALGORITHMS: dict[str, AlgorithmEntry] = {}


def register_algorithm(entry: AlgorithmEntry) -> AlgorithmEntry:
    if entry.name in ALGORITHMS:
        raise ValueError(f"algorithm {entry.name!r} is already registered")
    ALGORITHMS[entry.name] = entry
    return entry


def get_algorithm(name: str) -> AlgorithmEntry:
    if name not in ALGORITHMS:
        raise UserError(f"unknown algorithm {name!r}; available: {', '.join(sorted(ALGORITHMS))}")
    return ALGORITHMS[name]


def _register_builtin() -> None:
    from siac.algos import ppo as ppo_pkg
    from siac.algos.offpolicy_baselines import sac, td3
    from siac.algos.siac import SIAC, SIACConfig
    from siac.algos.siac import config as siac_config
    from siac.core.offpolicy_agent import learn_together

    register_algorithm(AlgorithmEntry(
        "siac", "Stochastic Integrated Actor-Critic", SIACConfig, siac_config.PRESET_DESCRIPTIONS,
        siac_config.DEFAULT_PRESET, siac_config.preset, SIAC, learn_together))
    from siac.algos import iac

    register_algorithm(AlgorithmEntry(
        "iac", "Integrated Actor-Critic (deterministic, on SIAC's network)", iac.IACConfig,
        iac.config.PRESET_DESCRIPTIONS, iac.DEFAULT_PRESET, iac.preset, iac.IAC, learn_together))
    for name, label in (("ppo", "Proximal Policy Optimization"), ("a2c", "Advantage Actor-Critic")):
        presets = {k: f"Table IV variant ({k[-1]})" for k in ppo_pkg.PRESETS if k.startswith(name)}
        register_algorithm(AlgorithmEntry(
            name, label, ppo_pkg.PPOConfig, presets, f"{name}-b", ppo_pkg.preset, ppo_pkg.PPO))
    from siac.algos import ipg

    register_algorithm(AlgorithmEntry(
        "ipg", "Interpolated Policy Gradient (Gu et al. 2017)", ipg.IPGConfig, ipg.config.PRESET_DESCRIPTIONS,
        ipg.DEFAULT_PRESET, ipg.preset, ipg.IPG))
    for module, label in ((sac, "Soft Actor-Critic (Haarnoja et al. 2018)"),
                          (td3, "Twin Delayed DDPG (Fujimoto et al. 2018)")):
        agent = module.SAC if module is sac else module.TD3
        register_algorithm(AlgorithmEntry(
            agent.algo, label, agent.config_class, module.PRESET_DESCRIPTIONS, module.DEFAULT_PRESET, module.preset,
            agent, learn_together))
    # Stable-Baselines3's algorithms: importing these imports none of the optional packages
    from siac.anchors.config import ANCHORS
    from siac.anchors.sb3 import SB3Agent

    for anchor in ANCHORS.values():
        register_algorithm(AlgorithmEntry(
            anchor.name, f"{anchor.description}, trained under this project's protocol", anchor.config_class,
            anchor.presets, "zoo", anchor.make_config, SB3Agent))


_register_builtin()
