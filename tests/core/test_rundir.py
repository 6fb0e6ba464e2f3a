import pytest

from siac.core.errors import RunDirectoryError
from siac.core.rundir import CsvLog, RunDirectory, sample_complexity


def test_csv_log_truncates_after_a_resume_point(tmp_path):
    log = CsvLog(tmp_path / "p.csv", ["env_steps", "x"])
    for step in (100, 200, 300):
        log.append({"env_steps": step, "x": step / 100})
    log.truncate_after(200)
    assert [r["env_steps"] for r in log.rows()] == ["100", "200"]


def test_csv_log_migrates_an_older_header(tmp_path):
    path = tmp_path / "p.csv"
    path.write_text("env_steps,old,x\n100,7,1.0\n")
    log = CsvLog(path, ["env_steps", "x", "new"])
    log.append({"env_steps": 200, "x": 2.0, "new": 5})
    assert path.read_text().splitlines() == ["env_steps,x,new", "100,1.0,", "200,2.0,5"]


def test_prepare_resumes_same_run_and_refuses_another(tmp_path):
    run = RunDirectory(tmp_path / "run")
    config = {"algo": "siac", "seed": 0, "total_steps": 100}
    assert run.prepare(config) is False
    # a longer budget is the same run; no checkpoint yet, so nothing to resume
    assert run.prepare({**config, "total_steps": 500}) is False
    run.checkpoint_path.parent.mkdir()
    run.checkpoint_path.write_bytes(b"x")
    assert run.prepare(config) is True
    with pytest.raises(RunDirectoryError, match="differs in: seed"):
        run.prepare({**config, "seed": 1})


def test_options_added_later_do_not_make_another_run(tmp_path):
    run = RunDirectory(tmp_path / "run")
    run.prepare({"algo": "siac", "siac": {"lr": 1e-4}})
    assert run.prepare({"algo": "siac", "siac": {"lr": 1e-4, "new_option": 3}}) is False
    with pytest.raises(RunDirectoryError, match=r"siac\.lr"):
        run.prepare({"algo": "siac", "siac": {"lr": 2e-4, "new_option": 3}})


def test_sample_complexity_is_the_first_evaluation_at_target():
    rows = [{"env_steps": "1000", "mean_return": "150"}, {"env_steps": "2000", "mean_return": "205"},
            {"env_steps": "3000", "mean_return": "190"}]
    assert sample_complexity(rows, 200) == 2000
    assert sample_complexity(rows, 300) is None
    assert sample_complexity(rows, None) is None
