"""PPO and A2C: algorithms of their own (the paper's baselines, Table IV) and the parts of SIAC's helper."""

from .agent import PPO
from .config import PRESETS, PPOConfig, preset

__all__ = ["PPO", "PPOConfig", "PRESETS", "preset"]
