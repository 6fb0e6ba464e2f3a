"""A benchmark grid: arms (an algorithm with a preset and overrides) × tasks × seeds under one evaluation
protocol, expanded into one :class:`~siac.run.RunSpec` per run and validated before any run starts.

A grid comes from the command line (``--algos siac,sac --envs ... --seeds 0-4``) or from a YAML file::

    envs: [LunarLanderContinuous-v3]
    seeds: 0-4              # or a list: [0, 1, 2]
    total_steps: 200000
    eval_every: 10000       # optional: the protocol's settings
    eval_episodes: 100
    target: null
    checkpoint_every: 10000
    arms:
      - {algo: siac, preset: l5}
      - {algo: sb3-sac, preset: zoo, name: sb3-sac-zoo}
      - {algo: ppo, overrides: {hidden_sizes: [64, 64]}, seeds: 0-2}
      - {algo: siac, preset: l4, seeds: 0-4, seeds_per_process: 5}

An arm's name (default: its algorithm) names its runs' directories, DIR/runs/<arm>/<env>/seed<s>; an arm's
``seeds`` replace the grid's for that arm (so that costly arms can run fewer seeds). ``seeds_per_process``
(default 1) trains that many of the arm's seeds on one task together in one worker process (in the order
given, the last group taking the rest), as ``siac train --seeds`` does: the off-policy algorithms (SIAC,
IAC, SAC, TD3) then act and update the seeds batched, which for SIAC on one CPU core took about three
quarters of the time of separate runs (docs/performance.md); the others train a group's seeds one after
another. Each seed is still its own run: its own run directory, row in the results store and result.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from siac.core.errors import UserError, yaml_problem
from siac.run import RunSpec

#: The protocol settings a grid may set (fields of RunSpec), with their defaults.
PROTOCOL_DEFAULTS: dict[str, Any] = {"eval_every": 10_000, "eval_episodes": None, "target": None,
                                     "checkpoint_every": 10_000}
_GRID_KEYS = {"arms", "envs", "seeds", "total_steps", *PROTOCOL_DEFAULTS}
_ARM_KEYS = {"algo", "preset", "name", "overrides", "seeds", "seeds_per_process"}


def parse_seeds(text: str | int | list) -> tuple[int, ...]:
    """'0-3' -> (0, 1, 2, 3); '0,4,7' -> (0, 4, 7); a YAML list or a single int as they are."""
    if isinstance(text, bool):
        raise UserError(f"seeds {text!r}: expected a range like 0-4 or a list like 0,3,5")
    if isinstance(text, int):
        text = str(text)
    if isinstance(text, list):
        if not all(isinstance(s, int) and not isinstance(s, bool) for s in text):
            raise UserError(f"seeds {text!r}: expected a list of integers")
        text = ",".join(map(str, text))
    from siac.run import parse_seeds as parse

    return tuple(parse(str(text)))


def _tuplify(value: Any) -> Any:
    """Lists (from YAML or JSON) as tuples, so that a spec stays hashable and equal to the CLI's."""
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def _path_component(text: str) -> str:
    return text.replace(":", "_").replace("/", "_")


def run_path(root: Path, arm: str, env: str, seed: int) -> Path:
    """Where a grid keeps the run of ``arm`` on ``env`` with ``seed`` under ``root``: root/<arm>/<env>/seed<s>
    (``root`` is DIR/runs, or where ``siac bench export`` copies the finished runs)."""
    return Path(root) / arm / _path_component(env) / f"seed{seed}"


@dataclass(frozen=True)
class Arm:
    name: str
    algo: str
    preset: str | None = None
    overrides: tuple[tuple[str, Any], ...] = ()
    seeds: tuple[int, ...] | None = None  # None: the grid's
    seeds_per_process: int = 1

    def as_dict(self) -> dict[str, Any]:
        fields = {"name": self.name, "algo": self.algo, "preset": self.preset,
                  "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in self.overrides}}
        # only where given, so that a grid without them keeps the definition its store recorded
        if self.seeds is not None:
            fields["seeds"] = list(self.seeds)
        if self.seeds_per_process != 1:
            fields["seeds_per_process"] = self.seeds_per_process
        return fields


@dataclass(frozen=True)
class GridRun:
    """One run of a grid: its key (arm/env/seed<s>), its spec, and its group: the runs one worker process
    trains together (its own key where the arm trains one seed per process)."""

    key: str
    arm: str
    env: str
    seed: int
    spec: RunSpec
    group: str

    def store_row(self) -> tuple[str, str, str, int, str, str, str]:
        """The run as the results store records it (see :meth:`siac.bench.store.Store.initialise`)."""
        return self.key, self.arm, self.env, self.seed, spec_to_json(self.spec), str(self.spec.out), self.group


@dataclass(frozen=True)
class Grid:
    arms: tuple[Arm, ...]
    envs: tuple[str, ...]
    seeds: tuple[int, ...]
    total_steps: int
    eval_every: int = 10_000
    eval_episodes: int | None = None
    target: float | None = None
    checkpoint_every: int = 10_000

    # -- construction -------------------------------------------------------------------------------
    @classmethod
    def from_options(cls, algos: str, envs: str, seeds: str, total_steps: int, **protocol: Any) -> Grid:
        names = [a.strip() for a in algos.split(",") if a.strip()]
        if not names:
            raise UserError("--algos: name at least one algorithm")
        return cls.from_dict({"arms": [{"algo": a} for a in names], "envs": envs.split(","), "seeds": seeds,
                              "total_steps": total_steps, **protocol})

    @classmethod
    def from_yaml(cls, path: Path, **cli: Any) -> Grid:
        """A grid file; ``cli`` are values from the command line, which replace the file's where not None."""
        try:
            document = yaml.safe_load(Path(path).read_text())
        except OSError as exc:
            raise UserError(f"--grid {path}: cannot read it: {exc.strerror}") from None
        except yaml.YAMLError as exc:
            raise UserError(f"--grid {path}: not valid YAML: {yaml_problem(exc)}") from None
        if not isinstance(document, dict):
            raise UserError(f"--grid {path}: expected a mapping with arms, envs, seeds and total_steps")
        document.update({k: v for k, v in cli.items() if v is not None})
        return cls.from_dict(document, source=f"--grid {path}")

    @classmethod
    def from_dict(cls, document: dict[str, Any], source: str = "grid") -> Grid:
        unknown = sorted(set(document) - _GRID_KEYS)
        if unknown:
            raise UserError(f"{source}: unknown key(s) {', '.join(unknown)}; a grid has "
                            f"{', '.join(sorted(_GRID_KEYS))}")
        for key in ("arms", "envs", "seeds", "total_steps"):
            if document.get(key) in (None, "", []):
                raise UserError(f"{source}: {key} is required")
        envs = document["envs"]
        envs = [e.strip() for e in envs.split(",")] if isinstance(envs, str) else envs
        if not isinstance(envs, list) or not all(isinstance(e, str) and e for e in envs) or len(set(envs)) != len(envs):
            raise UserError(f"{source}: envs must be distinct environment ids, got {document['envs']!r}")
        total = document["total_steps"]
        if not isinstance(total, int) or isinstance(total, bool) or total < 1:
            raise UserError(f"{source}: total_steps must be a positive integer, got {total!r}")
        arms = []
        if not isinstance(document["arms"], list):
            raise UserError(f"{source}: arms must be a list of {{algo, preset, name, overrides}}")
        for i, raw in enumerate(document["arms"]):
            if not isinstance(raw, dict) or "algo" not in raw:
                raise UserError(f"{source}: arm {i + 1} must be a mapping with an algo")
            bad = sorted(set(raw) - _ARM_KEYS)
            if bad:
                raise UserError(f"{source}: arm {i + 1} has unknown key(s) {', '.join(bad)}; an arm has "
                                f"{', '.join(sorted(_ARM_KEYS))}")
            overrides = raw.get("overrides") or {}
            if not isinstance(overrides, dict):
                raise UserError(f"{source}: arm {i + 1}: overrides must be a mapping of hyperparameters")
            name = str(raw.get("name") or raw["algo"])
            if _path_component(name) != name or name in (".", ".."):
                raise UserError(f"{source}: arm name {name!r} cannot be a directory name")
            try:
                seeds = None if raw.get("seeds") is None else parse_seeds(raw["seeds"])
            except UserError as exc:
                raise UserError(f"{source}: arm {name}: {exc}") from None
            together = raw.get("seeds_per_process", 1)
            if isinstance(together, bool) or not isinstance(together, int) or together < 1:
                raise UserError(f"{source}: arm {name}: seeds_per_process must be a positive integer, "
                                f"got {together!r}")
            arms.append(Arm(name, str(raw["algo"]), raw.get("preset"),
                            tuple(sorted((str(k), _tuplify(v)) for k, v in overrides.items())), seeds, together))
        names = [a.name for a in arms]
        duplicated = sorted({n for n in names if names.count(n) > 1})
        if duplicated:
            raise UserError(f"{source}: arm name(s) {', '.join(duplicated)} used twice; give each arm a name")
        protocol = {k: document.get(k, d) if document.get(k) is not None else d for k, d in PROTOCOL_DEFAULTS.items()}
        return cls(tuple(arms), tuple(envs), parse_seeds(document["seeds"]), total, **protocol)

    # -- use ----------------------------------------------------------------------------------------
    def definition(self) -> dict[str, Any]:
        """The grid as plain data: what the results store keeps to recognise its directory's grid."""
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        return {**fields, "arms": [a.as_dict() for a in self.arms], "envs": list(self.envs), "seeds": list(self.seeds)}

    def definition_json(self) -> str:
        return json.dumps(self.definition(), sort_keys=True)

    def runs(self, directory: Path) -> list[GridRun]:
        """Every run of the grid, arm by arm, env by env, seed by seed, each in DIR/runs/<arm>/<env>/seed<s>;
        an arm's seeds on one task in groups of its ``seeds_per_process`` (a group of several named
        <arm>/<env>/seeds<s>,<s>,...).

        Raises:
            UserError: an unknown algorithm or preset (from the spec).
        """
        runs = []
        for arm in self.arms:
            seeds = arm.seeds or self.seeds
            for env in self.envs:
                for start in range(0, len(seeds), arm.seeds_per_process):
                    chunk = seeds[start:start + arm.seeds_per_process]
                    group = (f"{arm.name}/{env}/seed{chunk[0]}" if len(chunk) == 1
                             else f"{arm.name}/{env}/seeds{','.join(map(str, chunk))}")
                    for seed in chunk:
                        out = run_path(Path(directory) / "runs", arm.name, env, seed)
                        spec = RunSpec(env=env, algo=arm.algo, preset=arm.preset, overrides=arm.overrides,
                                       seed=seed, total_steps=self.total_steps, eval_every=self.eval_every,
                                       eval_episodes=self.eval_episodes, target=self.target,
                                       checkpoint_every=self.checkpoint_every, progress=False, threads=1, out=out)
                        runs.append(GridRun(f"{arm.name}/{env}/seed{seed}", arm.name, env, seed, spec, group))
        return runs

    def validate(self, directory: Path) -> list[GridRun]:
        """The grid's runs, after checking everything that can be checked before training: each arm's
        algorithm, preset and hyperparameters, each task and its spaces, and each arm's budget against its
        warm-up.

        Raises:
            UserError: the first problem found, in one line naming the arm or task.
        """
        from siac.core.envs import make_env, resolve_task

        if self.eval_every < 1 or self.checkpoint_every < 1:
            raise UserError("eval_every and checkpoint_every must be at least 1")
        for env in self.envs:
            try:
                # built once: make_env checks the spaces, and a discrete action space would fail every run
                make_env(resolve_task(env, self.target, self.eval_episodes)).close()
            except UserError as exc:
                raise UserError(f"task {env!r}: {exc}") from None
        for arm in self.arms:
            try:
                spec = RunSpec(env=self.envs[0], algo=arm.algo, preset=arm.preset, overrides=arm.overrides,
                               total_steps=self.total_steps)
                config = spec.config()
            except UserError as exc:
                raise UserError(f"arm {arm.name}: {exc}") from None
            warmup = getattr(config, "warmup_steps", None) or getattr(config, "learning_starts", None)
            if isinstance(warmup, int) and self.total_steps < warmup:
                raise UserError(f"arm {arm.name}: total_steps {self.total_steps} is below its warm-up of {warmup} "
                                "samplings")
        return self.runs(directory)


def spec_to_json(spec: RunSpec) -> str:
    fields = {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec)}
    fields["overrides"] = [[k, v] for k, v in spec.overrides]
    fields["out"] = None if spec.out is None else str(spec.out)
    return json.dumps(fields, sort_keys=True)


def spec_from_json(text: str) -> RunSpec:
    fields = json.loads(text)
    fields["overrides"] = tuple((k, _tuplify(v)) for k, v in fields["overrides"])
    fields["out"] = None if fields["out"] is None else Path(fields["out"])
    return RunSpec(**fields)


__all__ = ["Arm", "Grid", "GridRun", "parse_seeds", "run_path", "spec_to_json", "spec_from_json"]
