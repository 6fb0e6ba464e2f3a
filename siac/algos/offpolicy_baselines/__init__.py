"""SAC (Haarnoja et al. 2018) and TD3 (Fujimoto et al. 2018), the paper's off-policy baselines, on the shared
off-policy loop; their Table IV presets and Stable-Baselines3's defaults."""

from .sac import SAC, SACConfig
from .td3 import TD3, TD3Config

__all__ = ["SAC", "SACConfig", "TD3", "TD3Config"]
