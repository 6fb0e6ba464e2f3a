"""A reference implementation of Stochastic Integrated Actor-Critic (SIAC)."""

from siac.algos.siac import DEFAULT_PRESET, PRESETS, SIAC, SIACConfig, preset
from siac.run import RunSpec, train

__all__ = ["SIAC", "SIACConfig", "preset", "PRESETS", "DEFAULT_PRESET", "RunSpec", "train"]
__version__ = "0.1.0"
