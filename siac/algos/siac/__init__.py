"""SIAC: Stochastic Integrated Actor-Critic (Zheng, Kurt and Wang, IEEE TNNLS 2022)."""

from siac.core.session import TrainingInterrupted

from .agent import SIAC
from .config import DEFAULT_PRESET, PRESETS, SIACConfig, preset

__all__ = ["SIAC", "SIACConfig", "TrainingInterrupted", "preset", "PRESETS", "DEFAULT_PRESET"]
