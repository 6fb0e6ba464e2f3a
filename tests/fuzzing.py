"""What every option of ``siac train`` (each algorithm's hyperparameters and the run settings) accepts, stated
independently of the code that checks it, and hypothesis strategies that draw valid and invalid values of
each: the oracle of the property-based tests (tests/test_fuzz_inputs.py) and of scripts/fuzz_cli.py.

A drawn case is an algorithm, a preset and a few options, each valid or invalid, as a command line and as
Python values. The case is valid when every drawn value is valid and the algorithm's constraints between
fields (:data:`CONSTRAINTS`, on the preset's values with the drawn ones in place) hold.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from hypothesis import strategies as st

from siac.algos.registry import ALGORITHMS

#: An absurd capacity or width: more than any machine's memory (checked before anything is allocated).
HUGE = 10**13


@dataclass(frozen=True)
class Domain:
    """The valid and invalid values of one option (Python values; :func:`tokens` spells them)."""

    valid: st.SearchStrategy
    invalid: st.SearchStrategy
    flag: bool = False  # a plain flag: --x / --no-x


def _finite(lo: float, hi: float) -> st.SearchStrategy:
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


NON_NUMBERS = st.sampled_from(["abc", "", "1e", "--", "0x"])
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


def real(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
         optional: bool = False) -> Domain:
    """A finite number in [lo, hi] (open where said); valid draws stay within +-1e6."""
    low, high = (-1e6 if lo is None else lo), (1e6 if hi is None else hi)
    valid = _finite(low, high).filter(lambda v: not (lo_open and v == lo) and not (hi_open and v == hi))
    outside = []
    if lo is not None:
        outside.append(_finite(lo - 1e3, lo).filter(lambda v: v < lo or lo_open))
    if hi is not None:
        outside.append(_finite(hi, hi + 1e3).filter(lambda v: v > hi or hi_open))
    return Domain(st.none() | valid if optional else valid, st.one_of(NON_FINITE, NON_NUMBERS, *outside))


def integer(lo: int, hi: int, *, optional: bool = False, memory: bool = False, also: tuple[int, ...] = ()) -> Domain:
    """An integer >= lo (valid draws up to ``hi``, and ``also``); with ``memory`` an absurd count is invalid."""
    valid = st.integers(lo, hi) | st.sampled_from(also) if also else st.integers(lo, hi)
    invalid = [st.integers(lo - 10**6, lo - 1).filter(lambda v: v not in also), NON_NUMBERS,
               st.sampled_from(["1.5", "2e3", "nan"])]
    if memory:
        invalid.append(st.integers(HUGE, 10 * HUGE))
    return Domain(st.none() | valid if optional else valid, st.one_of(*invalid))


def choice(*options: str, optional: bool = False) -> Domain:
    valid = st.sampled_from(options)
    invalid = st.text("abcdefghij-_", min_size=1, max_size=8).filter(lambda v: v not in options and v != "None")
    return Domain(st.none() | valid if optional else valid, invalid)


def flag(optional: bool = False) -> Domain:
    """A boolean (spelled --x / --no-x; an optional one takes True, False or None); invalid: a word."""
    if optional:
        return Domain(st.sampled_from([True, False, None]), st.sampled_from(["yes", "maybe"]))
    return Domain(st.sampled_from([True, False]), st.sampled_from([1, "yes"]), flag=True)


def widths(*, optional: bool = False) -> Domain:
    valid = st.lists(st.integers(1, 256), min_size=1, max_size=3).map(tuple)
    invalid = st.one_of(st.just(()), st.lists(st.integers(-5, 0), min_size=1, max_size=2).map(tuple),
                        st.just((HUGE, HUGE)), st.just(("a",)))
    return Domain(st.none() | valid if optional else valid, invalid)


def texts(valid: list[str], invalid: list[str]) -> Domain:
    """An optional string option of the SB3 anchors (a number, a schedule, an expression)."""
    return Domain(st.none() | st.sampled_from(valid), st.sampled_from(invalid))


def either(first: Domain, second: Domain) -> Domain:
    """A value of one of two domains (a Literal or a number); invalid: invalid in both."""
    return Domain(first.valid | second.valid, st.sampled_from(["auto-x", "log"]) | NON_FINITE)


UNIT = real(0, 1)
POSITIVE = real(0, lo_open=True)
NON_NEGATIVE = real(0)
COUNT = integer(1, 4096)
LR = real(0, lo_open=True)  # a positive rate; Adam takes any

# -- each algorithm's fields -------------------------------------------------------------------------------
_SIAC_NETWORK = dict(
    gamma=UNIT, tau=real(0, 1, lo_open=True, hi_open=True), lr=LR, shared_lr_scale=NON_NEGATIVE,
    buffer_size=integer(1, 2**20, memory=True), batch_size=integer(1, 1024), iterations=integer(0, 4096),
    round_steps=integer(1, 4096), width=integer(2, 512, memory=True), internal_layers=integer(1, 4),
    polyak=real(0, 1, lo_open=True), warmup_steps=COUNT, internal=choice("densenet", "mlp"),
    activation=choice("hardswish", "relu"), combine=choice("add", "concat"), layout=choice("table-v", "text"),
    init=choice("orthogonal", "normal", "default"), batch_growth=flag(), reset_each_round=flag(),
    reliability_override=real(0, 1, optional=True), reward_scale=POSITIVE, compile_update=flag(),
)
SIAC_FIELDS = dict(
    _SIAC_NETWORK, kappa=real(0, 1, lo_open=True),
    target_entropy=either(choice("log-dim", "neg-dim"), real(-100, 100)),
    initial_alpha=either(choice("neg-e-log-dim"), POSITIVE),
    mixed_exploration=flag(), helper_buffer_size=integer(1, 2**16, memory=True), helper_hidden_sizes=widths(),
    helper_lr=LR, helper_epochs=integer(1, 50), helper_fit_steps=COUNT, helper_fit_batch_size=COUNT,
    helper_fit_lr=LR, actor_q_source=choice("online-detached", "target"), log_std_min=real(-30, 5),
    log_std_max=real(-30, 5), critic_loss_sum=flag(), actor_skip=choice("never", "ttur"),
    temperature_loss_scale=choice("one", "lambda"), lambda_warn_threshold=NON_NEGATIVE,
    lambda_warn_rounds=integer(1, 1000), precision=choice("fp32", "bf16"),
)
IAC_FIELDS = dict(
    _SIAC_NETWORK, exploration_noise=NON_NEGATIVE, policy_noise=NON_NEGATIVE, noise_clip=NON_NEGATIVE,
    policy_delay=integer(1, 10),
)
PPO_FIELDS = dict(
    hidden_sizes=widths(), activation=choice("relu", "tanh"), lr=LR, rollout_steps=integer(2, 8192, memory=True),
    batch_size=integer(1, 8192), epochs=integer(1, 50), gamma=UNIT, gae_lambda=UNIT, clip_range=POSITIVE,
    ent_coef=NON_NEGATIVE, vf_coef=NON_NEGATIVE, max_grad_norm=POSITIVE, normalize_advantage=flag(),
    policy=choice("gaussian", "tanh-gaussian"), log_std=choice("parameter", "state"), log_std_init=real(-20, 2),
    algorithm=choice("ppo", "a2c"),
)
IPG_FIELDS = dict(
    hidden_sizes=widths(), activation=choice("relu", "tanh"), lr=LR, rollout_steps=integer(2, 8192, memory=True),
    batch_size=integer(1, 8192), buffer_size=integer(1, 2**20, memory=True), warmup_steps=integer(0, 4096),
    nu=UNIT, control_variate=flag(), signal_normalization=choice("none", "center", "standardize"),
    critic_iterations=integer(0, 4096, optional=True), polyak=real(0, 1, lo_open=True), epochs=integer(1, 50),
    gamma=UNIT, gae_lambda=UNIT, clip_range=POSITIVE, ent_coef=NON_NEGATIVE, vf_coef=NON_NEGATIVE,
    max_grad_norm=POSITIVE, log_std_init=real(-20, 2),
)
_BASELINE = dict(
    hidden_sizes=widths(), activation=choice("relu", "tanh"), lr=LR, lr_decay_steps=integer(1, 10**6, optional=True),
    buffer_size=integer(1, 2**20, memory=True), batch_size=integer(1, 1024), gamma=UNIT,
    tau=real(0, 1, lo_open=True), warmup_steps=COUNT, round_steps=COUNT, iterations=integer(0, 4096),
    reward_scale=POSITIVE, reset_each_round=flag(), log_every=COUNT, compile_update=flag(),
)
SAC_FIELDS = dict(_BASELINE, target_entropy=either(choice("log-dim", "neg-dim"), real(-100, 100)),
                  initial_alpha=POSITIVE, log_std_min=real(-30, 5), log_std_max=real(-30, 5))
TD3_FIELDS = dict(_BASELINE, exploration_noise=NON_NEGATIVE, policy_noise=NON_NEGATIVE, noise_clip=NON_NEGATIVE,
                  policy_delay=integer(1, 10))

_SCHEDULE = texts(["3e-4", "1", "lin_7.3e-4", "lin_1"], ["0", "-1e-3", "lin_", "lin_0", "abc", "nan", "lin_inf",
                                                          "3_000"])
_SB3_COMMON = dict(
    n_envs=integer(1, 8, optional=True), normalize=flag(optional=True), learning_rate=_SCHEDULE,
    schedule_timesteps=integer(1, 10**6, optional=True), gamma=real(0, 1, optional=True),
    net_arch=widths(optional=True), activation=choice("relu", "tanh", optional=True),
    policy_kwargs=texts(["dict(log_std_init=-2)", "{}", "dict(net_arch=[64, 64])"],
                        ["dict(", "[1, 2]", "__import__('os')", "3"]),
    use_sde=flag(optional=True), sde_sample_freq=integer(-1, 64, optional=True),
)
_SB3_OFF = dict(
    _SB3_COMMON, buffer_size=integer(1, 2**20, optional=True, memory=True),
    learning_starts=integer(0, 10**4, optional=True), batch_size=integer(1, 1024, optional=True),
    train_freq=integer(1, 64, optional=True), gradient_steps=integer(1, 64, optional=True, also=(-1,)),
    noise_type=choice("normal", "ornstein-uhlenbeck", "none", optional=True), noise_std=real(0, optional=True),
)
_SB3_ENTROPY = dict(
    ent_coef=texts(["auto", "auto_0.1", "0.01", "0"], ["auto_0", "auto_", "x", "-1", "nan", "auto_-1"]),
    target_entropy=texts(["auto", "log-dim", "-2.5", "3"], ["x", "nan", "inf", "1_0"]),
)
_TAU = dict(tau=real(0, 1, lo_open=True, optional=True))
_SB3_ON = dict(
    _SB3_COMMON, n_steps=integer(1, 4096, optional=True), gae_lambda=real(0, 1, optional=True),
    ent_coef=real(0, optional=True), vf_coef=real(0, optional=True),
    max_grad_norm=real(0, lo_open=True, optional=True), normalize_advantage=flag(optional=True),
)
SB3_FIELDS = {
    "sb3-sac": dict(_SB3_OFF, **_TAU, **_SB3_ENTROPY, target_update_interval=integer(1, 10, optional=True)),
    "sb3-td3": dict(_SB3_OFF, **_TAU, policy_delay=integer(1, 10, optional=True),
                    target_policy_noise=real(0, optional=True), target_noise_clip=real(0, optional=True)),
    "sb3-tqc": dict(_SB3_OFF, **_TAU, **_SB3_ENTROPY, top_quantiles_to_drop_per_net=integer(0, 5, optional=True),
                    n_quantiles=integer(1, 50, optional=True), n_critics=integer(1, 5, optional=True)),
    "sb3-crossq": dict(_SB3_OFF, **_SB3_ENTROPY, policy_delay=integer(1, 10, optional=True)),
    "sb3-ppo": dict(_SB3_ON, batch_size=integer(1, 1024, optional=True), n_epochs=integer(1, 20, optional=True),
                    clip_range=_SCHEDULE, target_kl=real(0, lo_open=True, optional=True)),
    "sb3-a2c": dict(_SB3_ON, use_rms_prop=flag(optional=True), rms_prop_eps=real(0, lo_open=True, optional=True)),
}
FIELDS: dict[str, dict[str, Domain]] = {
    "siac": SIAC_FIELDS, "iac": IAC_FIELDS, "ppo": PPO_FIELDS, "a2c": PPO_FIELDS, "sac": SAC_FIELDS,
    "td3": TD3_FIELDS, "ipg": IPG_FIELDS, **SB3_FIELDS,
}


def _log_std(c: Any) -> bool:
    return c.log_std_min < c.log_std_max


#: Constraints between fields, on the final configuration (the preset's values with the drawn ones in place).
CONSTRAINTS: dict[str, list[Callable[[Any], bool]]] = {
    "siac": [lambda c: c.buffer_size >= 2 * c.batch_size, lambda c: c.helper_buffer_size >= c.round_steps, _log_std],
    "iac": [lambda c: c.buffer_size >= 2 * c.batch_size],
    "ppo": [lambda c: c.batch_size <= c.rollout_steps],
    "a2c": [lambda c: c.batch_size <= c.rollout_steps],
    "ipg": [lambda c: c.batch_size <= c.rollout_steps],
    "sac": [lambda c: c.buffer_size >= c.batch_size, _log_std],
    "td3": [lambda c: c.buffer_size >= c.batch_size],
}

#: What ``siac train`` adds to a configuration's own constraints: PPO's and A2C's shared config must name the
#: algorithm of --algo.
RUN_CONSTRAINTS: dict[str, list[Callable[[Any], bool]]] = {
    "ppo": [lambda c: c.algorithm == "ppo"],
    "a2c": [lambda c: c.algorithm == "a2c"],
}

#: The run settings of ``siac train`` (the algorithm-independent options).
SETTINGS: dict[str, Domain] = {
    "seed": integer(0, 2**32 - 1),
    "total_steps": integer(1, 10**7),
    "eval_every": integer(1, 10**6),
    "checkpoint_every": integer(1, 10**6),
    "eval_episodes": integer(1, 500, optional=True),
    "threads": integer(1, 64, optional=True),
    "device": Domain(st.sampled_from(["cpu", "cuda", "cuda:0"] if torch.cuda.is_available() else ["cpu"]),
                     st.sampled_from(["tpu", "gpu", "cuda:x", "CPU"]
                                     + ([] if torch.cuda.is_available() else ["cuda", "cuda:0"]))),
    "target": real(optional=True),
    "progress": flag(),
    "seeds": Domain(st.sampled_from(["0-2", "3,5", "0-1,9", "7"]), st.sampled_from(["3-1", "a", "1,1", "-1", ""])),
}


# -- cases -------------------------------------------------------------------------------------------------
@dataclass
class Case:
    algo: str
    preset: str
    preset_valid: bool
    options: dict[str, tuple[Any, bool]]  # field -> (value, valid); hyperparameters
    settings: dict[str, tuple[Any, bool]]  # run setting -> (value, valid)

    def config(self) -> Any:
        """The algorithm's configuration this case asks for (its preset's, the drawn fields in place)."""
        base = ALGORITHMS[self.algo].make_config(self.preset)
        return dataclasses.replace(base, **{k: v for k, (v, _) in self.options.items()})

    @property
    def config_valid(self) -> bool:
        """Whether the configuration is valid (what its ``validate()`` must accept)."""
        if not self.preset_valid or not all(ok for _, ok in self.options.values()):
            return False
        config = self.config()
        return all(check(config) for check in CONSTRAINTS.get(self.algo, []))

    @property
    def valid(self) -> bool:
        """Whether ``siac train`` must accept the case."""
        if not self.config_valid or not all(ok for _, ok in self.settings.values()):
            return False
        config = self.config()
        return all(check(config) for check in RUN_CONSTRAINTS.get(self.algo, []))

    def argv(self) -> list[str]:
        """``siac train``'s command line for this case (without --out)."""
        args = ["train", "--env", "Pendulum-v1", "--algo", self.algo, "--preset", self.preset]
        for name, (value, _) in self.options.items():
            args += tokens(name, value, FIELDS[self.algo][name].flag)
        for name, (value, _) in self.settings.items():
            args += tokens(name, value, SETTINGS[name].flag)
        return args


def tokens(name: str, value: Any, is_flag: bool) -> list[str]:
    """How ``--name value`` is spelled on the command line (a flag: --name or --no-name)."""
    option = "--" + name.replace("_", "-")
    if is_flag and isinstance(value, bool):
        return [option if value else "--no-" + name.replace("_", "-")]
    if isinstance(value, tuple):
        return [option, *map(str, value)]
    return [option, "None" if value is None else repr(value) if isinstance(value, float) else str(value)]



def _valid(draw, one_in: int) -> bool:
    """True but for about one draw in ``one_in``."""
    return draw(st.integers(1, one_in)) != one_in


def _draw_values(draw, domains: dict[str, Domain], most: int, one_in: int) -> dict[str, tuple[Any, bool]]:
    names = draw(st.lists(st.sampled_from(sorted(domains)), max_size=most, unique=True))
    values = {}
    for name in names:
        ok = _valid(draw, one_in)
        values[name] = (draw(domains[name].valid if ok else domains[name].invalid), ok)
    return values


def _installed(algo: str) -> bool:
    """Whether the optional package an SB3 anchor needs is installed (under CI every extra is)."""
    from siac.anchors.config import ANCHORS

    return algo not in ANCHORS or importlib.util.find_spec(ANCHORS[algo].module) is not None


#: The algorithms drawn: all of them where the anchors extra is installed.
ALGOS = tuple(a for a in FIELDS if _installed(a))


def _presets(algo: str) -> list[str]:
    """The presets drawn for ``algo``: all of them where rl_zoo3 is installed; otherwise those that do not
    read its files (our SAC's and TD3's zoo presets do)."""
    from siac.algos.offpolicy_baselines.zoo_presets import ZOO_PRESETS

    zoo = set(ZOO_PRESETS.get(algo, {})) if importlib.util.find_spec("rl_zoo3") is None else set()
    return sorted(p for p in ALGORITHMS[algo].presets if p not in zoo)


@st.composite
def cases(draw, algos: tuple[str, ...] = ALGOS, one_in: int = 8) -> Case:
    """An algorithm, its preset (one in 40 an unknown one), up to four hyperparameters and up to three run
    settings, each invalid about once in ``one_in``."""
    algo = draw(st.sampled_from(algos))
    preset_valid = _valid(draw, 40)
    presets = _presets(algo) if preset_valid else ["nope", "l6", "zoo-x"]
    preset = draw(st.sampled_from(presets))
    options = _draw_values(draw, FIELDS[algo], 4, one_in)
    settings = _draw_values(draw, SETTINGS, 3, one_in)
    return Case(algo, preset, preset_valid, options, settings)


# -- siac bench ---------------------------------------------------------------------------------------------
#: Arms drawn for ``siac bench --algos`` (every one starts its updates by 20,000 samplings, the least total drawn).
BENCH_ALGOS = ("siac", "iac", "sac", "td3", "ppo", "a2c")
BENCH_ENVS = ("Pendulum-v1", "LunarLanderContinuous", "MountainCarContinuous-v0")
DRIVER_DEFAULTS = {"heartbeat": 30.0, "stale_after": 600.0}


def _names(options: tuple[str, ...], bad: list[str]) -> Domain:
    """Comma-separated distinct names of ``options``; invalid: an unknown one, a repeated one, or none."""
    valid = st.lists(st.sampled_from(options), min_size=1, max_size=3, unique=True).map(",".join)
    repeated = st.sampled_from(options).map(lambda name: f"{name},{name}")
    return Domain(valid, st.sampled_from(bad) | repeated | st.just(","))


def _seed_lists() -> Domain:
    """A range a-b (a <= b), or distinct seeds; invalid: words, negatives, a falling range, a seed twice."""
    ranges = st.tuples(st.integers(0, 500), st.integers(0, 20)).map(lambda t: f"{t[0]}-{t[0] + t[1]}")
    lists = st.lists(st.integers(0, 500), min_size=1, max_size=4, unique=True).map(lambda s: ",".join(map(str, s)))
    invalid = st.sampled_from(["x", "-1", "3-1", "0,0", "1,,2", ""])
    return Domain(ranges | lists, invalid)


BENCH_OPTIONS: dict[str, Domain] = dict(
    eval_every=integer(1, 10**6), eval_episodes=integer(1, 1000), target=real(),
    checkpoint_every=integer(1, 10**6), workers=integer(1, 64), retries=integer(0, 10),
    heartbeat=real(0, lo_open=True), stale_after=real(0, lo_open=True),
)


@dataclass(frozen=True)
class BenchCase:
    """A ``siac bench --dry-run`` command line: the grid (algorithms, tasks, seeds, total samplings), driver
    and protocol options and the backend, each value valid or not."""

    grid: dict[str, tuple[Any, bool]]
    options: dict[str, tuple[Any, bool]]
    backend: tuple[str | None, str | None, bool]  # --backend, --address, whether the pair is valid

    @property
    def valid(self) -> bool:
        if not all(ok for _, ok in [*self.grid.values(), *self.options.values()]) or not self.backend[2]:
            return False
        driver = {**DRIVER_DEFAULTS, **{k: v for k, (v, _) in self.options.items() if k in DRIVER_DEFAULTS}}
        return driver["stale_after"] > driver["heartbeat"]

    def argv(self) -> list[str]:
        args = ["bench", "--dry-run"]
        for name, (value, _) in [*self.grid.items(), *self.options.items()]:
            args += tokens(name, value, False)
        backend, address, _ = self.backend
        if backend is not None:
            args += ["--backend", backend]
        if address is not None:
            args += ["--address", address]
        return args


@st.composite
def bench_cases(draw, one_in: int = 6) -> BenchCase:
    """A grid whose four parts are each invalid about once in ``one_in``, up to three further options, and a
    backend: local alone (valid), ray with a well-formed address (valid) or any other pairing (invalid)."""
    domains = {"algos": _names(BENCH_ALGOS, ["nope", "sac3", "SIAC"]),
               "envs": _names(BENCH_ENVS, ["NoSuchEnv-v9", "pendulum"]),
               "seeds": _seed_lists(),
               # below 20,000 an arm's warm-up may not fit: only non-positive totals are drawn as invalid
               "total_steps": Domain(st.integers(20_000, 10**7), integer(1, 10**7).invalid)}
    grid = {}
    for name, domain in domains.items():
        ok = _valid(draw, one_in)
        grid[name] = (draw(domain.valid if ok else domain.invalid), ok)
    options = _draw_values(draw, BENCH_OPTIONS, 3, one_in)
    backend = draw(st.sampled_from([
        (None, None, True), ("local", None, True), ("ray", "127.0.0.1:6379", True), ("ray", "ray://head:10001", True),
        ("ray", None, False), (None, "127.0.0.1:6379", False), ("ray", "nowhere", False), ("ray", "host:0", False),
    ]))
    return BenchCase(grid, options, backend)
