"""SIAC: Stochastic Integrated Actor-Critic (Zheng, Kurt and Wang, IEEE TNNLS 2022)."""

from .agent import SIAC, TrainingInterrupted
from .config import DEFAULT_PRESET, PRESETS, SIACConfig, preset

__all__ = ["SIAC", "SIACConfig", "TrainingInterrupted", "preset", "PRESETS", "DEFAULT_PRESET"]
