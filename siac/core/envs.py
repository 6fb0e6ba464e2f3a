"""Task registry and environment construction.

A *task* is what a user names on the command line (``--env Ant``). It maps to a gymnasium id plus keyword
arguments for :func:`gymnasium.make`, the target return from the paper's Table I, the episode limit, the
number of evaluation episodes that the target is judged over, and the project's extra that installs what
it needs.

:data:`TASKS` holds the paper's low-dimensional tasks of Table I under short names (LunarLanderContinuous,
BipedalWalker, BipedalWalkerHardcore, Ant, Minitaur), each also known by its versioned gymnasium-style
alias, and Pendulum-v1; further tasks are one :func:`register_task` call each. Any other gymnasium id
(including gymnasium's ``module:EnvId`` form, where importing ``module`` registers ``EnvId``) is accepted by
:func:`resolve_task` with a user-given target.
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

import siac.core.pixels  # noqa: F401  (importing it registers the pixel tasks' gymnasium ids)
from siac.core.box2d_shapes import own_fixture_shapes
from siac.core.errors import ConfigError, EnvironmentSpecError
from siac.core.spaces import ObservationSpec

__all__ = [
    "EXTRAS",
    "LOW_DIMENSIONAL",
    "PIXEL",
    "TASKS",
    "TaskSpec",
    "check_spaces",
    "env_spaces",
    "make_env",
    "missing_requirement",
    "register_task",
    "registered_task",
    "resolve_task",
    "task_from_file",
]


#: The suite of Table I's low-dimensional tasks (``TaskSpec.suite``).
LOW_DIMENSIONAL = "low-dimensional"
#: The suite of Table I's pixel-level tasks.
PIXEL = "pixel"

#: The project's extras that environments need, with the modules each provides (checked before building).
EXTRAS: dict[str, tuple[str, ...]] = {"pybullet": ("pybullet", "pybullet_envs_gymnasium")}


@dataclass(frozen=True)
class TaskSpec:
    """One task: how to build its environment and when it counts as solved.

    Attributes:
        name: The id users type (e.g. ``"Ant"``).
        gym_id: The id passed to :func:`gymnasium.make`; may be of the form ``"module:EnvId"``.
        make_kwargs: Extra keyword arguments for :func:`gymnasium.make` (e.g. ``{"continuous": True}``).
        target_return: Mean evaluation return at which the task counts as solved, or ``None`` if unknown.
        eval_episodes: Number of episodes the mean evaluation return is taken over.
        description: Free text shown to users.
        max_episode_steps: Steps after which an episode is truncated; ``None``: the gymnasium registration's.
        extra: The project's extra (a key of :data:`EXTRAS`) that installs what the environment needs, if any.
        aliases: Other names that resolve to this task (the name a user typed is kept as the task's name).
        suite: The paper's suite the task belongs to (:data:`LOW_DIMENSIONAL`, :data:`PIXEL`), or ``None``.
        eval_parallel: Most environment instances an evaluation holds and steps at once (its episodes run in
            waves of this many).
    """

    name: str
    gym_id: str
    make_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    target_return: float | None = None
    eval_episodes: int = 100
    description: str = ""
    max_episode_steps: int | None = None
    extra: str | None = None
    aliases: tuple[str, ...] = ()
    suite: str | None = None
    eval_parallel: int = 100

    def __post_init__(self) -> None:
        # Keep our own copy so that mutating the caller's dict cannot change a registered task.
        object.__setattr__(self, "make_kwargs", dict(self.make_kwargs))
        object.__setattr__(self, "aliases", tuple(self.aliases))
        if self.extra is not None and self.extra not in EXTRAS:
            raise ValueError(f"task {self.name!r} names extra {self.extra!r}, which is not one of {list(EXTRAS)}")

    @property
    def install_hint(self) -> str | None:
        """The command that installs what the task needs (None: nothing beyond the project)."""
        return None if self.extra is None else f"pip install -e .[{self.extra}]"


TASKS: dict[str, TaskSpec] = {}
_ALIASES: dict[str, str] = {}


def register_task(spec: TaskSpec) -> TaskSpec:
    """Add ``spec`` to :data:`TASKS` under ``spec.name`` (and its aliases) and return it.

    Raises:
        ValueError: A task of that name or alias is already registered.
    """
    for name in (spec.name, *spec.aliases):
        if name in TASKS or name in _ALIASES:
            raise ValueError(f"task {name!r} is already registered")
    TASKS[spec.name] = spec
    _ALIASES.update(dict.fromkeys(spec.aliases, spec.name))
    return spec


def registered_task(name: str) -> TaskSpec | None:
    """The registered task of ``name`` or of one of its aliases, under the name given; None if neither."""
    if name in TASKS:
        return TASKS[name]
    if name in _ALIASES:
        return replace(TASKS[_ALIASES[name]], name=name)
    return None


def missing_requirement(spec: TaskSpec) -> str | None:
    """The first module of the task's extra that is not installed, or None (nothing is imported)."""
    for module in EXTRAS[spec.extra] if spec.extra is not None else ():
        if importlib.util.find_spec(module) is None:
            return module
    return None


# Every PyBullet environment holds a physics server of about 30 MB: 100 evaluation episodes at once would hold
# 3 GB per agent, so PyBullet's tasks evaluate in waves of 10.
PYBULLET_EVAL_PARALLEL = 10

# Table I of Zheng, Kurt and Wang (2022): the low-dimensional tasks, their target returns, and Appendix A's
# evaluation protocol (100 episodes, 500 for the Hardcore walker); episode limits as gymnasium and PyBullet
# register them.
register_task(TaskSpec(
    "LunarLanderContinuous", "LunarLander-v3", {"continuous": True}, 200.0, 100, max_episode_steps=1000,
    aliases=("LunarLanderContinuous-v3",), suite=LOW_DIMENSIONAL,
    description="Box2D lunar lander with continuous main and side engines (paper Table I)."))
register_task(TaskSpec(
    "BipedalWalker", "BipedalWalker-v3", {}, 300.0, 100, max_episode_steps=1600, aliases=("BipedalWalker-v3",),
    suite=LOW_DIMENSIONAL, description="Box2D bipedal walker on flat-ish terrain (paper Table I)."))
register_task(TaskSpec(
    "BipedalWalkerHardcore", "BipedalWalker-v3", {"hardcore": True}, 300.0, 500, max_episode_steps=2000,
    aliases=("BipedalWalkerHardcore-v3",), suite=LOW_DIMENSIONAL,
    description="Box2D bipedal walker with ladders, stumps and pitfalls (paper Table I)."))
register_task(TaskSpec(
    "Ant", "pybullet_envs_gymnasium:AntBulletEnv-v0", {}, 2500.0, 100, max_episode_steps=1000, extra="pybullet",
    aliases=("AntBulletEnv-v0",), suite=LOW_DIMENSIONAL, eval_parallel=PYBULLET_EVAL_PARALLEL,
    description="PyBullet four-legged ant walking forward, via pybullet_envs_gymnasium (paper Table I)."))
register_task(TaskSpec(
    "Minitaur", "siac.core.minitaur:MinitaurBulletEnv-v0", {}, 10.0, 100, max_episode_steps=1000,
    extra="pybullet", aliases=("MinitaurBulletEnv-v0",), suite=LOW_DIMENSIONAL, eval_parallel=PYBULLET_EVAL_PARALLEL,
    description="PyBullet Minitaur quadruped walking forward, PyBullet's task ported to Gymnasium (paper Table I)."))
# Table I's pixel-level tasks: three stacked 112 x 112 RGB frames (siac.core.pixels); the episode limits of
# the environments they render.
_PIXEL_TASKS = (
    ("PixelLunarLanderContinuous", "siac/PixelLunarLanderContinuous-v0", 1000, "LunarLanderContinuous"),
    ("PixelBipedalWalker", "siac/PixelBipedalWalker-v0", 1600, "BipedalWalker"),
    ("PixelCarRacing", "siac/PixelCarRacing-v0", 1000, "CarRacing"),
)
for _name, _gym_id, _limit, _source in _PIXEL_TASKS:
    register_task(TaskSpec(
        _name, _gym_id, {}, siac.core.pixels.PIXEL_TASKS[_gym_id], 100, max_episode_steps=_limit, aliases=(_gym_id,),
        suite=PIXEL, eval_parallel=siac.core.pixels.PIXEL_EVAL_PARALLEL,
        description=f"{_source} observed as three stacked 112x112 RGB frames (paper Table I)."))
register_task(TaskSpec(
    "Pendulum-v1", "Pendulum-v1", {}, -400.0, 100, max_episode_steps=200,
    description="Pendulum swing-up; not a paper task (used by the project's learning test)."))


def _suggestions(env_id: str, n: int = 3) -> list[str]:
    """Close matches to ``env_id`` among registered tasks and gymnasium ids (case-insensitive)."""
    candidates = list(dict.fromkeys([*TASKS, *_ALIASES, *gymnasium.registry]))
    by_lower: dict[str, str] = {}
    for c in candidates:
        by_lower.setdefault(c.lower(), c)
    matches = difflib.get_close_matches(env_id.lower(), list(by_lower), n=n, cutoff=0.6)
    return [by_lower[m] for m in matches]


def _unknown_id_message(env_id: str, context: str = "", prefix: str = "") -> str:
    hint = [prefix + h for h in _suggestions(env_id)]
    msg = f"unknown environment id {prefix + env_id!r}{context}"
    if hint:
        msg += "; did you mean " + ", ".join(repr(h) for h in hint) + "?"
    else:
        msg += "; known tasks: " + ", ".join(TASKS)
    return msg


def _import_env_module(module: str, env_id: str) -> None:
    """Import ``module`` (which should register ``env_id`` with gymnasium) or raise a clear error."""
    if not module:
        raise EnvironmentSpecError(f"environment id {env_id!r} has an empty module name before ':'")
    try:
        importlib.import_module(module)
    except ModuleNotFoundError as ex:
        if ex.name is not None and ex.name != module and not module.startswith(ex.name + "."):
            raise EnvironmentSpecError(
                f"importing module {module!r} (to register {env_id!r}) failed: "
                f"it needs module {ex.name!r}, which is not installed"
            ) from ex
        raise EnvironmentSpecError(
            f"cannot import module {module!r} to register environment {env_id!r}: no module named "
            f"{ex.name or module!r} (is it installed, or on PYTHONPATH?)"
        ) from ex
    except Exception as ex:  # user code failed while importing
        raise EnvironmentSpecError(
            f"importing module {module!r} (to register {env_id!r}) failed: {type(ex).__name__}: {ex}"
        ) from ex


def resolve_task(env_id: str, target: float | None = None, eval_episodes: int | None = None) -> TaskSpec:
    """Turn a user-typed environment id into a :class:`TaskSpec`.

    Registered tasks (:data:`TASKS`, by name or alias) come with their own target and episode count;
    ``target`` and ``eval_episodes`` override them when given. Any other gymnasium id, including ``"module:EnvId"``
    (the module is imported so that it registers ``EnvId``), becomes a task with the given target
    (``None`` if not given) and ``eval_episodes`` (default 100).

    Raises:
        EnvironmentSpecError: The id is not known to gymnasium, or its module cannot be imported.
        ConfigError: ``target`` is not finite or ``eval_episodes`` is below 1.
    """
    if target is not None and not math.isfinite(target):
        raise ConfigError(f"target return must be a finite number, got {target}")
    if eval_episodes is not None and eval_episodes < 1:
        raise ConfigError(f"eval_episodes must be at least 1, got {eval_episodes}")

    overrides: dict[str, Any] = {}
    if target is not None:
        overrides["target_return"] = float(target)
    if eval_episodes is not None:
        overrides["eval_episodes"] = int(eval_episodes)

    registered = registered_task(env_id)
    if registered is not None:
        return replace(registered, **overrides)

    module, sep, bare_id = env_id.partition(":")
    if sep:
        _import_env_module(module, env_id)
        if bare_id not in gymnasium.registry:
            raise EnvironmentSpecError(
                _unknown_id_message(
                    bare_id,
                    context=f" (module {module!r} was imported but did not register {bare_id!r})",
                    prefix=module + ":",
                )
            )
        description = f"gymnasium environment {bare_id!r} registered by module {module!r}"
    else:
        if env_id not in gymnasium.registry:
            raise EnvironmentSpecError(_unknown_id_message(env_id))
        description = f"gymnasium environment {env_id!r}"

    return TaskSpec(
        name=env_id,
        gym_id=env_id,
        target_return=overrides.get("target_return"),
        eval_episodes=overrides.get("eval_episodes", 100),
        description=description,
    )


_PLAIN_SCALARS = (type(None), bool, int, float, str)


def _plain_data_problem(value: Any, where: str) -> str | None:
    """Why ``value`` is not plain data (None, bools, numbers, strings, and lists, tuples and string-keyed
    dicts of them), or None if it is."""
    if isinstance(value, _PLAIN_SCALARS):
        return None
    if isinstance(value, (list, tuple)):
        return next((p for i, v in enumerate(value) if (p := _plain_data_problem(v, f"{where}[{i}]"))), None)
    if isinstance(value, dict):
        for key, v in value.items():
            if not isinstance(key, str):
                return f"{where} has a key of type {type(key).__name__}"
            if (problem := _plain_data_problem(v, f"{where}.{key}")) is not None:
                return problem
        return None
    return f"{where} is a {type(value).__name__}, not plain data"


def task_from_file(task: dict[str, Any], source: str) -> TaskSpec:
    """The task recorded in a file (a checkpoint's ``task``, a config.yaml), checked to be data only.

    Building an environment from a ``module:EnvId`` id imports the module, so an id read from a file is used
    only if it names a task of :data:`TASKS` (by name or alias, with that task's gymnasium id; the registry's
    episode limit, extra and suite come with it) or an environment gymnasium
    already has registered, its module (for the ``module:EnvId`` form) already imported by this process; any
    other id must be given by the user (``--env``, ``env=``), who thereby chooses to run that module. The
    ``make_kwargs`` must be plain data.

    Raises:
        EnvironmentSpecError: The id is not one of those, or ``make_kwargs`` are not plain data.
    """
    import sys

    name, gym_id, make_kwargs = task.get("name"), task.get("gym_id"), task.get("make_kwargs", {})
    if not isinstance(name, str) or not isinstance(gym_id, str) or not isinstance(make_kwargs, dict):
        raise EnvironmentSpecError(f"{source} records no valid task (name {name!r}, gym id {gym_id!r})")
    problem = _plain_data_problem(make_kwargs, "make_kwargs")
    if problem is not None:
        raise EnvironmentSpecError(f"{source} records environment arguments that are not plain data: {problem}")
    registered = registered_task(name)
    if registered is not None and registered.gym_id == gym_id:
        # The registry's episode limit, extra and suite, which a file does not record, come with the name.
        return replace(registered, **task)
    module, sep, bare_id = gym_id.partition(":")
    known = bare_id in gymnasium.registry and module in sys.modules if sep else gym_id in gymnasium.registry
    if not known:
        raise EnvironmentSpecError(
            f"{source} names environment {gym_id!r}, which is not registered in this process; an environment "
            f"id read from a file is never imported (importing its module would run its code): pass it yourself "
            f"(--env {gym_id}, or env=...) if you trust that module")
    return TaskSpec(**task)


def _env_name(env: gymnasium.Env) -> str:
    return env.spec.id if env.spec is not None else type(env.unwrapped).__name__


def _check_action_space(env: gymnasium.Env) -> int:
    """``act_dim`` of a 1-D float Box action space with finite bounds, or a clear error."""
    name = _env_name(env)
    act = env.action_space
    if not isinstance(act, spaces.Box):
        raise EnvironmentSpecError(
            f"SIAC needs a continuous Box action space, but {name!r} has {type(act).__name__} "
            f"action space {act}"
        )
    if len(act.shape) != 1:
        raise EnvironmentSpecError(
            f"SIAC needs a 1-D Box action space, but {name!r} has action shape {act.shape}"
        )
    if not np.issubdtype(act.dtype, np.floating):
        raise EnvironmentSpecError(
            f"SIAC needs a float Box action space, but {name!r} has action dtype {act.dtype}"
        )
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise EnvironmentSpecError(
            f"SIAC needs finite action bounds, but {name!r} has low={act.low}, high={act.high}"
        )
    if not np.all(act.high > act.low):
        raise EnvironmentSpecError(
            f"SIAC needs action bounds with high > low, but {name!r} has low={act.low}, high={act.high}"
        )
    return int(act.shape[0])


def _describe_space(obs: spaces.Space) -> str:
    return f"{type(obs).__name__} of shape {obs.shape}" if isinstance(obs, spaces.Box) else str(obs)


def env_spaces(env: gymnasium.Env) -> tuple[ObservationSpec, int]:
    """Check that the data path can carry ``env``'s spaces and return ``(observation spec, act_dim)``.

    The action space must be as :func:`check_spaces` says. The observation space must be a 1-D
    :class:`gymnasium.spaces.Box` (its observations are stored as float32, whatever the space's dtype) or a
    uint8 Box of two or more dimensions, an image (stored as uint8, converted to float by the network that
    consumes it: the CNN state encoder, :mod:`siac.core.cnn`).

    Raises:
        EnvironmentSpecError: A space is not supported.
    """
    act_dim = _check_action_space(env)
    obs = env.observation_space
    if isinstance(obs, spaces.Box) and len(obs.shape) == 1:
        return ObservationSpec.flat(int(obs.shape[0])), act_dim
    if isinstance(obs, spaces.Box) and len(obs.shape) >= 2 and obs.dtype == np.uint8:
        return ObservationSpec(tuple(obs.shape), "uint8"), act_dim
    raise EnvironmentSpecError(
        f"SIAC needs a 1-D Box observation space or a uint8 image Box, but {_env_name(env)!r} has "
        f"{_describe_space(obs)}"
    )


def check_spaces(env: gymnasium.Env) -> tuple[int, int]:
    """Check that SIAC's networks can work with ``env``'s spaces and return ``(obs_dim, act_dim)``.

    The action space must be a 1-D float :class:`gymnasium.spaces.Box` with finite bounds; the
    observation space must be a 1-D :class:`gymnasium.spaces.Box`, the low-dimensional state (pixel
    observations are checked by :func:`env_spaces`).

    Raises:
        EnvironmentSpecError: A space is not supported.
    """
    act_dim = _check_action_space(env)
    obs = env.observation_space
    if not isinstance(obs, spaces.Box) or len(obs.shape) != 1:
        raise EnvironmentSpecError(
            f"a low-dimensional state needs a 1-D Box observation space, but {_env_name(env)!r} has "
            f"{_describe_space(obs)}; pixel observations are checked by env_spaces"
        )
    return int(obs.shape[0]), act_dim


def make_env(spec: TaskSpec, *, render_mode: str | None = None) -> gymnasium.Env:
    """Build the environment of ``spec`` and check its spaces with :func:`env_spaces`.

    The environment is built from ``spec.gym_id``, ``spec.make_kwargs`` and ``spec.max_episode_steps`` (so
    our task names never go through gymnasium's deprecated aliases). The environment is closed before any
    error is raised.

    Raises:
        EnvironmentSpecError: The task's extra is not installed (the message names it), gymnasium cannot
            build the environment, or its spaces are not supported.
    """
    missing = missing_requirement(spec)
    if missing is not None:
        raise EnvironmentSpecError(f"task {spec.name!r} needs the {spec.extra!r} extra (module {missing!r} is not "
                                   f"installed): {spec.install_hint}")
    try:
        with warnings.catch_warnings():
            # Box2D's SWIG bindings emit these on import; under ``-W error`` they even crash the interpreter.
            warnings.filterwarnings(
                "ignore",
                message=r"builtin type (SwigPy\w*|swigvarlink) has no __module__ attribute",
                category=DeprecationWarning,
            )
            # render_mode only when one is asked for: gymnasium.make then passes it to the constructor, and
            # a custom environment's constructor may take none.
            extra = {} if render_mode is None else {"render_mode": render_mode}
            env = gymnasium.make(spec.gym_id, max_episode_steps=spec.max_episode_steps, **extra, **spec.make_kwargs)
    except gymnasium.error.Error as ex:
        raise EnvironmentSpecError(f"cannot build environment {spec.name!r}: {ex}") from ex
    except TypeError as ex:  # the constructor refuses a keyword argument (gymnasium names it and the kwargs)
        raise EnvironmentSpecError(f"cannot build environment {spec.name!r}: {ex}") from ex
    except ModuleNotFoundError as ex:
        raise EnvironmentSpecError(
            f"cannot build environment {spec.name!r}: module {ex.name!r} is not installed"
        ) from ex
    # Box2D environments import Box2D when they are built and make their bodies at reset, so the fix is in
    # place before the first shape is made.
    own_fixture_shapes()
    try:
        env_spaces(env)
    except BaseException:
        env.close()
        raise
    return env
