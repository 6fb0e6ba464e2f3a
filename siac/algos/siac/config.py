"""SIAC's hyperparameters (Table III) and the presets of the self-comparison levels (Table II); the fields
SIAC shares with IAC, on the same integrated network, in :class:`IntegratedConfig`.

Every field's docstring becomes its ``--help`` text on the command line.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from siac.core.configs import check_field_types, config_from_dict, config_to_dict, raise_first_failure
from siac.core.errors import ConfigError
from siac.core.memory import MIN_TRANSITION_BYTES, check_fits, check_network_fits
from siac.core.nn import Activation, InitScheme

from .networks import Combine, InternalKind, Layout


@dataclass
class IntegratedConfig:
    """The fields SIAC and IAC share: the integrated network, its replay, rounds and growth, and lambda.
    Defaults are the paper's Table III and the level-5 components."""

    gamma: float = 0.99
    """Discount factor gamma (Table III)."""
    tau: float = 0.5
    """Rate tau of the critic-loss average L-bar behind lambda = exp(-L-bar^2) (Eq. (7); Table III)."""
    lr: float = 1e-4
    """Global learning rate zeta (Table III); non-shared blocks (and SIAC's temperature) use it."""
    shared_lr_scale: float = 0.5
    """Learning rate of the shared blocks as a fraction of zeta (Section IV-A: one half)."""
    buffer_size: int = 2**20
    """Replay capacity M (Table III)."""
    batch_size: int = 128
    """Initial batch size N0 (Table III)."""
    iterations: int = 1000
    """Initial number of updates per round K0 (Table III)."""
    round_steps: int = 1000
    """Exploration steps T per round (Table III)."""
    width: int = 256
    """Network width m (Table III)."""
    internal_layers: int = 2
    """Number of layers L of the internal network (Fig. 3)."""
    polyak: float = 5e-4
    """Target-network rate eta in phi' <- eta*phi + (1-eta)*phi' after every update (Table III)."""
    warmup_steps: int = 1024
    """Uniform-random exploration steps before training (Appendix A)."""
    internal: InternalKind = "densenet"
    """Internal network: 'densenet' (L2 and up) or 'mlp' (level L1)."""
    activation: Activation = "hardswish"
    """Activation of the internal network and the decoders: 'hardswish' (L4 and up) or 'relu'."""
    combine: Combine = "add"
    """How the state and action codes are combined: 'add' (the paper's choice) or 'concat'."""
    layout: Layout = "table-v"
    """Widths: 'table-v' reproduces Table V's counts (encoders to m/2); 'text' reads Section III literally."""
    init: InitScheme = "orthogonal"
    """Initialisation: 'orthogonal' output layers (authors' code), 'normal' (literal N(0,1)), 'default'."""
    batch_growth: bool = True
    """Grow batch size and iterations with the buffer fill, rho = 1 + B/M (Section VI-B; level L5)."""
    reset_each_round: bool = False
    """Reset the environment at the start of every round (literal Algorithm 1 line 8) instead of
    continuing the running episode across rounds."""
    reliability_override: float | None = None
    """Fix lambda to this value instead of exp(-L-bar^2) (for controls such as lambda = 0; the paper adapts
    it). L-bar is still tracked and logged."""
    reward_scale: float = 1.0
    """Multiply rewards by this before storing them (the paper uses 1). The smooth-L1 critic loss, and so
    lambda, depends on the reward scale: lower it if lambda stays near 0."""
    compile_update: bool = False
    """Compile the update's loss and gradient computation with torch.compile (on CUDA as a CUDA graph).
    Same update to float32 rounding; the first rounds pay the compilation time. Seeds trained together
    (SIAC's --seeds) also compile their stacked acting pass. See docs/performance.md."""

    def check(self, specific: Callable[[], list[tuple[bool, str]]]) -> None:
        """Raise :class:`ConfigError` for the first nonsensical value: a field not of its type, then a shared
        field out of range, then one of the algorithm's ``specific`` checks (built only once the types are
        known to be right), then a replay buffer or network too large for the machine's memory."""
        check_field_types(self)
        raise_first_failure(self._shared_checks() + specific())
        check_fits("buffer_size", self.buffer_size, MIN_TRANSITION_BYTES)
        # The internal network alone has at least internal_layers weight matrices of (m/2) x (m/2).
        check_network_fits(f"width {self.width} with internal_layers {self.internal_layers}",
                           [self.width // 2] * (self.internal_layers + 1))

    def _shared_checks(self) -> list[tuple[bool, str]]:
        return [
            (0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma}"),
            (0.0 < self.tau < 1.0, f"tau must be in (0, 1), got {self.tau}"),
            (self.lr > 0.0, f"lr must be positive, got {self.lr}"),
            (0.0 <= self.shared_lr_scale, f"shared_lr_scale must be >= 0, got {self.shared_lr_scale}"),
            (self.width > 1, f"width (m) must be > 1, got {self.width}"),
            (self.internal_layers >= 1, f"internal_layers must be >= 1, got {self.internal_layers}"),
            (self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}"),
            (self.iterations >= 0, f"iterations must be >= 0, got {self.iterations}"),
            (self.round_steps >= 1, f"round_steps must be >= 1, got {self.round_steps}"),
            (0.0 < self.polyak <= 1.0, f"polyak (eta) must be in (0, 1], got {self.polyak}"),
            (self.warmup_steps >= 1, f"warmup_steps must be >= 1, got {self.warmup_steps}"),
            (self.reliability_override is None or 0.0 <= self.reliability_override <= 1.0,
             f"reliability_override must be in [0, 1], got {self.reliability_override}"),
            (self.reward_scale > 0.0, f"reward_scale must be positive, got {self.reward_scale}"),
            (self.buffer_size >= 2 * self.batch_size,
             f"buffer_size ({self.buffer_size}) must be at least the largest batch "
             f"({2 * self.batch_size} = 2 x batch_size, reached when the buffer is full)"),
        ]

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, values: dict):
        return config_from_dict(cls, values, cls.__name__.removesuffix("Config"))


@dataclass
class SIACConfig(IntegratedConfig):
    """Hyperparameters of SIAC. Defaults are the paper's Table III and the level-5 components."""

    kappa: float = 5e-3
    """Rate kappa of the exploration-reward average R (Algorithm 1, line 18; Table III)."""
    target_entropy: Literal["log-dim", "neg-dim"] | float = "log-dim"
    """Entropy target of the automatic temperature: 'log-dim' is +log(dim a) (the paper's SAC setting and
    the authors' code), 'neg-dim' is SAC's usual -dim(a), or a number."""
    initial_alpha: Literal["neg-e-log-dim"] | float = 1.0
    """Initial entropy temperature alpha: a number, or 'neg-e-log-dim' for exp(-e * ln dim a) = (dim a)^-e,
    the authors' code's value (0.152 for a 2-D action, 0.023 for 4-D)."""
    mixed_exploration: bool = True
    """Mixed on-off policy exploration with a PPO helper (Section V; levels L3 and up)."""
    helper_buffer_size: int = 2**14
    """Capacity M_on of the helper's on-policy buffer D_on (Table III)."""
    helper_hidden_sizes: tuple[int, ...] = (512, 512, 256)
    """Widths of the helper's policy and value MLPs (Table IV's PPO (a))."""
    helper_lr: float = 2e-4
    """The helper's PPO learning rate (Table IV's PPO (a))."""
    helper_epochs: int = 10
    """PPO epochs over D_on per round (minibatches of SIAC's current N)."""
    helper_fit_steps: int = 2000
    """Adam steps of the fit to phi* when the helper is switched on."""
    helper_fit_batch_size: int = 256
    """States from the shared buffer per fit step."""
    helper_fit_lr: float = 1e-3
    """Learning rate of the fit to phi*."""
    actor_q_source: Literal["online-detached", "target"] = "online-detached"
    """Critic used inside J: the online critic path with its parameters frozen, or the target network."""
    log_std_min: float = -20.0
    """Lower clamp of the policy's log standard deviation."""
    log_std_max: float = 2.0
    """Upper clamp of the policy's log standard deviation."""
    critic_loss_sum: bool = False
    """Step on the sum g(y - Q1) + g(y - Q2) of the twin critics' losses (twice L, the authors' code) instead
    of their average L; L-bar and lambda are computed from the average L either way. The actor's term
    lambda J keeps its weight, so the critic's share of the shared blocks' gradient doubles."""
    actor_skip: Literal["never", "ttur"] = "never"
    """Leave the actor term lambda J out of some updates: 'never' (the paper), or 'ttur', the authors' code's
    rule: update c (c = 1, 2, ...) of a round's update phase includes it only if a / c < 1 / (2 - lambda),
    a being the number of earlier updates of the phase that included it (about a fraction 1 / (2 - lambda)
    of the updates: all at lambda = 1, half at lambda = 0)."""
    temperature_loss_scale: Literal["one", "lambda"] = "one"
    """Weight of the temperature loss: 'one' (SAC's loss, as the paper), or 'lambda' (multiplied by the
    update's lambda, as the authors' code)."""
    lambda_warn_threshold: float = 0.01
    """Warn when the critic reliability lambda stays below this value ..."""
    lambda_warn_rounds: int = 20
    """... for this many consecutive rounds."""
    precision: Literal["fp32", "bf16"] = "fp32"
    """Precision of the update's matrix products: fp32, or bf16 autocast (output layers stay fp32). bf16
    is faster where the CPU or GPU has bf16 units, and changes the update slightly (docs/performance.md)."""

    def validate(self) -> SIACConfig:
        """Raise :class:`ConfigError` with one clear sentence for the first nonsensical value."""
        self.check(self._checks)
        check_fits("helper_buffer_size", self.helper_buffer_size, MIN_TRANSITION_BYTES)
        check_network_fits("helper_hidden_sizes", self.helper_hidden_sizes)
        return self

    def _checks(self) -> list[tuple[bool, str]]:
        return [
            (0.0 < self.kappa <= 1.0, f"kappa must be in (0, 1], got {self.kappa}"),
            (self.initial_alpha == "neg-e-log-dim" or self.initial_alpha > 0.0,
             f"initial_alpha must be positive or 'neg-e-log-dim', got {self.initial_alpha!r}"),
            (self.log_std_min < self.log_std_max, "log_std_min must be below log_std_max"),
            (self.lambda_warn_threshold >= 0.0,
             f"lambda_warn_threshold must be >= 0, got {self.lambda_warn_threshold}"),
            (self.lambda_warn_rounds >= 1, f"lambda_warn_rounds must be >= 1, got {self.lambda_warn_rounds}"),
            (self.helper_buffer_size >= self.round_steps,
             f"helper_buffer_size ({self.helper_buffer_size}) must hold one round ({self.round_steps} steps)"),
            (len(self.helper_hidden_sizes) >= 1 and all(h >= 1 for h in self.helper_hidden_sizes),
             f"helper_hidden_sizes must be positive widths, got {self.helper_hidden_sizes}"),
            (self.helper_lr > 0 and self.helper_fit_lr > 0, "helper learning rates must be positive"),
            (self.helper_epochs >= 1 and self.helper_fit_steps >= 1 and self.helper_fit_batch_size >= 1,
             "helper_epochs, helper_fit_steps and helper_fit_batch_size must be >= 1"),
        ]

    def resolved_target_entropy(self, act_dim: int) -> float:
        if self.target_entropy == "log-dim":
            return math.log(act_dim)
        if self.target_entropy == "neg-dim":
            return -float(act_dim)
        return float(self.target_entropy)

    def resolved_initial_alpha(self, act_dim: int) -> float:
        if self.initial_alpha == "neg-e-log-dim":
            return math.exp(-math.e * math.log(act_dim))
        return float(self.initial_alpha)


#: Table II's L5: DenseNet, hard-swish, batch and iteration growth, mixed exploration.
_L5_LEVELS = dict(internal="densenet", activation="hardswish", batch_growth=True, mixed_exploration=True)

#: Where the ``authors`` preset's values come from. ER = github.com/AI4Finance-Foundation/ElegantRL; the
#: InterSAC version is ER commit 006ed90cde298fe21d1c79265e86d61ff8156242 (2021-03-17), whose
#: elegantrl/agent.py (``AgentBase.__init__``, ``AgentInterSAC``) and elegantrl/run.py (``Arguments``) are
#: cited by line. docs/usage.md and docs/paper-fidelity.md list what that code does and is not adopted.
_AUTHORS = dict(
    # l5's levels (the authors' code has no on-policy helper; the preset keeps the paper's, so that it
    # differs from l5 only in the settings).
    **_L5_LEVELS,
    polyak=2**-8,  # ER 006ed90 elegantrl/agent.py:44 AgentBase.__init__, soft_update_tau = 2 ** -8 (used at :751)
    tau=0.005,  # ER 006ed90 elegantrl/agent.py:725 obj_c = 0.995 obj_c + 0.005 (sum of twin losses) / 2
    critic_loss_sum=True,  # ER 006ed90 elegantrl/agent.py:723 obj_critic = criterion(q1) + criterion(q2)
    actor_skip="ttur",  # ER 006ed90 elegantrl/agent.py:736 if update_a / update_c < 1 / (2 - reliable_lambda)
    temperature_loss_scale="lambda",  # ER 006ed90 elegantrl/agent.py:731 obj_alpha = (... * reliable_lambda)
    initial_alpha="neg-e-log-dim",  # ER 006ed90 elegantrl/agent.py:672 alpha_log = -log(action_dim) * e
    target_entropy="log-dim",  # ER 006ed90 elegantrl/agent.py:671 target_entropy = log(action_dim)
    actor_q_source="target",  # ER 006ed90 elegantrl/agent.py:739 q from self.act_target.get_q1_q2
    shared_lr_scale=0.9,  # ER 006ed90 elegantrl/agent.py:680,682 enc_s and net at learning_rate * 0.9
    batch_size=2**8,  # ER 006ed90 elegantrl/run.py:32 Arguments.batch_size = 2 ** 8
    round_steps=2**10,  # ER 006ed90 elegantrl/run.py:34 Arguments.target_step = 2 ** 10
    iterations=2**10,  # ER 006ed90 elegantrl/agent.py:711 train_steps = target_step * k * repeat_times (2 ** 0)
    buffer_size=2**17,  # ER 006ed90 elegantrl/run.py:35 Arguments.max_memo = 2 ** 17
    # ER b4889adc3d149a45b15dfdb58e3c239d9f1622f0 (2020-10-27) AgentRun.py:901, run_continuous_action's
    # LunarLanderContinuous-v2 block: reward_scale = 2 ** -1 (BipedalWalker-v3 there: 2 ** 0).
    reward_scale=2**-1,
)

#: What the pixel tasks change in a preset so that it fits a 24 GiB machine: replay capacity M = 2^17 (about
#: 5.2 GiB of frames, each stored once; the growth schedule rho = 1 + B/M then reaches 2 after 2^17 samplings
#: instead of 2^20) and D_on = 1024 (it is emptied every round, so only one round of T = 1000 steps is ever
#: in it; Table III's 2^14 images would take 3.7 GiB). docs/paper-fidelity.md, rows X1-X2.
PIXEL_OVERRIDES = dict(buffer_size=2**17, helper_buffer_size=2**10)

#: The candidate chosen by the development-seed screen (docs/sample-efficiency.md): L5's levels with three
#: of SAC's usual settings, SAC's entropy target -dim(a), a faster target network (eta = 0.01) and
#: rl-baselines3-zoo's LunarLanderContinuous learning rate (zeta = 7.3e-4, the shared blocks at half of it as
#: in L5). It is a candidate, not the paper: l5 keeps Table III.
_SAC_LIKE = dict(**_L5_LEVELS, target_entropy="neg-dim", polyak=0.01, lr=7.3e-4)

#: The second candidate of the screen: l5-sac-like without its entropy target, so the paper's +ln dim(a)
#: stays and only the two rates change (eta = 0.01, zeta = 7.3e-4).
_FASTER_RATES = dict(**_L5_LEVELS, polyak=0.01, lr=7.3e-4)

#: Table II, cumulative: L1 MLP internal network + adaptive objective; L2 DenseNet; L3 + mixed exploration;
#: L4 + hard-swish; L5 + batch/iteration growth. ``l5-no-mixed`` is L5 without mixed exploration.
#: ``authors`` is L5 with the settings of the authors' public InterSAC code (see ``_AUTHORS``);
#: ``l5-sac-like`` is L5 with SAC-like settings (see ``_SAC_LIKE``), ``l5-faster-rates`` L5 with its two rates
#: (see ``_FASTER_RATES``).
PRESETS: dict[str, dict] = {
    "l1": dict(internal="mlp", activation="relu", batch_growth=False, mixed_exploration=False),
    "l2": dict(internal="densenet", activation="relu", batch_growth=False, mixed_exploration=False),
    "l3": dict(internal="densenet", activation="relu", batch_growth=False, mixed_exploration=True),
    "l4": dict(internal="densenet", activation="hardswish", batch_growth=False, mixed_exploration=True),
    "l5": _L5_LEVELS,
    "l5-no-mixed": {**_L5_LEVELS, "mixed_exploration": False},
    "authors": _AUTHORS,
    "l5-sac-like": _SAC_LIKE,
    "l5-faster-rates": _FASTER_RATES,
    "l5-pixels": dict(**_L5_LEVELS, **PIXEL_OVERRIDES),
}
DEFAULT_PRESET = "l5"
PRESET_DESCRIPTIONS = {
    "l1": "integrated network with a 2-layer MLP internal network + adaptive objective (ReLU)",
    "l2": "L1 with the DenseNet-like internal network",
    "l3": "L2 + mixed on-off policy exploration with the PPO helper",
    "l4": "L3 + hard-swish",
    "l5": "L4 + batch-size and iteration growth: the full paper algorithm (default)",
    "l5-no-mixed": "everything of L5 except mixed exploration",
    "authors": "L5 with the settings of the authors' public InterSAC code (ElegantRL), not the paper's Table III",
    "l5-sac-like": "L5 with target entropy -dim(a), eta = 0.01 and zeta = 7.3e-4 (a candidate, not the paper)",
    "l5-faster-rates": "L5 with eta = 0.01 and zeta = 7.3e-4, the paper's entropy target (a candidate, not the paper)",
    "l5-pixels": "L5 for the pixel tasks: replay M = 2^17 and D_on = 1024, so that it fits 24 GiB",
}


def preset(name: str, **overrides) -> SIACConfig:
    """The configuration of a named preset, with field overrides applied (not validated)."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; choose one of: {', '.join(PRESETS)}")
    values = {**PRESETS[name], **overrides}
    return SIACConfig(**values)
