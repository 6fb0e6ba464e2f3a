"""IAC's hyperparameters and presets.

IAC (the SIAC paper's reference [13]) is the deterministic predecessor of SIAC on the same integrated
network. The presets take SIAC's Table III widths and rates, with the differences of the SIAC paper's
Section I, item 3: a regularisation term holds the actor near its target network instead of a halved
learning rate for the shared blocks (so the shared blocks learn at zeta), and there is no mixed
exploration. TD3's noise settings (Fujimoto et al. 2018) for exploration and target policy smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass

from siac.algos.siac.config import IntegratedConfig
from siac.core.errors import ConfigError


@dataclass
class IACConfig(IntegratedConfig):
    """Hyperparameters of IAC. Defaults: SIAC's Table III and L5 network, shared blocks at zeta, TD3's noise."""

    shared_lr_scale: float = 1.0
    """Learning rate of the shared blocks as a fraction of zeta: 1, IAC regularises instead (Section I, item 3)."""
    exploration_noise: float = 0.1
    """Standard deviation of the Gaussian noise added to mu(s) when exploring (TD3: 0.1)."""
    policy_noise: float = 0.2
    """Standard deviation of the target policy smoothing noise (TD3: 0.2)."""
    noise_clip: float = 0.5
    """The smoothing noise is clipped to [-noise_clip, noise_clip] (TD3: 0.5)."""
    policy_delay: int = 1
    """J and Reg enter Z every this many updates (the others step on L alone); 1: every update."""

    def validate(self) -> IACConfig:
        """Raise :class:`ConfigError` with one clear sentence for the first nonsensical value."""
        self.check(lambda: [
            (self.exploration_noise >= 0.0, f"exploration_noise must be >= 0, got {self.exploration_noise}"),
            (self.policy_noise >= 0.0, f"policy_noise must be >= 0, got {self.policy_noise}"),
            (self.noise_clip >= 0.0, f"noise_clip must be >= 0, got {self.noise_clip}"),
            (self.policy_delay >= 1, f"policy_delay must be >= 1, got {self.policy_delay}"),
        ])
        return self


PRESETS: dict[str, dict] = {
    "iac": dict(),
    "iac-td3-delay": dict(policy_delay=2),
    "iac-pixels": dict(buffer_size=2**17),
}
DEFAULT_PRESET = "iac"
PRESET_DESCRIPTIONS = {
    "iac": "SIAC's L5 network and Table III, shared blocks at zeta, no mixed exploration, Reg (default)",
    "iac-td3-delay": "iac with J and Reg in every second update only (TD3's policy delay d = 2)",
    "iac-pixels": "iac for the pixel tasks: replay M = 2^17, so that it fits 24 GiB",
}


def preset(name: str, **overrides) -> IACConfig:
    """The configuration of a named preset, with field overrides applied (not validated)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
    return IACConfig(**{**PRESETS[name], **overrides})
