"""The algorithm registry: each algorithm names its config class and how to build and load an agent.

Later algorithms (PPO, A2C, the SB3 baselines) register here and the CLI, the benchmark harness and the
run directory treat them all alike.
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
    make_agent: Callable[..., Any]
    load_agent: Callable[..., Any]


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
    from siac.algos.siac import SIAC, SIACConfig

    register_algorithm(AlgorithmEntry("siac", "Stochastic Integrated Actor-Critic", SIACConfig, SIAC, SIAC.load))


_register_builtin()
