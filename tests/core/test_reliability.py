"""Faults and bad input: nothing non-finite is saved, a misbehaving environment is named with its episode and
step, a file never makes the loader import code, a corrupt checkpoint is passed over for the previous one, a
full or read-only disk stops a run in one line and leaves nothing that blocks a rerun."""

from __future__ import annotations

import csv
import dataclasses
import errno
import os

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from siac import SIAC, SIACConfig
from siac.core.checkpoint import digest_path, load_checkpoint, non_finite_entries
from siac.core.envs import TaskSpec
from siac.core.errors import EnvironmentFaultError, NonFiniteLossError, NonFiniteStateError
from siac.core.rundir import RunDirectory
from siac.core.session import TrainingInterrupted

TINY = dict(mixed_exploration=False, width=16, warmup_steps=64, round_steps=50, iterations=10, batch_size=16,
            buffer_size=1024)
FAULTY_ID = "ReliabilityFaulty-v0"


class FaultyEnv(gymnasium.Env):
    """A 3-feature environment that misbehaves (``fault``) at step ``at`` of its ``episode``-th episode."""

    def __init__(self, fault: str = "none", at: int = 5, episode: int = 1, render_mode=None):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.fault, self.at, self.episode = fault, at, episode
        self.episodes, self.t = 0, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episodes, self.t = self.episodes + 1, 0
        return np.zeros(3, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        obs, reward = np.full(3, 0.1 * self.t, dtype=np.float32), -float(np.square(action).sum())
        if self.episodes == self.episode and self.t == self.at:
            if self.fault == "nan-obs":
                obs[1] = np.nan
            elif self.fault == "inf-reward":
                reward = float("inf")
            elif self.fault == "shape":
                obs = np.zeros(4, dtype=np.float32)
            elif self.fault == "raise":
                raise RuntimeError("simulator exploded")
        return obs, reward, False, self.t >= 20, {}


if FAULTY_ID not in gymnasium.registry:
    gymnasium.register(FAULTY_ID, entry_point=FaultyEnv)


def faulty_task(fault: str, **kwargs) -> TaskSpec:
    return TaskSpec(name=FAULTY_ID, gym_id=FAULTY_ID, make_kwargs={"fault": fault, **kwargs})


def tiny_agent(env="Pendulum-v1", run_dir=None, **overrides) -> SIAC:
    return SIAC(env, SIACConfig(**{**TINY, **overrides}), seed=0, eval_every=100, eval_episodes=1,
                run_dir=run_dir, checkpoint_every=50, progress=False)


# -- misbehaving environments --------------------------------------------------------------------------
@pytest.mark.parametrize(("fault", "match"), [
    ("nan-obs", "non-finite observation at step 5 of episode 3"),
    ("inf-reward", r"non-finite reward \(inf\) at step 5 of episode 3"),
    ("shape", r"observation of shape \(4,\) at step 5 of episode 3.*shape \(3,\)"),
    ("raise", "step raised RuntimeError: simulator exploded .*step 5 of episode 3"),
])
def test_a_misbehaving_environment_stops_training_naming_episode_and_step(tmp_path, fault, match):
    """Episode 3 falls in the warm-up (20 steps an episode); the checkpoint taken at 50 samplings stays."""
    agent = tiny_agent(faulty_task(fault, episode=3), run_dir=tmp_path / "run", warmup_steps=40)
    try:
        with pytest.raises(EnvironmentFaultError, match=match):
            agent.learn(200)
    finally:
        agent.close()
    assert not agent.ctx.run_dir.checkpoint_path.exists()  # the fault came before the first checkpoint


def test_a_fault_after_a_checkpoint_keeps_that_checkpoint_loadable(tmp_path):
    agent = tiny_agent(faulty_task("nan-obs", episode=8), run_dir=tmp_path / "run")
    try:
        with pytest.raises(EnvironmentFaultError, match="episode 8"):
            agent.learn(300)
        path = agent.ctx.run_dir.checkpoint_path
    finally:
        agent.close()
    saved = load_checkpoint(path)
    assert 50 <= saved["loop"]["env_steps"] < 8 * 20
    assert non_finite_entries(saved["learner"]) == []
    assert non_finite_entries(saved["buffer"]) == []


# -- a policy that goes non-finite ---------------------------------------------------------------------
def poison_after(agent: SIAC, updates: int, interrupt: bool) -> None:
    """From the ``updates``-th update on, the network's parameters are NaN (as a diverged update leaves
    them); with ``interrupt``, Ctrl-C is pressed right after that update."""
    learner, calls = agent.run.learner, [0]
    original = learner.update

    def update(*args):
        terms = original(*args)
        calls[0] += 1
        if calls[0] == updates:
            with torch.no_grad():
                for p in agent.net.parameters():
                    p.fill_(float("nan"))
            if interrupt:
                agent.run.session._interrupt._flag.set()
        return terms

    learner.update = update


def test_ctrl_c_after_a_nan_mid_round_keeps_the_last_good_checkpoint(tmp_path):
    agent = tiny_agent(run_dir=tmp_path / "run")
    try:
        agent.learn(164)  # checkpoints at 164 samplings (the end of a session)
        good = load_checkpoint(agent.ctx.run_dir.checkpoint_path)
        poison_after(agent, 3, interrupt=True)  # the 3rd update of the next round
        with pytest.raises(TrainingInterrupted, match="non-finite") as info:
            agent.learn(400)
    finally:
        agent.close()
    assert info.value.checkpoint == agent.ctx.run_dir.checkpoint_path
    kept = load_checkpoint(info.value.checkpoint)
    assert kept["loop"]["env_steps"] == good["loop"]["env_steps"] == 164
    assert non_finite_entries(kept["learner"]) == []
    resumed = SIAC.load(info.value.checkpoint, progress=False)  # the run can go on from it
    resumed.close()


def test_a_policy_gone_non_finite_stops_the_run_without_saving_it(tmp_path):
    agent = tiny_agent(run_dir=tmp_path / "run")
    try:
        agent.learn(164)
        poison_after(agent, 3, interrupt=False)
        with pytest.raises(NonFiniteLossError, match="env step"):
            agent.learn(400)
    finally:
        agent.close()
    kept = load_checkpoint(agent.ctx.run_dir.checkpoint_path)
    assert kept["loop"]["env_steps"] == 164 and non_finite_entries(kept["learner"]) == []


def test_a_non_finite_loss_stops_a_round_that_logs_no_row(tmp_path):
    """SAC with rounds of 25 after 64 warm-up samplings and a progress row only every 10,000: the round ending
    at 139 logs no row, and its non-finite loss still stops the run there, before the checkpoint due at 139."""
    from siac.algos.offpolicy_baselines.sac import SAC, preset

    config = preset("sac-b", hidden_sizes=(16, 16), warmup_steps=64, round_steps=25, iterations=10, batch_size=16,
                    buffer_size=2048, log_every=10_000)
    agent = SAC("Pendulum-v1", config, seed=0, eval_every=1000, eval_episodes=1, run_dir=tmp_path / "run",
                checkpoint_every=50, progress=False)
    learner, calls = agent.run.learner, [0]
    original = learner.metrics

    def metrics(terms):
        calls[0] += 1
        values = original(terms)
        return {**values, "critic": torch.tensor(float("nan"))} if calls[0] == 25 else values  # round 3 (139)

    learner.metrics = metrics
    try:
        with pytest.raises(NonFiniteLossError, match=r"round 3 \(env step 139"):
            agent.learn(400)
    finally:
        agent.close()
    assert load_checkpoint(agent.ctx.run_dir.checkpoint_path)["loop"]["env_steps"] == 89
    assert (tmp_path / "run" / "progress.csv").read_text().count("\n") == 1  # the header alone


def test_a_non_finite_action_or_reward_never_enters_the_buffer():
    agent = tiny_agent()
    try:
        agent.learn(64)
        run = agent.run
        transition = run.runner.step(np.zeros(1, dtype=np.float32))
        size, steps = len(run.buffer), run.state.env_steps
        with pytest.raises(NonFiniteStateError, match="non-finite action would enter the replay buffer at env step 65"):
            run.store(dataclasses.replace(transition, action=np.array([np.nan], dtype=np.float32)))
        with pytest.raises(NonFiniteStateError, match="non-finite reward"):
            run.store(dataclasses.replace(transition, reward=float("nan")))
        assert (len(run.buffer), run.state.env_steps) == (size, steps)
    finally:
        agent.close()


def test_ppo_stops_when_its_policy_goes_non_finite():
    from siac.algos.ppo.agent import PPO
    from siac.algos.ppo.config import PPOConfig

    agent = PPO("Pendulum-v1", PPOConfig(hidden_sizes=(16, 16), rollout_steps=64, batch_size=32, epochs=2), seed=0,
                eval_every=1000, eval_episodes=1, progress=False)
    try:
        with torch.no_grad():
            for p in agent.policy.parameters():
                p.fill_(float("nan"))
        with pytest.raises(NonFiniteStateError, match="episode 1"):
            agent.learn(64)
    finally:
        agent.close()


# -- files are data, never code ------------------------------------------------------------------------
EVIL = """import pathlib
pathlib.Path({marker!r}).write_text("ran")
import gymnasium
gymnasium.register("Env", entry_point="gymnasium.envs.classic_control.pendulum:PendulumEnv")
"""


def plant(tmp_path, monkeypatch, **task) -> tuple:
    """A real checkpoint whose task is replaced by ``task``, and beside it (on sys.path) ``evil_module.py``,
    which writes a marker file when imported."""
    marker = tmp_path / "marker"
    (tmp_path / "evil_module.py").write_text(EVIL.format(marker=str(marker)))
    monkeypatch.syspath_prepend(str(tmp_path))
    agent = tiny_agent()
    try:
        path = agent.save(tmp_path / "planted.pt")
    finally:
        agent.close()
    document = torch.load(path, weights_only=True)
    document["task"].update(task)
    torch.save(document, path)
    digest_path(path).unlink()  # a planted file comes without the digest of the file it replaces
    return path, marker


@pytest.mark.parametrize("task", [{"gym_id": "evil_module:Env", "name": "evil_module:Env"},
                                  {"gym_id": "evil_module:Env", "name": "Pendulum-v1"}])
def test_a_planted_checkpoint_cannot_make_load_or_eval_import_its_module(tmp_path, monkeypatch, capsys, task):
    import sys

    from siac.cli import main
    from siac.core.errors import EnvironmentSpecError

    path, marker = plant(tmp_path, monkeypatch, **task)
    with pytest.raises(EnvironmentSpecError, match="never imported"):
        SIAC.load(path, progress=False)
    assert main(["eval", str(path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "evil_module:Env" in err and "--env" in err
    assert not marker.exists() and "evil_module" not in sys.modules
    # The same checkpoint on an environment the user names loads (its weights are data).
    SIAC.load(path, env="Pendulum-v1", progress=False).close()
    assert not marker.exists()


def test_make_kwargs_from_a_file_must_be_plain_data(tmp_path, monkeypatch):
    from siac.core.errors import EnvironmentSpecError

    path, _ = plant(tmp_path, monkeypatch, make_kwargs={"g": torch.tensor(1.0)})
    with pytest.raises(EnvironmentSpecError, match=r"make_kwargs.g is a Tensor"):
        SIAC.load(path, progress=False)


def test_a_checkpoint_of_a_module_form_env_loads_once_the_user_has_imported_it(tmp_path):
    import tests.core._custom_env  # noqa: F401  (registers CustomEnv-v0)

    agent = SIAC("tests.core._custom_env:CustomEnv-v0", SIACConfig(**TINY), eval_every=1000, eval_episodes=1,
                 progress=False)
    try:
        path = agent.save(tmp_path / "custom.pt")
    finally:
        agent.close()
    SIAC.load(path, progress=False).close()


# -- SIGTERM -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("signals", [("SIGTERM",), ("SIGTERM", "SIGTERM"), ("SIGINT", "SIGTERM")])
def test_sigterm_is_handled_like_ctrl_c_and_never_stops_at_once(tmp_path, signals):
    """A repeated SIGTERM, or one after Ctrl-C, still stops at the next check with a checkpoint of where the
    run stands (only a second Ctrl-C interrupts mid-step)."""
    import os
    import signal

    agent = tiny_agent(run_dir=tmp_path / "run")
    learner, original = agent.run.learner, agent.run.learner.update
    calls = [0]

    def update(*args):
        calls[0] += 1
        if calls[0] == 3:
            for name in signals:
                os.kill(os.getpid(), getattr(signal, name))
        return original(*args)

    learner.update = update
    before = signal.getsignal(signal.SIGTERM)
    try:
        with pytest.raises(TrainingInterrupted, match="checkpoint saved") as info:
            agent.learn(400)
    finally:
        agent.close()
    assert signal.getsignal(signal.SIGTERM) == before
    saved = load_checkpoint(info.value.checkpoint)
    assert saved["loop"]["phase"] == "update" and saved["loop"]["round_update"] == 3


class Killed(BaseException):
    """Stands for SIGKILL: no handler of the session catches it, so nothing is saved."""


def test_a_checkpoint_taken_mid_round_and_resumed_twice_logs_its_round_once(tmp_path, monkeypatch):
    """Ctrl-C during the update phase of the round that ends at 164 saves a checkpoint at 164 samplings; the
    resumed run logs that round's row and evaluation at 164, then dies before its next checkpoint. Resumed from
    the same checkpoint again, it must drop them (they have the checkpoint's env_steps), not log them twice."""
    from siac.core import faults

    out = tmp_path / "run"

    def rarely_checkpointing() -> SIAC:
        return SIAC("Pendulum-v1", SIACConfig(**TINY), seed=0, eval_every=50, eval_episodes=1, run_dir=out,
                    checkpoint_every=1000, progress=False)

    agent = rarely_checkpointing()
    learner, original = agent.run.learner, agent.run.learner.update
    calls = [0]

    def update(*args):
        calls[0] += 1
        if calls[0] == 12:  # the 2nd of the 2nd round's 11 updates
            agent.run.session._interrupt._flag.set()
        return original(*args)

    learner.update = update
    with pytest.raises(TrainingInterrupted):
        agent.learn(400)
    agent.close()
    assert load_checkpoint(RunDirectory(out).checkpoint_path)["loop"]["env_steps"] == 164

    def die_at_the_next_round(phase, env_steps=None):
        if phase == "explore":
            raise Killed

    for kill in (True, False):
        with monkeypatch.context() as patch:
            if kill:
                patch.setattr(faults, "point", die_at_the_next_round)
            agent = rarely_checkpointing()
            try:
                if kill:
                    with pytest.raises(Killed):
                        agent.learn(264)
                    assert logged_steps(out, "progress.csv") == logged_steps(out, "evaluations.csv") == [114, 164]
                else:
                    agent.learn(264)
            finally:
                agent.close()
    assert logged_steps(out, "progress.csv") == logged_steps(out, "evaluations.csv") == [114, 164, 214, 264]


# -- bad command-line input ----------------------------------------------------------------------------
@pytest.mark.parametrize(("option", "match"), [
    (["--eval-episodes", "0"], "--eval-episodes must be a positive integer"),
    (["--eval-episodes", "-1"], "--eval-episodes must be a positive integer"),
    (["--seed", "-1"], "--seed must be an integer from 0"),
    (["--threads", "0"], "--threads must be a positive integer"),
    (["--device", "tpu"], "--device must be cpu, cuda"),
    (["--target", "nan"], "--target must be a finite number"),
    (["--target", "inf"], "--target must be a finite number"),
    (["--eval-every", "0"], "--eval-every must be a positive integer"),
    (["--total-steps", "0"], "--total-steps must be a positive integer"),
])
def test_a_bad_run_setting_is_one_line_and_exit_2_before_anything_is_built(tmp_path, monkeypatch, capsys, option,
                                                                           match):
    from siac.cli import main
    from siac.core import context

    def refuse(*args, **kwargs):
        raise AssertionError("an environment was built for an invalid input")

    monkeypatch.setattr(context, "make_env", refuse)
    assert main(["train", "--env", "Pendulum-v1", "--out", str(tmp_path / "run"), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("option", "match"), [(["--episodes", "0"], "--episodes must be at least 1"),
                                               (["--device", "tpu"], "--device must be cpu, cuda")])
def test_a_bad_eval_option_is_one_line_and_exit_2(tmp_path, capsys, option, match):
    from siac.cli import main

    assert main(["eval", str(tmp_path / "nothing.pt"), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err


def test_eval_episodes_0_in_the_python_api_is_an_error_not_the_default():
    from siac.core.errors import ConfigError

    with pytest.raises(ConfigError, match="eval_episodes must be at least 1"):
        SIAC("Pendulum-v1", SIACConfig(**TINY), eval_episodes=0, progress=False)


# -- corrupt checkpoints: every algorithm falls back to the previous one -------------------------------
OFF_POLICY = dict(warmup_steps=64, round_steps=50, iterations=5, batch_size=16, buffer_size=1024)
ON_POLICY = dict(hidden_sizes=(16, 16), rollout_steps=50, batch_size=25, epochs=2)
#: The env_steps of the rows of progress.csv and of evaluations.csv at the end.
OFF_POLICY_LOGS = ([114, 164, 214, 264, 314], [114, 214, 314])
ON_POLICY_LOGS = ([50, 100, 150, 200, 250, 300], [100, 200, 300])
#: algorithm -> (its overrides, the budget of the first session, of the resumed one, the logs at the end)
ALGORITHMS = {
    "siac": ({**OFF_POLICY, "width": 16, "mixed_exploration": False}, 264, 314, OFF_POLICY_LOGS),
    "iac": ({**OFF_POLICY, "width": 16}, 264, 314, OFF_POLICY_LOGS),
    "sac": ({**OFF_POLICY, "hidden_sizes": (16, 16), "log_every": 1}, 264, 314, OFF_POLICY_LOGS),
    "td3": ({**OFF_POLICY, "hidden_sizes": (16, 16), "log_every": 1}, 264, 314, OFF_POLICY_LOGS),
    "ppo": (ON_POLICY, 250, 300, ON_POLICY_LOGS),
    "a2c": (ON_POLICY, 250, 300, ON_POLICY_LOGS),
    # 64 warm-up samplings into its replay buffer, then rollouts of 50: its rows fall where the rounds' do
    "ipg": ({**ON_POLICY, "buffer_size": 1024, "warmup_steps": 64, "critic_iterations": 5}, 264, 314,
            OFF_POLICY_LOGS),
}


def flip_a_bit(path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x04
    path.write_bytes(bytes(data))


def logged_steps(run_dir, name: str) -> list[int]:
    with (run_dir / name).open() as handle:
        return [int(float(row["env_steps"])) for row in csv.DictReader(handle)]


@pytest.mark.parametrize("algo", list(ALGORITHMS))
def test_a_bit_flip_in_the_newest_checkpoint_resumes_from_the_previous_one(tmp_path, capsys, algo):
    """Checkpoints every 100 samplings: the run to 264 (250) keeps those at 264, 214 and 114 (250, 200, 100).
    With a bit of the newest flipped, the resumed run starts from the one before, says so in one line, and
    logs the rounds after it once."""
    from siac.run import RunSpec, train

    overrides, first, second, logs = ALGORITHMS[algo]
    out = tmp_path / "run"

    def spec(total: int) -> RunSpec:
        return RunSpec(env="Pendulum-v1", algo=algo, overrides=overrides, seed=100, total_steps=total, eval_every=100,
                       eval_episodes=1, checkpoint_every=100, progress=False, out=out)

    train(spec(first))
    run = RunDirectory(out)
    newest, previous = run.checkpoint_paths()[:2]
    resumed_at = load_checkpoint(previous)["clock"]["last_checkpoint_at"]
    assert resumed_at < first
    flip_a_bit(newest)
    capsys.readouterr()
    train(spec(second))
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning")]
    assert warnings == [f"warning: {newest} is corrupt: its SHA-256 differs from the one in last.pt.sha256; using "
                        f"the previous checkpoint {previous}, at {resumed_at:,} samplings; the rows logged after it "
                        f"are dropped"]
    # a row for each round (rollout), an evaluation every 100 samplings; the one that ended the first session
    # went with the samplings after the checkpoint resumed
    assert (logged_steps(out, "progress.csv"), logged_steps(out, "evaluations.csv")) == logs
    assert load_checkpoint(run.checkpoint_path)["clock"]["last_checkpoint_at"] == second


def test_when_no_checkpoint_is_intact_train_and_eval_say_so_in_one_line(tmp_path, capsys):
    from siac.cli import main

    out = tmp_path / "run"
    args = ["train", "--env", "Pendulum-v1", "--width", "16", "--warmup-steps", "64", "--round-steps", "50",
            "--iterations", "5", "--batch-size", "16", "--buffer-size", "1024", "--no-mixed-exploration",
            "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "50", "--no-progress", "--out",
            str(out)]
    assert main([*args, "--total-steps", "164"]) == 0
    paths = RunDirectory(out).checkpoint_paths()
    flip_a_bit(paths[0])
    capsys.readouterr()
    assert main(["eval", str(out), "--episodes", "1"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"warning: {paths[0]} is corrupt") and str(paths[1]) in err
    paths[1].write_bytes(paths[1].read_bytes()[:500])
    paths[2].unlink()
    for command in ([*args, "--total-steps", "214"], ["eval", str(out), "--episodes", "1"]):
        assert main(command) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err
        err = err.splitlines()[-1]
        assert err.startswith(f"error: {out} has no intact checkpoint: {paths[0]} is corrupt")
        assert f"{paths[1]} is corrupt" in err and f"no checkpoint at {paths[2]}" in err


# -- a full disk, a read-only one ----------------------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A real tmpfs of 2 MiB (skipped where this process may not mount one)."""
    import subprocess

    mount = tmp_path / "disk"
    mount.mkdir()
    try:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mount)], capture_output=True,
                              text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        pytest.skip(f"cannot run mount to make a small tmpfs: {exc}")
    if done.returncode != 0:
        pytest.skip(f"mounting a small tmpfs is not permitted here: {done.stderr.strip() or done.returncode}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], capture_output=True, timeout=30)


def fill(disk, leave: int) -> None:
    """Fill ``disk`` up to ``leave`` bytes with a file named filler."""
    stats = os.statvfs(disk)
    with (disk / "filler").open("wb") as handle:
        handle.write(b"\0" * max(stats.f_bavail * stats.f_frsize - leave, 0))


TINY_CLI = ["--env", "Pendulum-v1", "--width", "16", "--warmup-steps", "64", "--round-steps", "50", "--iterations",
            "5", "--batch-size", "16", "--buffer-size", "1024", "--no-mixed-exploration", "--eval-every", "100",
            "--eval-episodes", "1", "--checkpoint-every", "50", "--no-progress"]


def leftovers(directory) -> list:
    return sorted(p.name for p in directory.rglob(".*"))


def test_a_full_disk_stops_training_in_one_line_and_a_rerun_after_freeing_it_resumes(small_disk, capsys):
    from siac.cli import main

    out = small_disk / "run"
    assert main(["train", *TINY_CLI, "--total-steps", "164", "--out", str(out)]) == 0
    run = RunDirectory(out)
    newest = run.checkpoint_path
    fill(small_disk, leave=16 * 1024)  # room for the logs' rows, not for a checkpoint
    capsys.readouterr()
    assert main(["train", *TINY_CLI, "--total-steps", "314", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[-1] == (f"error: cannot write checkpoint {newest}: No space left on device (ENOSPC); the previous "
                       f"checkpoint {newest} is kept")
    assert not any("Traceback" in line or "unexpected pos" in line for line in err)
    assert leftovers(out) == []
    assert run.read_checkpoint(algo="siac").state["loop"]["env_steps"] == 164
    (small_disk / "filler").unlink()
    assert main(["train", *TINY_CLI, "--total-steps", "314", "--out", str(out)]) == 0
    assert logged_steps(out, "evaluations.csv") == [114, 164, 214, 314]  # 164: the end of the first session
    assert logged_steps(out, "progress.csv") == [114, 164, 214, 264, 314]


def test_a_disk_full_or_read_only_from_the_start_does_not_leave_a_directory_that_holds_no_run(small_disk, capsys):
    import subprocess

    from siac.cli import main

    out = small_disk / "run"
    fill(small_disk, leave=0)
    assert main(["train", *TINY_CLI, "--total-steps", "114", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err.startswith(f"error: cannot write {out}") and err.endswith("No space left on device (ENOSPC)")
    assert leftovers(small_disk) == []
    (small_disk / "filler").unlink()
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True, capture_output=True, timeout=30)
    assert main(["train", *TINY_CLI, "--total-steps", "114", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err.startswith(f"error: cannot write {out}") and err.endswith("Read-only file system (EROFS)")
    subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True, capture_output=True, timeout=30)
    assert main(["train", *TINY_CLI, "--total-steps", "114", "--out", str(out)]) == 0
    assert logged_steps(out, "evaluations.csv") == [114]


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES])
def test_a_checkpoint_that_cannot_be_written_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, code):
    """The same without a real disk: the checkpoint's file cannot be made (read-only, forbidden) or written (full)."""
    import tempfile

    from siac.cli import main

    out = tmp_path / "run"
    real_mkstemp = tempfile.mkstemp

    def refuse_checkpoints(*args, **kwargs):
        if kwargs.get("prefix", "").startswith(".incoming.pt"):
            raise OSError(code, os.strerror(code))
        return real_mkstemp(*args, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", refuse_checkpoints)
    assert main(["train", *TINY_CLI, "--total-steps", "164", "--out", str(out)]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert err == (f"error: cannot write checkpoint {out / 'checkpoints' / 'last.pt'}: {os.strerror(code)} "
                   f"({errno.errorcode[code]})")
    assert leftovers(out) == []


# -- every algorithm, and evaluation, on a misbehaving environment --------------------------------------
def tiny(algo: str, run_dir=None, env=None, **context):
    """A small agent of ``algo`` (a checkpoint every 50 samplings, an evaluation every 100)."""
    from siac.algos.iac import IACConfig
    from siac.algos.ipg.config import preset as ipg_preset
    from siac.algos.offpolicy_baselines import sac, td3
    from siac.algos.ppo import preset as ppo_preset
    from siac.algos.registry import get_algorithm

    off_policy = dict(warmup_steps=40, round_steps=50, iterations=5, batch_size=16, buffer_size=1024)
    configs = {
        "siac": lambda: SIACConfig(**{**TINY, "warmup_steps": 40}),
        "iac": lambda: IACConfig(width=16, **off_policy),
        "sac": lambda: sac.preset("sac-b", hidden_sizes=(16, 16), **off_policy),
        "td3": lambda: td3.preset("td3-b", hidden_sizes=(16, 16), **off_policy),
        "ppo": lambda: ppo_preset("ppo-b", hidden_sizes=(16, 16), rollout_steps=64, batch_size=32, epochs=2),
        "a2c": lambda: ppo_preset("a2c-b", hidden_sizes=(16, 16), rollout_steps=64, batch_size=32),
        "ipg": lambda: ipg_preset("ipg-b", hidden_sizes=(16, 16), rollout_steps=64, batch_size=32, buffer_size=1024,
                                  warmup_steps=40, epochs=1, critic_iterations=8),
    }
    settings = dict(seed=0, eval_every=100, eval_episodes=1, run_dir=run_dir, checkpoint_every=50, progress=False)
    return get_algorithm(algo).agent_class(env or "Pendulum-v1", configs[algo](), **{**settings, **context})


ALGOS = ["siac", "iac", "sac", "td3", "ppo", "a2c", "ipg"]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize(("fault", "match"), [
    ("nan-obs", "non-finite observation at step 5 of episode 3"),
    ("raise", "step raised RuntimeError: simulator exploded .*step 5 of episode 3"),
])
def test_every_algorithm_stops_on_a_misbehaving_environment_naming_episode_and_step(tmp_path, algo, fault, match):
    agent = tiny(algo, tmp_path / "run", faulty_task(fault, episode=3))
    try:
        with pytest.raises(EnvironmentFaultError, match=match):
            agent.learn(200)
    finally:
        agent.close()


@pytest.mark.parametrize("algo", ALGOS)
def test_every_algorithm_keeps_its_last_good_checkpoint_after_a_fault(tmp_path, algo):
    """A NaN reward in episode 8 (samplings 141-160); the checkpoint of 100 or more samplings before it loads."""
    agent = tiny(algo, tmp_path / "run", faulty_task("inf-reward", episode=8))
    try:
        with pytest.raises(EnvironmentFaultError, match="episode 8"):
            agent.learn(400)
        path = agent.ctx.run_dir.checkpoint_path
    finally:
        agent.close()
    saved = load_checkpoint(path)
    assert non_finite_entries(saved["learner"]) == []
    resumed = type(agent).load(path, progress=False)
    assert 50 <= resumed.env_steps <= 140
    resumed.close()


EVAL_FAULTY_ID = "ReliabilityFaultyInEvaluation-v0"
if EVAL_FAULTY_ID not in gymnasium.registry:  # faults in evaluation episode 2 (each evaluator env runs one episode)
    gymnasium.register(EVAL_FAULTY_ID, entry_point=FaultyEnv, kwargs={"fault": "nan-obs", "episode": 1, "at": 5})


@pytest.mark.parametrize(("fault", "match"), [
    ("nan-obs", "non-finite observation at step 5 of evaluation episode 1"),
    ("inf-reward", r"non-finite reward \(inf\) at step 5 of evaluation episode 1"),
    ("shape", r"observation of shape \(4,\) at step 5 of evaluation episode 1"),
    ("raise", "step raised RuntimeError: simulator exploded .*step 5 of evaluation episode 1"),
])
def test_an_evaluation_on_a_misbehaving_environment_names_the_episode_and_step(fault, match):
    from siac.core.evaluation import Evaluator

    with Evaluator(faulty_task(fault, episode=1), n_episodes=3, seed=0) as evaluator:
        with pytest.raises(EnvironmentFaultError, match=match):
            evaluator.evaluate(lambda obs: np.zeros((len(obs), 1), dtype=np.float32))


def test_siac_eval_on_a_misbehaving_environment_is_one_line_and_exit_2(tmp_path, capsys):
    from siac.cli import main

    agent = tiny("siac", env=faulty_task("none"))
    try:
        path = agent.save(tmp_path / "agent.pt")
    finally:
        agent.close()
    assert main(["eval", str(path), "--env", EVAL_FAULTY_ID, "--episodes", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "non-finite observation at step 5 of evaluation episode 1" in err


# -- a double Ctrl-C ends like one ------------------------------------------------------------------------
def interrupt_during_update(monkeypatch, times: int, at_update: int = 3) -> None:
    """SIGINT ``times`` times during SIAC's ``at_update``-th update (counting from the patch)."""
    import os
    import signal

    from siac.algos.siac.learner import SIACLearner

    original, calls = SIACLearner.update, [0]

    def update(self, *args):
        calls[0] += 1
        if calls[0] == at_update:
            for _ in range(times):
                os.kill(os.getpid(), signal.SIGINT)
        return original(self, *args)

    monkeypatch.setattr(SIACLearner, "update", update)


def test_a_second_ctrl_c_mid_step_keeps_the_last_checkpoint_with_one_line_and_exit_130(tmp_path, monkeypatch,
                                                                                      capsys):
    from siac.cli import main

    out = tmp_path / "run"
    args = ["train", "--env", "Pendulum-v1", "--out", str(out), "--preset", "l5-no-mixed", "--width", "16",
            "--warmup-steps", "64", "--round-steps", "50", "--iterations", "10", "--batch-size", "16",
            "--buffer-size", "1024", "--eval-episodes", "1", "--eval-every", "100", "--checkpoint-every", "50",
            "--no-progress"]
    assert main([*args, "--total-steps", "164"]) == 0
    good = load_checkpoint(out / "checkpoints" / "last.pt")
    capsys.readouterr()
    interrupt_during_update(monkeypatch, times=2)  # the second raises KeyboardInterrupt inside the update
    assert main([*args, "--total-steps", "400"]) == 130
    lines = [line for line in capsys.readouterr().err.splitlines() if line and not line.startswith("training ")]
    assert lines == [f"interrupted; interrupted again in the middle of a step; the last good checkpoint "
                     f"{out / 'checkpoints' / 'last.pt'} is kept"]
    kept = load_checkpoint(out / "checkpoints" / "last.pt")
    assert kept["loop"]["env_steps"] == good["loop"]["env_steps"] == 164


def test_a_second_ctrl_c_while_the_checkpoint_is_written_still_saves_it(tmp_path, monkeypatch):
    import os
    import signal

    agent = tiny_agent(run_dir=tmp_path / "run")
    original, saves = agent.save, []

    def save(*args, **kwargs):
        saves.append(1)
        if len(saves) == 1:
            os.kill(os.getpid(), signal.SIGINT)  # pressed again while the checkpoint of the first is written
        return original(*args, **kwargs)

    interrupt_during_update(monkeypatch, times=1)
    monkeypatch.setattr(agent, "save", save)
    try:
        with pytest.raises(TrainingInterrupted, match="checkpoint saved") as info:
            agent.learn(400)
    finally:
        agent.close()
    assert not info.value.mid_step
    assert load_checkpoint(info.value.checkpoint)["loop"]["phase"] == "update"


# -- bad input of the Python API ----------------------------------------------------------------------
class NoRenderModeEnv(FaultyEnv):
    """A custom environment whose constructor takes no render_mode (gymnasium.make accepts it)."""

    def __init__(self):
        super().__init__()


NO_RENDER_ID = "ReliabilityNoRenderMode-v0"
if NO_RENDER_ID not in gymnasium.registry:
    gymnasium.register(NO_RENDER_ID, entry_point=NoRenderModeEnv, max_episode_steps=20)


def test_an_environment_whose_constructor_takes_no_render_mode_trains_and_evaluates(tmp_path, capsys):
    from siac.cli import main

    out = tmp_path / "run"
    assert main(["train", "--env", NO_RENDER_ID, "--out", str(out), "--total-steps", "100", "--eval-every", "100",
                 "--preset", "l5-no-mixed", "--width", "16", "--warmup-steps", "64", "--round-steps", "50",
                 "--iterations", "5", "--batch-size", "16", "--buffer-size", "1024", "--eval-episodes", "1",
                 "--no-progress"]) == 0
    assert main(["eval", str(out), "--episodes", "2"]) == 0
    capsys.readouterr()
    # A video needs render_mode="rgb_array", which this constructor cannot take: one line.
    assert main(["eval", str(out), "--episodes", "1", "--video", str(tmp_path / "v.gif")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unexpected keyword argument 'render_mode'" in err


@pytest.mark.parametrize("algo", ALGOS)
def test_predict_names_what_is_wrong_with_an_observation(algo):
    from siac.core.errors import ObservationError

    agent = tiny(algo)
    try:
        assert agent.predict(np.zeros(3)).shape == (1,) and agent.predict(np.zeros((5, 3))).shape == (5, 1)
        with pytest.raises(ObservationError, match=r"shape \(\); this agent's environment has observations of "
                                                   r"shape \(3,\)"):
            agent.predict(0.0)
        with pytest.raises(ObservationError, match=r"shape \(4,\)"):
            agent.predict(np.zeros(4))
        with pytest.raises(ObservationError, match=r"non-finite observation \(nan at index \(1,\)\)"):
            agent.predict(np.array([0.0, np.nan, 0.0]))
        with pytest.raises(ObservationError, match="of numbers"):
            agent.predict("abc")
    finally:
        agent.close()


def test_a_config_may_be_a_dict_of_its_fields_and_anything_else_is_refused():
    from siac.algos.ppo import PPOConfig
    from siac.anchors.sb3 import SB3Agent
    from siac.core.errors import ConfigError

    agent = SIAC("Pendulum-v1", {**TINY, "helper_hidden_sizes": [16]}, eval_episodes=1, progress=False)
    try:
        assert agent.config == SIACConfig(**{**TINY, "helper_hidden_sizes": (16,)})
    finally:
        agent.close()
    with pytest.raises(ConfigError, match="unknown SIAC config fields: widht"):
        SIAC("Pendulum-v1", {"widht": 16}, progress=False)
    with pytest.raises(ConfigError, match="config must be a SIACConfig .* got PPOConfig"):
        SIAC("Pendulum-v1", PPOConfig(), progress=False)
    with pytest.raises(ConfigError, match="width must be an integer, got '16'"):
        SIAC("Pendulum-v1", {"width": "16"}, progress=False)
    with pytest.raises(ConfigError, match="dict is not the configuration of an SB3 anchor; give one of SB3SACConfig"):
        SB3Agent("Pendulum-v1", {}, progress=False)
    with pytest.raises(ConfigError, match="seed must be an integer from 0"):
        SIAC("Pendulum-v1", SIACConfig(**TINY), seed=-1, progress=False)


# -- the run directory on resume ----------------------------------------------------------------------
def test_resuming_with_a_smaller_total_steps_is_refused_and_config_yaml_kept(tmp_path, capsys):
    from siac.cli import main

    out = tmp_path / "run"
    args = ["train", "--env", "Pendulum-v1", "--out", str(out), "--preset", "l5-no-mixed", "--width", "16",
            "--warmup-steps", "64", "--round-steps", "50", "--iterations", "5", "--batch-size", "16",
            "--buffer-size", "1024", "--eval-episodes", "1", "--eval-every", "100", "--no-progress"]
    assert main([*args, "--total-steps", "200"]) == 0
    before = (out / "config.yaml").read_text()
    capsys.readouterr()
    assert main([*args, "--total-steps", "100"]) == 2
    err = capsys.readouterr().err.splitlines()[-1]
    assert "has done 200 samplings, more than --total-steps 100" in err and "--total-steps 200" in err
    assert (out / "config.yaml").read_text() == before
    assert main([*args, "--total-steps", "200"]) == 0  # the same budget resumes (nothing left to do)


def test_a_resumed_run_records_every_commit_it_ran_under(tmp_path, monkeypatch):
    """summary.json's commits: the code of each session, oldest first, a commit repeated by the next session
    once, a session killed before it wrote a summary included (its checkpoints carry the list); a run whose
    checkpoint and summary are from before commits were recorded counts the summary's one commit, and one
    whose checkpoint is from before and has no summary yet counts an unrecorded commit first."""
    import json

    from siac.cli import main
    from siac.core.checkpoint import save_checkpoint

    out = tmp_path / "run"
    args = ["train", "--env", "Pendulum-v1", "--out", str(out), "--preset", "l5-no-mixed", "--width", "16",
            "--warmup-steps", "64", "--round-steps", "50", "--iterations", "2", "--batch-size", "16",
            "--buffer-size", "1024", "--eval-episodes", "1", "--eval-every", "100", "--checkpoint-every", "50",
            "--no-progress"]
    summary_path = out / "summary.json"

    def session(commit: str, steps: int) -> int:
        monkeypatch.setattr("siac.core.session.git_commit", lambda: commit)
        return main([*args, "--total-steps", str(steps)])

    for commit, steps in (("aaa", 100), ("bbb", 200), ("bbb", 300)):
        assert session(commit, steps) == 0
    summary = json.loads(summary_path.read_text())
    assert (summary["commit"], summary["commits"], summary["total_env_steps"]) == ("bbb", ["aaa", "bbb"], 300)

    def killed_before_its_summary(self):
        raise Killed

    with monkeypatch.context() as patch:
        patch.setattr("siac.core.session.TrainingSession.finish", killed_before_its_summary)
        with pytest.raises(Killed):
            session("kkk", 400)
    assert json.loads(summary_path.read_text())["commits"] == ["aaa", "bbb"]  # the summary of 300
    assert session("ddd", 500) == 0
    summary = json.loads(summary_path.read_text())
    assert (summary["commits"], summary["total_env_steps"]) == (["aaa", "bbb", "kkk", "ddd"], 500)

    checkpoint = RunDirectory(out).checkpoint_path  # as both were written before commits were recorded
    document = load_checkpoint(checkpoint)
    document.pop("commits")
    save_checkpoint(document, checkpoint)
    summary.pop("commits")
    summary_path.write_text(json.dumps(summary))
    assert session("ccc", 600) == 0
    assert json.loads(summary_path.read_text())["commits"] == ["ddd", "ccc"]

    document = load_checkpoint(checkpoint)  # and a run killed before its first summary: no record at all
    document.pop("commits")
    save_checkpoint(document, checkpoint)
    summary_path.unlink()
    assert session("eee", 700) == 0
    assert json.loads(summary_path.read_text())["commits"] == ["unrecorded", "eee"]


def test_a_yaml_list_as_config_yaml_is_one_line(tmp_path, capsys):
    from siac.cli import main

    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text("- 1\n- 2\n")
    assert main(["train", "--env", "Pendulum-v1", "--out", str(out), "--total-steps", "100", "--no-progress",
                 "--preset", "l5-no-mixed", "--width", "16", "--buffer-size", "1024", "--batch-size", "16"]) == 2
    err = capsys.readouterr().err
    assert err.splitlines()[-1] == f"error: {out / 'config.yaml'} holds a YAML list, not the mapping of a run's " \
                                   "configuration" and "Traceback" not in err


@pytest.mark.parametrize(("algo", "option"), [
    ("siac", ["--buffer-size", str(10**13)]), ("siac", ["--width", str(10**7)]),
    ("siac", ["--helper-buffer-size", str(10**13)]), ("iac", ["--buffer-size", str(10**13)]),
    ("sac", ["--buffer-size", str(10**13)]), ("td3", ["--hidden-sizes", str(10**7), str(10**7)]),
    ("ppo", ["--rollout-steps", str(10**13)]), ("sb3-sac", ["--buffer-size", str(10**13)]),
])
def test_a_buffer_or_network_that_cannot_fit_in_memory_is_refused_before_anything_is_built(
        tmp_path, monkeypatch, capsys, algo, option):
    from siac.cli import main
    from siac.core import context

    def refuse(*args, **kwargs):
        raise AssertionError("an environment was built for an impossible size")

    monkeypatch.setattr(context, "make_env", refuse)
    assert main(["train", "--env", "Pendulum-v1", "--algo", algo, "--out", str(tmp_path / "run"), *option]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "GiB of memory of this machine" in err
