"""SIAC's golden trajectory: a few tiny training runs through the command line, recorded exactly.

Every run goes through ``siac.cli.main([...])`` only, so the record depends on nothing but the command line
options and the columns of ``progress.csv`` and ``evaluations.csv``. The environments are recording variants
of LunarLanderContinuous and Pendulum registered by this module: their wrapper feeds every action passed to
``step()`` (as float32 bytes) into one SHA-256 per scenario, in call order. The training environment, the
mixed-exploration helper's environment and the evaluation environments are all built from the same id, so
every action of a scenario is in its hash. The same wrapper sends SIGINT to this process at a chosen step to
interrupt a run in the middle of an exploration round; the command line then saves a checkpoint and returns
130, and the same command resumes the run and finishes it.

Per round the record holds the loss columns, lambda, L-bar, alpha, entropy, mean Q, N, K and whether the
helper is on; per evaluation the mean return; per scenario the actions' hash and the command's return codes.
Wall-clock columns are left out. ``tests/algos/test_siac_golden.py`` regenerates the record in-process and
checks its SHA-256 against a hash written in the test.

    python scripts/golden_trajectory.py            # write tests/golden/siac_trajectory.json
    python scripts/golden_trajectory.py --check    # regenerate and compare with the committed file
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import os
import shlex
import signal
import sys
import tempfile
from pathlib import Path

import gymnasium
import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # tests.platforms, also when this file runs as a script
    sys.path.insert(0, str(REPO))
from tests.platforms import AMD_AVX2, AMD_AVX512, INTEL_AVX512, current_platform  # noqa: E402

GOLDEN_DIR = REPO / "tests" / "golden"
FORMAT = 1
#: One record per platform (tests/platforms.py), each generated on it from the code before the shared
#: off-policy loop (commit c584685).
RECORDS = {
    INTEL_AVX512: GOLDEN_DIR / "siac_trajectory.json",
    AMD_AVX512: GOLDEN_DIR / "siac_trajectory-amd.json",
    AMD_AVX2: GOLDEN_DIR / "siac_trajectory-amd-avx2.json",
}

LUNAR_LANDER_ID = "GoldenLunarLanderContinuous-v3"
PENDULUM_ID = "GoldenPendulum-v1"

# -- recording environments ----------------------------------------------------------------------------
#: The hash of every action passed to a recording environment's step() since the last reset_recording().
actions_sha256 = hashlib.sha256()
#: Number of step() calls since the last reset_recording(), and the call after which SIGINT is sent.
step_calls = 0
interrupt_after: int | None = None


def reset_recording(interrupt_at: int | None = None) -> None:
    """Start a new hash (and count); send SIGINT to this process after step() call ``interrupt_at``."""
    global actions_sha256, step_calls, interrupt_after
    actions_sha256, step_calls, interrupt_after = hashlib.sha256(), 0, interrupt_at


class RecordingWrapper(gymnasium.Wrapper):
    """Feeds each action given to step() into :data:`actions_sha256`; sends SIGINT after the chosen call."""

    def step(self, action):
        global step_calls
        actions_sha256.update(np.asarray(action, dtype=np.float32).tobytes())
        step_calls += 1
        result = self.env.step(action)
        if step_calls == interrupt_after:
            os.kill(os.getpid(), signal.SIGINT)
        return result


def _lunar_lander(**kwargs):
    from gymnasium.envs.box2d.lunar_lander import LunarLander

    return RecordingWrapper(LunarLander(continuous=True, **kwargs))


def _pendulum(**kwargs):
    from gymnasium.envs.classic_control.pendulum import PendulumEnv

    return RecordingWrapper(PendulumEnv(**kwargs))


def register_envs() -> None:
    """Register the recording environments with gymnasium (once per process)."""
    for env_id, entry_point, max_steps in ((LUNAR_LANDER_ID, _lunar_lander, 1000), (PENDULUM_ID, _pendulum, 200)):
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=entry_point, max_episode_steps=max_steps)


register_envs()

# -- the scenarios -------------------------------------------------------------------------------------
TINY = ["--width", "64", "--warmup-steps", "64", "--round-steps", "50", "--iterations", "8", "--batch-size", "16",
        "--buffer-size", "1024"]
#: kappa = 1 makes R the last round's mean reward, so the helper switches on whenever a round does worse
#: than the best so far; a tiny helper keeps such rounds cheap.
HELPER_ON = ["--kappa", "1.0", "--helper-hidden-sizes", "16", "16", "--helper-fit-steps", "10",
             "--helper-fit-batch-size", "32", "--helper-epochs", "2", "--helper-buffer-size", "64"]
RUN = ["--threads", "1", "--no-progress", "--eval-episodes", "2", "--checkpoint-every", "100000"]
LUNAR = ["--env", LUNAR_LANDER_ID, "--target", "200"]
PENDULUM = ["--env", PENDULUM_ID, "--target", "-400", "--reward-scale", "0.1"]


def _scenario(args: list[str], interrupt_at: int | None = None, seeds: list[int] | None = None) -> dict:
    return {"args": args, "interrupt_at": interrupt_at, "seeds": seeds}


#: name -> the train command's arguments (``--out`` is added), the step() call after which SIGINT is sent
#: (``None``: not interrupted), and the seeds of a group (their runs are in <out>/seed<i>).
SCENARIOS: dict[str, dict] = {
    "lunarlander-l5-no-mixed": _scenario(
        [*LUNAR, "--preset", "l5-no-mixed", "--seed", "100", "--total-steps", "264", "--eval-every", "100",
         *TINY, *RUN]),
    "lunarlander-l5-helper": _scenario(
        [*LUNAR, "--preset", "l5", "--seed", "100", "--total-steps", "414", "--eval-every", "200",
         *TINY, *HELPER_ON, *RUN]),
    "pendulum-l5-no-mixed": _scenario(
        [*PENDULUM, "--preset", "l5-no-mixed", "--seed", "100", "--total-steps", "264", "--eval-every", "100",
         *TINY, *RUN]),
    "pendulum-l5-helper": _scenario(
        [*PENDULUM, "--preset", "l5", "--seed", "100", "--total-steps", "414", "--eval-every", "200",
         *TINY, *HELPER_ON, *RUN]),
    "pendulum-l5-helper-two-seeds": _scenario(
        [*PENDULUM, "--preset", "l5", "--seeds", "100,101", "--total-steps", "364", "--eval-every", "200",
         *TINY, *HELPER_ON, *RUN], seeds=[100, 101]),
    # Interrupted in the middle of an exploration round, after one of the helper's steps (no evaluation
    # comes before it, so the step() calls so far are exactly the run's samplings), then resumed.
    "pendulum-l5-helper-resumed-mid-round": _scenario(
        [*PENDULUM, "--preset", "l5", "--seed", "100", "--total-steps", "414", "--eval-every", "300",
         *TINY, *HELPER_ON, *RUN], interrupt_at=204),
}

#: progress.csv columns recorded per round (wall-clock columns are left out) and those that are integers.
PROGRESS_COLUMNS = ["env_steps", "updates", "rounds", "critic_loss", "actor_objective", "reliability",
                    "loss_average", "alpha", "entropy", "q_mean", "batch_size", "iterations", "helper_enabled"]
EVALUATION_COLUMNS = ["env_steps", "mean_return"]
INTEGER_COLUMNS = {"env_steps", "updates", "rounds", "batch_size", "iterations", "helper_enabled"}


def _value(column: str, text: str):
    """A CSV cell as an exact number: an int for counters, else the float its text denotes (None if empty)."""
    if text == "":
        return None
    value = float(text)
    return int(value) if column in INTEGER_COLUMNS else value


def _read(path: Path, columns: list[str]) -> list[dict]:
    with path.open(newline="") as handle:
        return [{c: _value(c, row[c]) for c in columns} for row in csv.DictReader(handle)]


def _train(args: list[str]) -> tuple[int, str]:
    from siac.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
        code = main(["train", *args])
    return code, out.getvalue()


def run_scenario(name: str, workdir: Path) -> dict:
    spec = SCENARIOS[name]
    out = workdir / name
    args = [*spec["args"], "--out", str(out)]
    reset_recording(spec["interrupt_at"])
    codes, logged_at_interrupt = [], None
    while True:
        code, log = _train(args)
        codes.append(code)
        if code != 130 or len(codes) > 2:
            break
        # The rounds logged when the run stopped: the interrupted round is not among them.
        logged_at_interrupt = [row["env_steps"] for row in _read(out / "progress.csv", ["env_steps"])]
    expected = [130, 0] if spec["interrupt_at"] is not None else [0]
    if codes != expected:
        raise RuntimeError(f"scenario {name}: return codes {codes}, expected {expected}; last output:\n{log}")
    runs = {}
    for label, run_dir in ([(f"seed{s}", out / f"seed{s}") for s in spec["seeds"]] if spec["seeds"]
                           else [("run", out)]):
        runs[label] = {"progress": _read(run_dir / "progress.csv", PROGRESS_COLUMNS),
                       "evaluations": _read(run_dir / "evaluations.csv", EVALUATION_COLUMNS)}
    return {"command": shlex.join(["siac", "train", *spec["args"], "--out", "<dir>"]),
            "interrupted_after_step": spec["interrupt_at"], "return_codes": codes,
            "rounds_logged_at_interrupt": logged_at_interrupt, "step_calls": step_calls,
            "actions_sha256": actions_sha256.hexdigest(), "runs": runs}


def generate(workdir: Path | None = None) -> str:
    """Run every scenario and return the record as JSON text (the exact bytes of the golden file)."""
    register_envs()
    with contextlib.ExitStack() as stack:
        if workdir is None:
            workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="siac-golden-")))
        scenarios = {name: run_scenario(name, workdir) for name in SCENARIOS}
    return render(scenarios)


def render(scenarios: dict[str, dict]) -> str:
    """The record as JSON with one round or evaluation per line (floats are written as their exact repr)."""
    lines = ["{", f' "format": {FORMAT},', ' "scenarios": {']
    for i, (name, scenario) in enumerate(scenarios.items()):
        lines.append(f"  {json.dumps(name)}: {{")
        for key, value in scenario.items():
            if key != "runs":
                lines.append(f"   {json.dumps(key)}: {json.dumps(value)},")
        lines.append('   "runs": {')
        for j, (label, run) in enumerate(scenario["runs"].items()):
            lines.append(f"    {json.dumps(label)}: {{")
            for k, table in enumerate(("progress", "evaluations")):
                lines.append(f"     {json.dumps(table)}: [")
                rows = [f"      {json.dumps(row)}" for row in run[table]]
                lines.append(",\n".join(rows))
                lines.append("     ]" + ("," if k == 0 else ""))
            lines.append("    }" + ("," if j < len(scenario["runs"]) - 1 else ""))
        lines.append("   }")
        lines.append("  }" + ("," if i < len(scenarios) - 1 else ""))
    lines += [" }", "}"]
    return "\n".join(lines) + "\n"


def golden_path() -> Path | None:
    """This platform's record, or None where none was generated."""
    return RECORDS.get(current_platform())


def sha256_of(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare with the committed file instead of writing")
    parser.add_argument("--out", type=Path, default=golden_path(),
                        help="where to write the record (default: this platform's record)")
    args = parser.parse_args(argv)
    if args.out is None:
        parser.error(f"no record exists for this platform {current_platform()}: name one with --out")
    text = generate()
    if args.check:
        same = args.out.is_file() and args.out.read_text() == text
        print(f"{'same as' if same else 'DIFFERS from'} {args.out}; sha256 {sha256_of(text)}")
        return 0 if same else 1
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}; sha256 {sha256_of(text)}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
