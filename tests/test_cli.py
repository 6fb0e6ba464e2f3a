"""CLI smoke runs and the one-line errors for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from siac.cli import main

TINY = ["--preset", "l5-no-mixed", "--width", "16", "--warmup-steps", "64", "--round-steps", "50", "--iterations", "5",
        "--batch-size", "16", "--buffer-size", "1024", "--eval-episodes", "1", "--no-progress"]


def test_train_eval_and_video(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--env", "Pendulum-v1", "--total-steps", "164", "--eval-every", "100",
                 "--out", str(out), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "Pendulum-v1 seed 0: target -400 not reached within 164 steps" in printed
    assert (out / "learning_curve.png").stat().st_size > 1000
    video = tmp_path / "episode.gif"
    assert main(["eval", str(out), "--episodes", "2", "--video", str(video)]) == 0
    assert "mean return" in capsys.readouterr().out
    assert video.stat().st_size > 0


def test_params_reports_table_v(capsys):
    assert main(["params", "--env", "LunarLanderContinuous-v3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    siac = report["siac"]
    assert siac["table_v"] == 676_352 and report["obs_shape"] == [8] and report["act_dim"] == 2
    assert abs(siac["total"] - siac["table_v"]) / siac["table_v"] < 0.005
    assert sum(siac["blocks"].values()) == siac["total"]
    assert main(["params", "--env", "BipedalWalker-v3"]) == 0
    assert "Table V" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["train", "--env", "NoSuchEnv-v0"], "unknown environment id"),
    (["train", "--env", "CartPole-v1"], "continuous Box action space"),
    (["train", "--env", "Pendulum-v1", "--width", "0"], "width"),
    (["train", "--env", "Pendulum-v1", "--tau", "1.5"], "tau must be in (0, 1)"),
    (["train", "--env", "Pendulum-v1", "--buffer-size", "10"], "buffer_size"),
    (["train", "--env", "Pendulum-v1", "--helper-fit-steps", "0"], "helper_epochs, helper_fit_steps"),
    (["train", "--env", "Pendulum-v1", "--preset", "nope"], "unknown preset"),
    (["train", "--env", "Pendulum-v1", "--device", "cuda"], "CUDA"),
    (["train", "--env", "no_such_module:Env-v0"], "no_such_module"),
])
def test_bad_input_gives_one_line_and_nonzero_exit(argv, message, tmp_path, capsys):
    import torch

    if "cuda" in argv and torch.cuda.is_available():
        pytest.skip("a GPU is present")
    code = main([argv[0], *TINY, "--out", str(tmp_path / "run"), "--total-steps", "100", *argv[1:]])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert "Traceback" not in err


def test_corrupt_checkpoint_and_different_run(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    assert main(["eval", str(bad)]) == 2
    assert "not a readable checkpoint" in capsys.readouterr().err
    out = tmp_path / "run"
    args = ["train", "--env", "Pendulum-v1", "--total-steps", "114", "--eval-every", "1000", "--out", str(out), *TINY]
    assert main(args) == 0
    assert main([*args, "--seed", "9"]) == 2
    assert "different run" in capsys.readouterr().err


def test_help_comes_from_the_config_docstrings():
    result = subprocess.run([sys.executable, "-m", "siac.cli", "train", "--help"], capture_output=True, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    assert result.returncode == 0
    assert "Rate tau of the critic-loss average" in result.stdout
    assert "--total-steps" in result.stdout and "--eval-every" in result.stdout


def test_seeds_train_in_one_process_with_a_directory_each(tmp_path, capsys):
    out = tmp_path / "group"
    assert main(["train", "--env", "Pendulum-v1", "--seeds", "3-4", "--total-steps", "164", "--eval-every", "1000",
                 "--out", str(out), *TINY]) == 0
    printed = capsys.readouterr().out
    assert "seed 3:" in printed and "seed 4:" in printed
    assert json.loads((out / "seed3" / "summary.json").read_text())["seed"] == 3
    assert json.loads((out / "seed4" / "summary.json").read_text())["seed"] == 4


@pytest.mark.parametrize("text, seeds", [("0-3", [0, 1, 2, 3]), ("0,4,7", [0, 4, 7]), ("0-1,9", [0, 1, 9])])
def test_parse_seeds(text, seeds):
    from siac.run import parse_seeds

    assert parse_seeds(text) == seeds


@pytest.mark.parametrize("text", ["3-1", "a", "1,1", ""])
def test_parse_seeds_refuses_nonsense(text):
    from siac.core.errors import UserError
    from siac.run import parse_seeds

    with pytest.raises(UserError):
        parse_seeds(text)


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """`siac envs | head -1`: the closed pipe ends the command with 141 (as a shell reports SIGPIPE) and no
    traceback."""
    child = subprocess.Popen([sys.executable, "-m", "siac.cli", "envs"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE)
    child.stdout.close()  # before the child writes: every write of its output meets a closed pipe
    _, stderr = child.communicate(timeout=120)
    assert child.returncode == 141, stderr.decode()
    assert b"Traceback" not in stderr and b"BrokenPipeError" not in stderr
