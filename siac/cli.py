"""Command line: ``siac train``, ``siac eval``, ``siac envs``, ``siac params``, ``siac bench``
(:mod:`siac.bench.runner`) and ``siac report`` (:mod:`siac.bench.report`).

Every option's help text comes from the documented fields of the configuration dataclasses.
Errors caused by the input, and files that cannot be written (a full disk, a read-only file system), print
one line and exit with status 2; Ctrl-C saves a checkpoint and exits with status 130; a non-finite loss exits
with status 3 and keeps the last good checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Generic, TypeVar

import tyro

from siac.algos.registry import ALGORITHMS, get_algorithm
from siac.algos.siac.config import DEFAULT_PRESET, SIACConfig
from siac.core.checkpoint import load_checkpoint
from siac.core.errors import EnvironmentSpecError, NonFiniteLossError, UserError
from siac.core.rundir import RunDirectory
from siac.run import RunSettings, RunSpec, parse_seeds, run_directory, train_seeds

ConfigT = TypeVar("ConfigT")


@dataclass
class TrainCommand(Generic[ConfigT]):
    """Train an agent on a Gymnasium environment with a continuous (Box) action space."""

    env: str
    """Environment id: a task of the registry (e.g. LunarLanderContinuous-v3), any Gymnasium id, or
    'module:EnvId' to import the module that registers a custom environment."""
    config: Annotated[ConfigT, tyro.conf.OmitArgPrefixes]
    """Hyperparameters of the algorithm (defaults from --preset)."""
    settings: Annotated[RunSettings, tyro.conf.OmitArgPrefixes]
    """How the run is carried out and recorded."""
    algo: str = "siac"
    """Algorithm: siac, iac, sac, td3, ppo, a2c, ipg, or one of Stable-Baselines3's under our protocol (sb3-sac,
    sb3-td3, sb3-ppo, sb3-a2c, sb3-crossq, sb3-tqc); `siac train --algo sac --help` lists its hyperparameters and
    `siac --help` every algorithm with its presets."""
    preset: str = DEFAULT_PRESET
    """Named configuration. siac: l1-l5 (Table II; l5, the full algorithm, is the default), l5-no-mixed or
    authors; sac: sac-a, sac-b (default), sb3-defaults, zoo-lunarlander, zoo-bipedalwalker-gaussian; td3: td3-a,
    td3-b (default), sb3-defaults, zoo-lunarlander, zoo-bipedalwalker; ppo: ppo-a, ppo-b (default); a2c: a2c-a,
    a2c-b (default); ipg: ipg-a, ipg-b (default) — Table IV's variants; sb3-*: zoo (default), sb3-defaults, and
    for sb3-sac/sb3-td3 table-iv-a, table-iv-b. The zoo-* presets read the installed rl_zoo3 (the anchors extra)."""
    total_steps: int = 300_000
    """Environment samplings to train for (random warm-up included, evaluation excluded)."""
    seed: int = 0
    """Random seed. Seeds 0-49 are for reported results; use seeds >= 100 while developing."""
    seeds: str | None = None
    """Train several independent seeds in one process, e.g. 0-7 or 0,3,5: for siac, iac, sac and td3 with batched
    updates, for ppo, a2c and ipg one after another. Each seed gets its own run directory: <out>/seed<i>, or the default
    directory of each seed."""
    out: Path | None = None
    """Run directory (default: runs/<env>/<algo>-<preset>-seed<seed>). An existing run of the same
    configuration is resumed from its last checkpoint."""

    def specs(self, preset_config: object) -> list[RunSpec]:
        """The runs this command asks for: one, or one per seed of ``--seeds``. The overrides are the
        hyperparameters whose values differ from ``preset_config``, the preset's configuration."""
        overrides = {f.name: getattr(self.config, f.name) for f in dataclasses.fields(self.config)
                     if not _same(getattr(self.config, f.name), getattr(preset_config, f.name))}
        spec = RunSpec(env=self.env, algo=self.algo, preset=self.preset, overrides=overrides, seed=self.seed,
                       total_steps=self.total_steps, out=self.out, **dataclasses.asdict(self.settings))
        return [spec] if self.seeds is None else spec.for_seeds(parse_seeds(self.seeds))


def _same(a: object, b: object) -> bool:
    return type(a) is type(b) and a == b


@dataclass
class EvalCommand:
    """Evaluate a saved agent with deterministic actions; optionally record a video of one episode."""

    path: tyro.conf.Positional[Path]
    """A run directory (its newest intact checkpoint is used) or a checkpoint file."""
    episodes: int = 10
    """Number of evaluation episodes."""
    video: Path | None = None
    """Write a video of one episode to this path (.mp4 or .gif)."""
    env: str | None = None
    """Evaluate on another environment id than the one trained on (same spaces needed)."""
    device: str = "cpu"
    """Torch device."""


@dataclass
class ParamsCommand:
    """Count the trainable parameters of SIAC, SAC and PPO (the quantity of the paper's Table V) on one task, or
    on every task of the paper's suites, beside the paper's numbers."""

    env: str | None = None
    """Environment id (its observation and action sizes decide the counts); default: every task of Table V."""
    preset: str = DEFAULT_PRESET
    """SIAC's named configuration."""
    sac_preset: str = "sac-a"
    """SAC's preset (Table IV (a), the variant nearest Table V's SAC column)."""
    ppo_preset: str = "ppo-a"
    """PPO's preset (Table IV (a), the variant nearest Table V's PPO column)."""
    json: bool = False
    """Print JSON instead of a table."""
    siac: Annotated[SIACConfig, tyro.conf.OmitArgPrefixes] = dataclasses.field(default_factory=SIACConfig)
    """SIAC hyperparameters (defaults from --preset)."""


@dataclass
class EnvsCommand:
    """List the tasks of the registry: spaces, targets, episode limits, evaluation episodes, what they need."""

    json: bool = False
    """Print JSON instead of a table."""


def _algorithm_and_preset(argv: list[str]):
    """The algorithm and preset named on the command line, read before the full parse because they
    decide which options exist and their defaults."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--algo", default="siac")
    pre.add_argument("--preset", default=None)
    known, _ = pre.parse_known_args(argv)
    algorithm = get_algorithm(known.algo)
    name = known.preset or algorithm.default_preset
    if name not in algorithm.presets:
        raise UserError(f"unknown preset {name!r} for {algorithm.name}; choose one of: "
                        f"{', '.join(algorithm.presets)}")
    return algorithm, name, algorithm.make_config(name)


def _one_line(event: object) -> None:
    """tyro's parse-error hook: the rejected input as one :class:`UserError` line instead of tyro's box.

    tyro's hook and its events are not part of its stable API (``tyro._errors``), so an event of a kind not
    known here is left to tyro, which prints its box and exits with status 2 as before."""
    from tyro import _errors as events

    argument = getattr(event, "argument", None)
    name = argument.display_name() if argument is not None else None
    if isinstance(event, events.UnrecognizedArgs):
        raise UserError(f"unrecognized option(s): {' '.join(event.tokens)} (see {event.prog} --help)")
    if isinstance(event, events.InvalidChoice):
        raise UserError(f"{name}: {event.value!r} is not one of {', '.join(event.choices)}")
    if isinstance(event, events.BadValue):
        detail = "needs a value" if event.offending_value is None else f"takes no value {event.offending_value!r}"
        raise UserError(f"{name} {detail}")
    if isinstance(event, events.InstantiationFailure):
        message = event.message.strip().splitlines()[0]  # the lines after it list each type's own failure
        raise UserError(f"{name}: {message}" if name else message)
    if isinstance(event, events.MissingArgs):
        missing = ", ".join(a.arg.display_name() for a in event.missing_arguments)
        raise UserError(f"missing {missing} (see {event.prog} --help)")


def _parse(command: type, argv: list[str], **kwargs):
    """``tyro.cli`` whose parse errors are one line (:func:`_one_line`)."""
    try:
        from tyro._errors import on_parse_error
    except ImportError:  # a tyro without the hook: its own error box
        return tyro.cli(command, args=argv, **kwargs)
    with on_parse_error(_one_line):
        return tyro.cli(command, args=argv, **kwargs)


def _resolve_checkpoint(path: Path) -> Path:
    """The checkpoint file ``path`` names: itself, or a run directory's newest intact checkpoint (saying so
    where a newer one was corrupt)."""
    if not path.is_dir():
        return path
    loaded = RunDirectory(path).read_checkpoint()
    if loaded.notice() is not None:
        print(loaded.notice(), file=sys.stderr)
    return loaded.path


def train(args: TrainCommand, preset_config: object) -> int:
    specs = args.specs(preset_config)
    summaries = train_seeds(specs)
    for spec, summary in zip(specs, summaries, strict=True):
        print(one_line_summary(summary))
        print(f"learning curve: {RunDirectory(run_directory(spec)).curve_path}")
    return 0


def one_line_summary(summary: dict) -> str:
    name, seed = summary["env_id"], summary["seed"]
    best = summary.get("best_mean_return")
    best_text = "n/a" if best is None else f"{best:.1f}"
    if summary["target_return"] is None:
        return f"{name} seed {seed}: {summary['total_env_steps']:,} samplings, best mean return {best_text} (no target)"
    if summary["sample_complexity"] is not None:
        return (f"{name} seed {seed}: reached {summary['target_return']:g} after {summary['sample_complexity']:,} "
                f"samplings (best mean return {best_text})")
    return (f"{name} seed {seed}: target {summary['target_return']:g} not reached within "
            f"{summary['total_env_steps']:,} steps (best mean return {best_text})")


def evaluate(args: EvalCommand) -> int:
    from siac.core.evaluation import record_video

    if args.episodes < 1:
        raise UserError(f"--episodes must be at least 1, got {args.episodes}")
    if not re.fullmatch(r"cpu|cuda(:\d+)?", args.device):
        raise UserError(f"--device must be cpu, cuda or cuda:<index>, got {args.device!r}")
    path = _resolve_checkpoint(args.path)
    algorithm = get_algorithm(str(load_checkpoint(path).get("algo")))
    agent = algorithm.agent_class.load(path, env=args.env, device=args.device, progress=False)
    try:
        result = agent.evaluate(args.episodes)
        print(f"{agent.task.name}: mean return {result.mean_return:.2f} +/- {result.std_return:.2f} over "
              f"{result.n_episodes} episodes (env steps trained: {agent.env_steps:,})")
        if args.video is not None:
            path, ret = record_video(agent.task, lambda o: agent.predict(o, deterministic=True), args.video,
                                     seed=agent.ctx.eval_seed)
            print(f"video of one episode (return {ret:.2f}): {path}")
    finally:
        agent.close()
    return 0


def _preset_config(algo: str, name: str):
    algorithm = get_algorithm(algo)
    if name not in algorithm.presets:
        raise UserError(f"unknown preset {name!r} for {algo}; choose one of: {', '.join(algorithm.presets)}")
    return algorithm.make_config(name)


def _versus(ours: int, paper: int | None) -> str:
    if paper is None:
        return f"{ours:>11,}"
    return f"{ours:>11,} ({paper:,}, {100 * (ours - paper) / paper:+.2f}%)"


def params(args: ParamsCommand) -> int:
    from siac.core.envs import TASKS, resolve_task
    from siac.params import count_parameters_of_task

    sac, ppo = _preset_config("sac", args.sac_preset), _preset_config("ppo", args.ppo_preset)
    if args.env is not None:
        counts = count_parameters_of_task(resolve_task(args.env), args.siac, sac, ppo)
        if args.json:
            print(json.dumps(counts.as_dict()))
            return 0
        cfg = args.siac
        print(f"{counts.task}: dim(s)={'x'.join(map(str, counts.obs_shape))}, dim(a)={counts.act_dim}, "
              f"layout={cfg.layout}, m={cfg.width}, L={cfg.internal_layers}, internal={cfg.internal}")
        for block, n in counts.siac_blocks.items():
            print(f"  {block:<16}{n:>12,}")
        print(f"  {'total':<16}{counts.siac:>12,}")
        paper = counts.paper
        if paper is not None:
            print(f"  Table V (SIAC):  {paper.siac:>11,}  (ours {counts.siac - paper.siac:+,}, "
                  f"{100 * (counts.siac - paper.siac) / paper.siac:+.2f}%)")
        print(f"SAC ({args.sac_preset}): {_versus(counts.sac, paper and paper.sac)}")
        print(f"PPO ({args.ppo_preset}): {_versus(counts.ppo, paper and paper.ppo)}")
        return 0

    rows, missing = [], []
    for task in (t for t in TASKS.values() if t.suite is not None):
        try:
            rows.append(count_parameters_of_task(task, args.siac, sac, ppo))
        except EnvironmentSpecError as exc:
            missing.append((task.name, str(exc)))
    if args.json:
        print(json.dumps({"presets": {"siac": args.preset, "sac": args.sac_preset, "ppo": args.ppo_preset},
                          "tasks": [r.as_dict() for r in rows], "not_counted": dict(missing)}))
        return 0
    print(f"Table V: trainable parameters, ours (Table V, difference); SIAC {args.preset}, SAC {args.sac_preset}, "
          f"PPO {args.ppo_preset}")
    print(f"{'task':<27} {'dim s':>9} {'dim a':>5}  {'SIAC':<34}{'SAC':<34}{'PPO'}")
    for r in rows:
        paper = r.paper
        print(f"{r.task:<27} {'x'.join(map(str, r.obs_shape)):>9} {r.act_dim:>5}  "
              f"{_versus(r.siac, paper and paper.siac):<34}{_versus(r.sac, paper and paper.sac):<34}"
              f"{_versus(r.ppo, paper and paper.ppo)}")
    for name, reason in missing:
        print(f"{name:<27} not counted: {reason}")
    return 0


def envs(args: EnvsCommand) -> int:
    from siac.core.envs import TASKS, env_spaces, make_env, missing_requirement

    rows = []
    for task in TASKS.values():
        row = {"name": task.name, "aliases": list(task.aliases), "suite": task.suite, "gym_id": task.gym_id,
               "make_kwargs": task.make_kwargs, "obs_shape": None, "act_dim": None,
               "target_return": task.target_return, "max_episode_steps": task.max_episode_steps,
               "eval_episodes": task.eval_episodes, "extra": task.extra, "install": task.install_hint,
               "installed": missing_requirement(task) is None, "description": task.description}
        if row["installed"]:
            env = make_env(task)
            try:
                obs, row["act_dim"] = env_spaces(env)
                row["obs_shape"] = list(obs.shape)
            finally:
                env.close()
        rows.append(row)
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"{'task':<22} {'dim s':>6} {'dim a':>5} {'target':>7} {'limit':>6} {'evals':>5}  {'needs':<34} aliases")
    for row in rows:
        dims = ("x".join(map(str, row["obs_shape"])), str(row["act_dim"])) if row["installed"] else ("?", "?")
        target = "-" if row["target_return"] is None else f"{row['target_return']:g}"
        limit = "-" if row["max_episode_steps"] is None else str(row["max_episode_steps"])
        needs = "-" if row["extra"] is None else (
            f"{row['extra']} extra" + ("" if row["installed"] else f" (missing: {row['install']})"))
        print(f"{row['name']:<22} {dims[0]:>6} {dims[1]:>5} {target:>7} {limit:>6} {row['eval_episodes']:>5}  "
              f"{needs:<34} {', '.join(row['aliases']) or '-'}")
    return 0


def _usage() -> str:
    lines = ["usage: siac {train,eval,envs,params,bench,report} [--help]", "",
             "  train   train an agent on a Box-action Gymnasium environment",
             "  eval    evaluate a saved agent, optionally recording a video",
             "  envs    list the tasks: spaces, targets, episode limits, evaluation episodes, what they need",
             "  params  count the trainable parameters of SIAC, SAC and PPO beside the paper's (Table V)",
             "  bench   train a grid of algorithms x tasks x seeds, resumably; bench status, bench adopt",
             "  report  a grid's results as markdown and figures (the paper's Fig. 6-9, Table V, rliable)", "",
             "algorithms and presets (--algo, --preset):"]
    for entry in ALGORITHMS.values():
        lines.append(f"  {entry.name}: {entry.description} (default preset {entry.default_preset})")
        lines += [f"    {k:<13} {v}" for k, v in entry.presets.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    try:
        status = _command(argv)
        sys.stdout.flush()  # here, so that a closed pipe raises where it is caught
        return status
    except BrokenPipeError:
        # The reader of the output went away (`siac bench status DIR | head -1`): end quietly, as `cat` does.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


def _command(argv: list[str] | None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    commands = {"train": train, "eval": evaluate, "envs": envs, "params": params, "bench": None, "report": None}
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in commands:
        asked = bool(argv) and argv[0] in ("-h", "--help")
        print(_usage(), file=sys.stdout if asked else sys.stderr)
        return 0 if asked else 2
    name, rest = argv[0], argv[1:]
    try:
        if name == "bench":
            from siac.bench.runner import main as bench

            return bench(rest)
        if name == "report":
            from siac.bench.report import main as report

            return report(rest)
        if name == "train":
            algorithm, preset_name, default_cfg = _algorithm_and_preset(rest)
            defaults = TrainCommand(env="", config=default_cfg, settings=RunSettings(), algo=algorithm.name,
                                    preset=preset_name)
            args = _parse(TrainCommand[algorithm.config_class], rest, default=defaults, prog="siac train")
            if not args.env:
                raise UserError("--env is required")
            return train(args, default_cfg)
        elif name == "params":
            from siac.algos.siac.config import PRESET_DESCRIPTIONS, preset

            pre = argparse.ArgumentParser(add_help=False)
            pre.add_argument("--preset", default=DEFAULT_PRESET)
            known, _ = pre.parse_known_args(rest)
            if known.preset not in PRESET_DESCRIPTIONS:
                raise UserError(f"unknown preset {known.preset!r} for siac; choose one of: "
                                f"{', '.join(PRESET_DESCRIPTIONS)}")
            defaults = ParamsCommand(siac=preset(known.preset))
            args = _parse(ParamsCommand, rest, default=defaults, prog="siac params")
        elif name == "envs":
            args = _parse(EnvsCommand, rest, prog="siac envs")
        else:
            args = _parse(EvalCommand, rest, prog="siac eval")
        return commands[name](args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except NonFiniteLossError as exc:
        print(f"error: training stopped: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt as exc:
        print(f"\n{exc}" if str(exc) else "\ninterrupted", file=sys.stderr)
        return 130


__all__ = ["main", "ALGORITHMS"]

if __name__ == "__main__":
    sys.exit(main())
