"""rl-baselines3-zoo's tuned SAC and TD3 settings as presets of our SAC and TD3.

The values are read when a preset is asked for, by :func:`siac.anchors.zoo.zoo_hyperparameters` (the
installed ``rl_zoo3`` package's own ``hyperparams/<algo>.yml``, the loader the SB3 adapter uses too);
nothing is copied by hand. :func:`map_zoo_entry` maps each of the entry's keys onto our configuration
fields, starting from the ``sb3-defaults`` preset: a key the entry leaves out takes Stable-Baselines3's
default, as it does in the zoo. A key without a counterpart here is an error naming it.

SAC's BipedalWalker entry explores with gSDE (``use_sde``), which our SAC does not implement: its preset is
``zoo-bipedalwalker-gaussian``, the entry with its gSDE settings (``use_sde``, ``sde_sample_freq`` and the
policy keyword arguments only gSDE reads, ``log_std_init``, ``use_expln``, ...) replaced by SAC's usual
exploration, a fresh Gaussian draw at every step (docs/paper-fidelity.md, row B5).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from siac.anchors.zoo import LinearSchedule, ZooError, zoo_hyperparameters, zoo_schedule, zoo_version


@dataclass(frozen=True)
class ZooPreset:
    """A preset filled from the zoo: its entry (a Gymnasium id) and whether gSDE is replaced."""

    env_id: str
    gaussian: bool = False

    def describe(self, algo: str) -> str:
        text = f"rl-baselines3-zoo's {algo.upper()} settings for {self.env_id} (read from the installed rl_zoo3)"
        return text + (", gSDE replaced by per-step Gaussian exploration" if self.gaussian else "")


#: Our algorithm -> preset name -> the zoo entry it reads.
ZOO_PRESETS: dict[str, dict[str, ZooPreset]] = {
    "sac": {"zoo-lunarlander": ZooPreset("LunarLanderContinuous-v3"),
            "zoo-bipedalwalker-gaussian": ZooPreset("BipedalWalker-v3", gaussian=True)},
    "td3": {"zoo-lunarlander": ZooPreset("LunarLanderContinuous-v3"),
            "zoo-bipedalwalker": ZooPreset("BipedalWalker-v3")},
}

#: Zoo keys that configure gSDE only, and the policy keyword arguments SB3's SAC reads only with gSDE.
GSDE_KEYS = ("use_sde", "sde_sample_freq", "use_sde_at_warmup")
GSDE_POLICY_KEYS = ("log_std_init", "use_expln", "full_std", "clip_mean")
_ACTIVATIONS = {"nn.ReLU": "relu", "torch.nn.ReLU": "relu", "nn.Tanh": "tanh", "torch.nn.Tanh": "tanh"}


def _no_counterpart(where: str, keys: list[str], algo: str, why: str = "") -> ZooError:
    return ZooError(f"{where}: zoo setting(s) {', '.join(keys)} have no counterpart in our {algo.upper()}"
                    + (f" ({why})" if why else ""))


def _train_freq(value: Any, where: str, algo: str) -> int:
    """An int, or SB3's (n, "step"); (n, "episode") has no counterpart in our rounds of T steps."""
    if isinstance(value, (list, tuple)) and len(value) == 2:
        if value[1] != "step":
            raise _no_counterpart(where, [f"train_freq {list(value)}"], algo, "rounds are counted in steps")
        value = value[0]
    return int(value)


def _net_arch(value: Any, where: str, algo: str) -> tuple[int, ...]:
    """A list of widths; SB3's dict(pi=..., qf=...) only where the actor's and critics' widths agree."""
    if isinstance(value, dict):
        widths = {tuple(value.get(k, ())) for k in ("pi", "qf")}
        if set(value) - {"pi", "qf"} or len(widths) != 1:
            raise _no_counterpart(where, [f"policy_kwargs.net_arch {value}"], algo,
                                  "the actor and the critics share one hidden_sizes")
        value = next(iter(widths))
    return tuple(int(w) for w in value)


def map_zoo_entry(algo: str, entry: dict[str, Any], base: dict[str, Any], *, where: str,
                  gaussian: bool = False) -> dict[str, Any]:
    """Our configuration fields of a zoo entry of ``algo`` ("sac" or "td3"), replacing ``base`` (the
    ``sb3-defaults`` preset's fields, for keys the entry leaves out): see docs/usage.md for the table.

    ``gaussian``: the entry's gSDE settings (:data:`GSDE_KEYS`, :data:`GSDE_POLICY_KEYS`) are left out, so
    SAC explores as usual; without it an entry that uses gSDE is an error.

    Raises:
        ZooError: a key (or a value) without a counterpart here, naming it.
    """
    left = copy.deepcopy(entry)
    kwargs = dict(left.pop("policy_kwargs", None) or {})
    if gaussian:
        for key in GSDE_KEYS:
            left.pop(key, None)
        for key in GSDE_POLICY_KEYS:
            kwargs.pop(key, None)
    elif left.get("use_sde"):
        raise _no_counterpart(where, ["use_sde"], algo, "gSDE is not implemented here; the -gaussian preset "
                              "keeps the rest of the entry with per-step Gaussian exploration")
    values: dict[str, Any] = {}
    horizon = left.pop("n_timesteps", None)
    # Settings that match ours only at one value (the zoo's default).
    for key, ours in (("policy", "MlpPolicy"), ("n_envs", 1), ("normalize", False), ("use_sde", False),
                      ("target_update_interval", 1)):
        if key in left and left[key] == ours:
            left.pop(key)
    if "learning_rate" in left:
        schedule = zoo_schedule(left.pop("learning_rate"), horizon)
        if isinstance(schedule, LinearSchedule):
            values["lr"], values["lr_decay_steps"] = schedule.initial, schedule.horizon
        else:
            values["lr"], values["lr_decay_steps"] = schedule, None
    for key, field, kind in (("buffer_size", "buffer_size", int), ("batch_size", "batch_size", int),
                             ("gamma", "gamma", float), ("tau", "tau", float),
                             ("learning_starts", "warmup_steps", int)):
        if key in left:
            values[field] = kind(float(left.pop(key)) if kind is int else left.pop(key))
    if "train_freq" in left:
        values["round_steps"] = _train_freq(left.pop("train_freq"), where, algo)
    if "gradient_steps" in left:
        steps = int(left.pop("gradient_steps"))  # -1: as many as the round's samplings (one environment)
        values["iterations"] = values.get("round_steps", base["round_steps"]) if steps == -1 else steps
    if "net_arch" in kwargs:
        values["hidden_sizes"] = _net_arch(kwargs.pop("net_arch"), where, algo)
    if "activation_fn" in kwargs:
        name = kwargs.pop("activation_fn")
        if name not in _ACTIVATIONS:
            raise _no_counterpart(where, [f"policy_kwargs.activation_fn {name}"], algo, "ReLU or Tanh")
        values["activation"] = _ACTIVATIONS[name]
    if algo == "sac":
        values.update(_sac_keys(left, where))
    elif algo == "td3":
        values.update(_td3_keys(left, where))
    else:
        raise ZooError(f"no zoo presets for our {algo!r}")
    unknown = sorted(left) + [f"policy_kwargs.{k}" for k in sorted(kwargs)]
    if unknown:
        raise _no_counterpart(where, unknown, algo)
    return values


def _sac_keys(left: dict[str, Any], where: str) -> dict[str, Any]:
    values: dict[str, Any] = {}
    if "ent_coef" in left:  # SB3's default is "auto" too
        coef = left.pop("ent_coef")
        head, _, initial = str(coef).partition("_")
        if head != "auto":
            raise _no_counterpart(where, [f"ent_coef {coef!r}"], "sac", "the temperature is always learned")
        # 'auto': SB3's initial value 1 and its target entropy -dim(a); 'auto_X' starts at X.
        values["initial_alpha"] = float(initial) if initial else 1.0
        values["target_entropy"] = "neg-dim"
    if "target_entropy" in left:
        target = left.pop("target_entropy")
        values["target_entropy"] = "neg-dim" if target == "auto" else float(target)
    return values


def _td3_keys(left: dict[str, Any], where: str) -> dict[str, Any]:
    values: dict[str, Any] = {}
    noise_type = left.pop("noise_type", None)
    if noise_type == "normal":
        if "noise_std" not in left:
            raise ZooError(f"{where}: noise_type normal without noise_std")
        values["exploration_noise"] = float(left.pop("noise_std"))
    elif noise_type is None and "noise_std" not in left:
        values["exploration_noise"] = 0.0  # SB3's TD3 adds no action noise unless given one
    else:
        raise _no_counterpart(where, [f"noise_type {noise_type!r}"], "td3", "Gaussian exploration noise only")
    for key, field, kind in (("policy_delay", "policy_delay", int), ("target_policy_noise", "policy_noise", float),
                             ("target_noise_clip", "noise_clip", float)):
        if key in left:
            values[field] = kind(left.pop(key))
    return values


def zoo_preset_values(algo: str, name: str, base: dict[str, Any]) -> dict[str, Any]:
    """The configuration fields of the zoo preset ``name`` of ``algo``: ``base`` with the mapped entry and
    ``zoo_source`` (rl_zoo3's version, file and entry, and what was replaced) recorded.

    Raises:
        MissingExtraError: rl_zoo3 is not installed (the message names the ``anchors`` extra).
        ZooError: the entry has a setting without a counterpart here.
    """
    spec = ZOO_PRESETS[algo][name]
    where = f"hyperparams/{algo}.yml {spec.env_id}"
    entry = zoo_hyperparameters(algo, spec.env_id)
    values = map_zoo_entry(algo, entry, base, where=where, gaussian=spec.gaussian)
    source = f"rl_zoo3 {zoo_version()} {where}"
    replaced = [k for k in GSDE_KEYS if k in entry] + [f"policy_kwargs.{k}" for k in GSDE_POLICY_KEYS
                                                       if k in (entry.get("policy_kwargs") or {})]
    if spec.gaussian and replaced:
        source += f" without its gSDE settings ({', '.join(replaced)})"
    return {**base, **values, "zoo_source": source}


__all__ = ["GSDE_KEYS", "GSDE_POLICY_KEYS", "ZOO_PRESETS", "ZooPreset", "map_zoo_entry", "zoo_preset_values"]
