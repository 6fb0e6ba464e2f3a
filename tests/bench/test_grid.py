"""siac bench's grid: expansion from the command line and from YAML, and validation before any run starts."""

from __future__ import annotations

import io
from pathlib import Path

import pytest

from siac.bench.grid import Grid, spec_from_json, spec_to_json
from siac.bench.runner import record_grid
from siac.bench.store import Store
from siac.cli import main
from siac.core.errors import UserError


def test_cli_grid_expands_to_one_spec_per_arm_env_seed(tmp_path):
    grid = Grid.from_options("siac,ppo", "Pendulum-v1,MountainCarContinuous-v0", "0-2", 5000, eval_every=500)
    runs = grid.validate(tmp_path)
    assert len(runs) == 2 * 2 * 3
    assert [r.key for r in runs[:4]] == ["siac/Pendulum-v1/seed0", "siac/Pendulum-v1/seed1", "siac/Pendulum-v1/seed2",
                                         "siac/MountainCarContinuous-v0/seed0"]
    first = runs[0].spec
    assert (first.algo, first.preset, first.env, first.seed, first.total_steps, first.eval_every) == (
        "siac", "l5", "Pendulum-v1", 0, 5000, 500)
    assert first.out == tmp_path / "runs" / "siac" / "Pendulum-v1" / "seed0"
    assert first.threads == 1 and first.progress is False
    assert runs[-1].spec.algo == "ppo" and runs[-1].spec.preset == "ppo-b"
    assert spec_from_json(spec_to_json(first)) == first


def test_yaml_grid_with_presets_overrides_and_names(tmp_path):
    path = tmp_path / "grid.yaml"
    path.write_text("envs: [Pendulum-v1]\nseeds: [3, 5]\ntotal_steps: 4000\neval_episodes: 7\narms:\n"
                    "  - {algo: siac, preset: l5-no-mixed, overrides: {width: 16}}\n"
                    "  - {algo: ppo, preset: ppo-a, name: ppo-small, overrides: {hidden_sizes: [32, 32]}}\n")
    grid = Grid.from_yaml(path)
    runs = grid.validate(tmp_path / "g")
    assert [r.key for r in runs] == ["siac/Pendulum-v1/seed3", "siac/Pendulum-v1/seed5",
                                     "ppo-small/Pendulum-v1/seed3", "ppo-small/Pendulum-v1/seed5"]
    assert runs[0].spec.overrides == (("width", 16),) and runs[0].spec.config().width == 16
    assert runs[2].spec.config().hidden_sizes == (32, 32) and runs[2].spec.preset == "ppo-a"
    assert runs[2].spec.out == tmp_path / "g" / "runs" / "ppo-small" / "Pendulum-v1" / "seed3"
    assert all(r.spec.eval_episodes == 7 for r in runs)
    # the command line's values replace the file's
    assert Grid.from_yaml(path, seeds="0-3", total_steps=None).seeds == (0, 1, 2, 3)
    rebuilt = spec_from_json(spec_to_json(runs[2].spec))
    assert rebuilt == runs[2].spec and hash(rebuilt) == hash(runs[2].spec)


def test_seeds_per_process_groups_an_arms_seeds_per_task_in_order(tmp_path):
    document = {"envs": ["Pendulum-v1", "MountainCarContinuous-v0"], "seeds": "0-1", "total_steps": 4000,
                "arms": [{"algo": "siac", "seeds": [4, 0, 2, 3, 1], "seeds_per_process": 2}, {"algo": "ppo"}]}
    runs = Grid.from_dict(document).validate(tmp_path)
    groups = [(r.key, r.group) for r in runs if r.env == "Pendulum-v1"]
    assert groups == [("siac/Pendulum-v1/seed4", "siac/Pendulum-v1/seeds4,0"),
                      ("siac/Pendulum-v1/seed0", "siac/Pendulum-v1/seeds4,0"),
                      ("siac/Pendulum-v1/seed2", "siac/Pendulum-v1/seeds2,3"),
                      ("siac/Pendulum-v1/seed3", "siac/Pendulum-v1/seeds2,3"),
                      ("siac/Pendulum-v1/seed1", "siac/Pendulum-v1/seed1"),
                      ("ppo/Pendulum-v1/seed0", "ppo/Pendulum-v1/seed0"),
                      ("ppo/Pendulum-v1/seed1", "ppo/Pendulum-v1/seed1")]
    assert {r.group for r in runs if r.env != "Pendulum-v1" and r.arm == "siac"} == {
        "siac/MountainCarContinuous-v0/seeds4,0", "siac/MountainCarContinuous-v0/seeds2,3",
        "siac/MountainCarContinuous-v0/seed1"}
    assert runs[0].store_row() == (runs[0].key, "siac", "Pendulum-v1", 4, spec_to_json(runs[0].spec),
                                   str(runs[0].spec.out), "siac/Pendulum-v1/seeds4,0")
    # a grid that does not say seeds_per_process keeps the definition a store recorded before it existed
    plain = Grid.from_dict({**document, "arms": [{"algo": "siac"}]})
    assert "seeds_per_process" not in plain.definition_json()
    assert Grid.from_dict(document).definition()["arms"][0]["seeds_per_process"] == 2


@pytest.mark.parametrize("value", [0, -1, "2", 1.5, True, None])
def test_seeds_per_process_must_be_a_positive_integer(value):
    document = {"envs": ["Pendulum-v1"], "seeds": "0-1", "total_steps": 4000,
                "arms": [{"algo": "siac", "seeds_per_process": value}]}
    with pytest.raises(UserError, match=f"arm siac: seeds_per_process must be a positive integer, got {value!r}"):
        Grid.from_dict(document)


BASE = ["bench", "--envs", "Pendulum-v1", "--seeds", "0-1", "--total-steps", "5000"]


@pytest.mark.parametrize(("argv", "message"), [
    (["--algos", "siac,nope"], "unknown algorithm 'nope'"),
    (["--algos", "siac", "--envs", "NoSuchEnv-v9"], "task 'NoSuchEnv-v9'"),
    (["--algos", "siac", "--seeds", "3-1"], "--seeds '3-1'"),
    (["--algos", "siac", "--seeds", "a"], "--seeds 'a'"),
    (["--algos", "siac", "--total-steps", "500"], "below its warm-up of 1024"),
    (["--algos", "siac", "--workers", "0"], "--workers must be at least 1, got 0"),
    (["--algos", "siac", "--retries", "-1"], "--retries must be at least 0, got -1"),
    (["--algos", "siac", "--stale-after", "nan"], "--stale-after must be a positive number of seconds, got nan"),
    (["--algos", "siac", "--heartbeat", "0"], "--heartbeat must be a positive number of seconds, got 0.0"),
    (["--algos", "siac", "--heartbeat", "60", "--stale-after", "60"], "--stale-after (60.0 s) must be above"),
    (["--algos", "siac", "--workers", "0", "--dry-run"], "--workers must be at least 1, got 0"),
    (["--algos", "siac", "--address", "127.0.0.1:6379", "--dry-run"], "--address is the Ray cluster's"),
    (["--algos", "siac", "--backend", "ray", "--address", "nowhere", "--dry-run"], "--address 'nowhere'"),
    (["--algos", "siac", "--envs", "CartPole-v1"], "task 'CartPole-v1': SIAC needs a continuous Box action space"),
    (["--algos", "sac", "--total-steps", "500"], "arm sac: total_steps 500 is below its warm-up of 1024"),
    (["--algos", "siac", "--seeds", "1,1"], "give each seed once"),
    (["--algos", "siac", "--eval-every", "0"], "eval_every and checkpoint_every must be at least 1"),
    (["--algos", "siac", "--total-steps", "0"], "total_steps must be a positive integer"),
])
def test_bad_input_is_one_line_and_exit_2_before_any_run(tmp_path, capsys, argv, message):
    out = tmp_path / "grid"
    # later options replace earlier ones, so argv's --envs/--seeds/--total-steps win over BASE's
    assert main([*BASE, *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (out / "runs").exists()


def test_a_negative_target_with_an_exponent_is_a_number(tmp_path, capsys):
    argv = [*BASE, "--algos", "siac", "--target", "-1.5e2", "--dry-run", "--out", str(tmp_path / "grid")]
    assert main(argv) == 0, capsys.readouterr().err
    assert "target -150.0" in capsys.readouterr().out


def test_unknown_preset_and_hyperparameter_in_a_grid_file(tmp_path, capsys):
    path = tmp_path / "grid.yaml"
    path.write_text("envs: [Pendulum-v1]\nseeds: 0\ntotal_steps: 5000\narms: [{algo: siac, preset: l9}]\n")
    assert main(["bench", "--grid", str(path), "--out", str(tmp_path / "g")]) == 2
    assert "unknown preset 'l9'" in capsys.readouterr().err
    path.write_text("envs: [Pendulum-v1]\nseeds: 0\ntotal_steps: 5000\narms: [{algo: siac, overrides: {wdth: 3}}]\n")
    assert main(["bench", "--grid", str(path), "--out", str(tmp_path / "g")]) == 2
    assert "unknown siac hyperparameter(s): wdth" in capsys.readouterr().err


def test_malformed_seeds_in_a_grid_file(tmp_path, capsys):
    path = tmp_path / "grid.yaml"
    path.write_text("envs: [Pendulum-v1]\nseeds: [0, a]\ntotal_steps: 5000\narms: [{algo: siac}]\n")
    assert main(["bench", "--grid", str(path), "--out", str(tmp_path / "g")]) == 2
    assert "seeds [0, 'a']: expected a list of integers" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()



@pytest.mark.parametrize(("text", "where"), [
    ("arms: [\n  {algo: siac\n", "expected ',' or '}', but got '<stream end>' at line 3, column 1"),
    ("envs: [Pendulum-v1]\nseeds: 0: 1\n", "mapping values are not allowed here at line 2, column 9"),
])
def test_a_grid_file_that_is_not_yaml_is_one_line_saying_where(tmp_path, capsys, text, where):
    path = tmp_path / "grid.yaml"
    path.write_text(text)
    assert main(["bench", "--grid", str(path), "--out", str(tmp_path / "g"), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: --grid {path}: not valid YAML: {where}", err


def test_a_directory_holding_another_grid_is_refused(tmp_path, capsys):
    out = tmp_path / "grid"
    grid = Grid.from_options("siac", "Pendulum-v1", "0-1", 5000)
    with Store(out, create=True) as store:
        store.initialise(grid.definition_json(), [])
    assert main([*BASE, "--algos", "siac", "--total-steps", "6000", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "holds a different grid (differs in: total_steps)" in err and not Path(out / "runs").exists()


def test_an_arm_s_seeds_replace_the_grid_s_and_other_grids_keep_their_definition(tmp_path):
    path = tmp_path / "grid.yaml"
    path.write_text("envs: [Pendulum-v1]\nseeds: 0-1\ntotal_steps: 4000\narms:\n"
                    "  - {algo: siac, seeds: 0-3}\n  - {algo: ppo}\n")
    grid = Grid.from_yaml(path, seeds="5")
    assert [r.key for r in grid.validate(tmp_path / "g")] == [
        "siac/Pendulum-v1/seed0", "siac/Pendulum-v1/seed1", "siac/Pendulum-v1/seed2", "siac/Pendulum-v1/seed3",
        "ppo/Pendulum-v1/seed5"]
    arms = grid.definition()["arms"]
    assert arms[0]["seeds"] == [0, 1, 2, 3] and "seeds" not in arms[1]
    path.write_text("envs: [Pendulum-v1]\nseeds: 0\ntotal_steps: 4000\narms: [{algo: siac, seeds: 2-1}]\n")
    with pytest.raises(UserError, match=r"arm siac: --seeds '2-1'"):
        Grid.from_yaml(path)


def test_dry_run_lists_the_runs_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "grid"
    assert main([*BASE, "--algos", "siac,ppo", "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "(new directory): 4 runs of 5,000 samplings" in text and "ppo (ppo-b) seeds 0,1" in text
    assert "siac/Pendulum-v1/seed1" in text and str(out / "runs" / "ppo" / "Pendulum-v1" / "seed0") in text
    assert not out.exists()
    recorded = Grid.from_options("siac", "Pendulum-v1", "0-1", 5000)
    with Store(out, create=True) as store:
        store.initialise(recorded.definition_json(), [r.store_row() for r in recorded.runs(out.resolve())])
        before = store.rows()
    assert main([*BASE, "--algos", "siac,ppo", "--out", str(out), "--dry-run"]) == 0
    assert "(grows the grid recorded there by 2 runs): 4 runs" in capsys.readouterr().out
    assert main([*BASE, "--algos", "siac", "--seeds", "0", "--out", str(out), "--dry-run"]) == 2
    assert "its run siac/Pendulum-v1/seed1 is not in the new one" in capsys.readouterr().err
    with Store(out) as store:
        assert store.rows() == before and store.definition() == recorded.definition()


def _grid(arm: str, seeds: str = "0-1", total_steps: int = 5000) -> Grid:
    """A one-task grid of one arm, ``algo:preset[:seeds_per_process]``."""
    algo, preset, *together = arm.split(":")
    return Grid.from_dict({"envs": ["Pendulum-v1"], "seeds": seeds, "total_steps": total_steps,
                           "arms": [{"algo": algo, "preset": preset, "seeds_per_process": int(*together or [1])}]})


def _record(out: Path, grid: Grid) -> list[str]:
    with Store(out, create=True) as store:
        return store.initialise(grid.definition_json(), [r.store_row() for r in grid.runs(out)])


def test_a_grid_grows_by_arms_tasks_and_seeds_keeping_its_recorded_runs(tmp_path):
    _record(tmp_path, _grid("siac:l5"))
    with Store(tmp_path) as store:
        (row,) = store.claim(600, 2)[:1]
        store.start(row.key, row.pid, 4242)
        store.finish(row.key, 4242, {"final": 1.0}, 12.0)
        before = {r.key: r for r in store.rows()}
    grown = Grid.from_dict({"envs": ["Pendulum-v1", "MountainCarContinuous-v0"], "seeds": "0-2",
                            "total_steps": 5000, "arms": [{"algo": "siac", "preset": "l5"}, {"algo": "ppo"}]})
    said = io.StringIO()
    with Store(tmp_path) as store:
        record_grid(store, grown, grown.runs(tmp_path), said)
        added = [r.key for r in store.rows() if r.key not in before]
    assert added == [r.key for r in grown.runs(tmp_path) if r.key not in before] and len(added) == 12 - 2
    assert said.getvalue() == (f"grid {tmp_path}: grows by 10 runs ({', '.join(added)}); the runs recorded there "
                               "are kept\n")
    with Store(tmp_path) as store:
        rows = {r.key: r for r in store.rows()}
        assert store.definition() == grown.definition()
    assert all(rows[key] == row for key, row in before.items())  # the finished run and its summary untouched
    assert rows["siac/Pendulum-v1/seed0"].summary == {"final": 1.0}
    assert {rows[key].status for key in added} == {"pending"}
    assert _record(tmp_path, grown) == []  # the same grid again: nothing to add


@pytest.mark.parametrize(("grown", "why"), [
    (_grid("siac:l5", total_steps=6000), "differs in: total_steps); a grid can gain arms, tasks and seeds, but "
                                         "not change its total_steps"),
    (_grid("siac:l5", seeds="0"), "differs in: seeds); its run siac/Pendulum-v1/seed1 is not in the new one"),
    (_grid("siac:l4"), "differs in: arms); its run siac/Pendulum-v1/seed0 would change in preset"),
    (_grid("siac:l5:2", seeds="0-2"), "differs in: arms, seeds); its run siac/Pendulum-v1/seed0 would train in "
                                      "the group siac/Pendulum-v1/seeds0,1 instead of siac/Pendulum-v1/seed0"),
])
def test_a_grid_that_would_change_a_recorded_run_is_another_grid(tmp_path, grown, why):
    _record(tmp_path, _grid("siac:l5"))
    with Store(tmp_path) as store:
        before = store.rows(), store.definition()
    with pytest.raises(UserError, match="holds a different grid") as error:
        _record(tmp_path, grown)
    assert why in str(error.value) and str(error.value).endswith("; choose another --out")
    with Store(tmp_path) as store:
        assert (store.rows(), store.definition()) == before
