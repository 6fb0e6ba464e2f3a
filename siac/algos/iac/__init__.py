"""IAC: the deterministic Integrated Actor-Critic (the SIAC paper's reference [13]) on SIAC's network."""

from .agent import IAC, learn_together
from .config import DEFAULT_PRESET, PRESETS, IACConfig, preset

__all__ = ["IAC", "IACConfig", "learn_together", "preset", "PRESETS", "DEFAULT_PRESET"]
