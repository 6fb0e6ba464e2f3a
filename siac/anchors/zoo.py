"""rl-baselines3-zoo's tuned hyperparameters, read from the installed ``rl_zoo3`` package's own files.

The zoo keeps one YAML file per algorithm, ``rl_zoo3/hyperparams/<algo>.yml``, keyed by Gymnasium id
(``LunarLanderContinuous-v3``, ``BipedalWalker-v3``, ...). Our task names are those ids, so a task's name
is its key. :func:`zoo_hyperparameters` gives one entry as plain data: the YAML's values, with the
Python-expression strings the zoo writes for ``policy_kwargs`` (``"dict(net_arch=[400, 300])"``) and
``normalize`` (``"{'norm_obs': True, 'norm_reward': False}"``) parsed by a literal parser that accepts only
literals, ``dict(...)`` calls and dotted names (never evaluated: a name such as ``nn.ReLU`` stays the string
``"nn.ReLU"``). Schedules stay the zoo's strings (``"lin_7.3e-4"``); :func:`zoo_schedule` and
:func:`sb3_schedule` turn them into functions that decay over the zoo's own ``n_timesteps``.

The package is located with :func:`importlib.util.find_spec`, which does not import it: importing
``rl_zoo3`` pulls in its training tools (huggingface_hub, optuna, ...), which reading its files does not need.
"""

from __future__ import annotations

import ast
import copy
import importlib.util
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from siac.core.errors import ConfigError, UserError, yaml_problem

from .extras import INSTALL_HINT, PACKAGES, MissingExtraError, version

#: The zoo's file name of each algorithm the adapter trains.
ZOO_ALGOS = ("sac", "td3", "tqc", "crossq", "ppo", "a2c")
#: Zoo keys holding a Python expression as a string.
EXPRESSION_KEYS = ("policy_kwargs", "normalize", "replay_buffer_kwargs")
#: Zoo keys that may hold a schedule (``lin_X``).
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf")


class ZooError(UserError):
    """The zoo has no entry for a task, or an entry this project cannot read."""


def zoo_directory() -> Path:
    """The installed rl_zoo3 package's directory (MissingExtraError where it is not installed)."""
    spec = importlib.util.find_spec("rl_zoo3")
    if spec is None or not spec.submodule_search_locations:
        raise MissingExtraError(f"{PACKAGES['rl_zoo3']} is not installed; the zoo presets need the 'anchors' "
                                f"extra: {INSTALL_HINT}")
    return Path(next(iter(spec.submodule_search_locations)))


def zoo_version() -> str | None:
    return version("rl_zoo3")


def zoo_file(algo: str) -> Path:
    """``hyperparams/<algo>.yml`` of the installed zoo."""
    if algo not in ZOO_ALGOS:
        raise ZooError(f"no zoo hyperparameters for algorithm {algo!r}; the zoo files read here: "
                       f"{', '.join(ZOO_ALGOS)}")
    path = zoo_directory() / "hyperparams" / f"{algo}.yml"
    if not path.is_file():
        raise ZooError(f"rl_zoo3 {zoo_version()} has no {path.name} (looked in {path.parent})")
    return path


def zoo_table(algo: str) -> dict[str, dict[str, Any]]:
    """Every entry of the zoo's file for ``algo``, as the YAML reads (anchors and merge keys resolved)."""
    path = zoo_file(algo)
    try:
        table = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ZooError(f"{path} is not valid YAML: {yaml_problem(exc)}") from exc
    if not isinstance(table, dict):
        raise ZooError(f"{path} does not hold a mapping of environment ids")
    return table


def zoo_hyperparameters(algo: str, env_id: str) -> dict[str, Any]:
    """The zoo's tuned hyperparameters of ``algo`` (a zoo file name: sac, td3, tqc, crossq, ppo, a2c) for
    the task ``env_id`` (a Gymnasium id as the zoo writes it, which is our task name), as plain data.

    ``n_timesteps`` is an int; the expression strings of :data:`EXPRESSION_KEYS` are parsed (see
    :func:`parse_literal`); every other value is the YAML's. A ``normalize`` string becomes its dict.

    Raises:
        ZooError: the zoo has no entry for ``env_id`` (the message lists the continuous-control ones it has).
        MissingExtraError: rl_zoo3 is not installed.
    """
    table = zoo_table(algo)
    if env_id not in table:
        known = sorted(k for k in table if isinstance(k, str) and not k.startswith(("Atari", "atari")))
        raise ZooError(f"rl_zoo3 {zoo_version()} has no {algo} hyperparameters for {env_id!r} (hyperparams/"
                       f"{algo}.yml); it has: {', '.join(known)}")
    entry = copy.deepcopy(table[env_id])
    if not isinstance(entry, dict):
        raise ZooError(f"hyperparams/{algo}.yml: the entry for {env_id} is not a mapping")
    for key in EXPRESSION_KEYS:
        if isinstance(entry.get(key), str):
            entry[key] = parse_literal(entry[key], where=f"hyperparams/{algo}.yml {env_id}.{key}")
    if "n_timesteps" in entry:
        entry["n_timesteps"] = int(float(entry["n_timesteps"]))
    return entry


# -- the literal parser -----------------------------------------------------------------------------------
def parse_literal(text: str, where: str = "expression") -> Any:
    """A Python expression of literals read without evaluating it: numbers, strings, True/False/None, lists,
    tuples, dicts, ``dict(key=value, ...)`` calls, unary minus, and dotted names (``nn.ReLU``), which are
    returned as their text. Anything else (a call of another function, an operator, a lambda) is refused.

    Raises:
        ZooError: ``text`` is not such an expression.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ZooError(f"{where}: {text!r} is not an expression: {exc.msg}") from exc
    return _literal(tree.body, text, where)


def _literal(node: ast.AST, text: str, where: str) -> Any:
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, (ast.List, ast.Tuple)):
        items = [_literal(e, text, where) for e in node.elts]
        return items if isinstance(node, ast.List) else tuple(items)
    if isinstance(node, ast.Dict) and None not in node.keys:
        return {_literal(k, text, where): _literal(v, text, where) for k, v in zip(node.keys, node.values, strict=True)}
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict" and not node.args
            and all(k.arg is not None for k in node.keywords)):
        return {k.arg: _literal(k.value, text, where) for k in node.keywords}
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _literal(node.operand, text, where)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        owner = _literal(node.value, text, where)
        if isinstance(node.value, (ast.Name, ast.Attribute)):
            return f"{owner}.{node.attr}"
    raise ZooError(f"{where}: {text!r} is not a literal expression (found {ast.unparse(node)!r})")


# -- schedules --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LinearSchedule:
    """The zoo's ``lin_X``: X at the first sampling, decaying linearly to 0 at the zoo's ``n_timesteps``
    samplings (``horizon``), and 0 after it (where a run is longer than the zoo's)."""

    initial: float
    horizon: int

    def at(self, env_steps: float) -> float:
        """The value after ``env_steps`` samplings."""
        return self.initial * max(0.0, 1.0 - env_steps / self.horizon)

    def describe(self) -> str:
        return f"lin_{self.initial!r} over {self.horizon} samplings"


@dataclass
class SB3Schedule:
    """A :class:`LinearSchedule` as Stable-Baselines3 calls a schedule: with the progress remaining,
    1 - num_timesteps / total_timesteps, where total_timesteps is the run's budget (not the zoo's; an agent
    whose budget is set when it learns sets it then)."""

    schedule: LinearSchedule
    total_timesteps: int

    def __call__(self, progress_remaining: float) -> float:
        return self.schedule.at((1.0 - progress_remaining) * self.total_timesteps)


def zoo_schedule(value: Any, horizon: int | None) -> float | LinearSchedule:
    """A zoo value of :data:`SCHEDULE_KEYS`: a number, or ``lin_X`` as a :class:`LinearSchedule` over
    ``horizon`` samplings (the zoo's n_timesteps for the task).

    Raises:
        ZooError: another string, or ``lin_X`` without a positive horizon.
    """
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, str):
        head, sep, number = value.partition("_")
        if not sep:
            try:
                return float(value)
            except ValueError:
                pass
        elif head == "lin":
            try:
                initial = float(number)
            except ValueError:
                initial = math.nan
            if math.isfinite(initial):
                if horizon is None or horizon < 1:
                    raise ZooError(f"schedule {value!r} needs the number of samplings it decays over")
                return LinearSchedule(initial, int(horizon))
    raise ZooError(f"{value!r} is neither a number nor a linear schedule lin_<number>")


def sb3_schedule(value: Any, horizon: int | None, total_timesteps: int) -> float | SB3Schedule:
    """:func:`zoo_schedule` as Stable-Baselines3 takes it, for a run of ``total_timesteps`` samplings: a
    number stays a number; ``lin_X`` decays over ``horizon`` samplings whatever the run's length."""
    schedule = zoo_schedule(value, horizon)
    if isinstance(schedule, float):
        return schedule
    if total_timesteps < 1:
        raise ConfigError(f"total_timesteps must be >= 1, got {total_timesteps}")
    return SB3Schedule(schedule, int(total_timesteps))


__all__ = ["ZOO_ALGOS", "ZooError", "LinearSchedule", "SB3Schedule", "parse_literal", "sb3_schedule",
           "zoo_directory", "zoo_file", "zoo_hyperparameters", "zoo_schedule", "zoo_table", "zoo_version"]
