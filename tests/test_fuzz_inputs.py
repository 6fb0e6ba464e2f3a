"""Property-based fuzzing of ``siac train``'s command line and of every algorithm's configuration: an invalid
value is one ``error:`` line and exit status 2 (a :class:`ConfigError` in Python) and never reaches an
environment or network constructor; a valid one is accepted and reaches them. What is valid is stated in
tests/fuzzing.py, apart from the code that checks it. scripts/fuzz_cli.py runs the same property on 5,000
cases and records its statistics."""

from __future__ import annotations

import os

import gymnasium
import pytest
import torch
from hypothesis import HealthCheck, given, settings

from siac.cli import main
from siac.core.errors import ConfigError
from tests.fuzzing import ALGOS, Case, bench_cases, cases

# "ci" (CI=true): the same examples on every run; "dev": fresh ones each time.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("dev", deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")


class Reached(Exception):
    """Raised by the environment and network constructors: the input was accepted."""


@pytest.fixture
def constructors_refuse(monkeypatch):
    """gymnasium.make (every environment of the project is made through it) and torch.nn.Linear (every
    network, ours and Stable-Baselines3's) raise :class:`Reached`; torch's thread count is put back."""
    def reached(*args, **kwargs):
        raise Reached

    monkeypatch.setattr(gymnasium, "make", reached)
    monkeypatch.setattr(torch.nn.Linear, "__init__", reached)
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def check_cli(case: Case, out, capsys) -> None:
    """The property, for one case of ``siac train``."""
    argv = [*case.argv(), "--out", str(out)]
    try:
        code = main(argv)
    except Reached:
        assert case.valid, f"an invalid input reached a constructor: {argv}"
        return
    err = capsys.readouterr().err
    assert not case.valid, f"a valid input was refused: {argv}\n{err}"
    assert code == 2, (argv, err)
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err, (argv, err)
    assert not out.exists()


@settings(max_examples=250)
@given(case=cases())
def test_the_command_line_accepts_valid_input_and_refuses_invalid_input_in_one_line(case, tmp_path, capsys,
                                                                                   constructors_refuse):
    check_cli(case, tmp_path / "run", capsys)


@settings(max_examples=150)
@given(case=cases())
def test_every_algorithm_config_accepts_valid_values_and_refuses_invalid_ones(case):
    """The same values in Python: the config's validate() returns it or raises ConfigError, nothing else."""
    if not case.preset_valid:
        return
    try:
        case.config().validate()
    except ConfigError as exc:
        assert not case.config_valid, f"valid values were refused: {case.options}: {exc}"
        return
    assert case.config_valid, f"invalid values were accepted: {case.options}"


@pytest.mark.parametrize("algo", sorted(ALGOS))
def test_each_algorithm_refuses_a_non_finite_float(algo, tmp_path, capsys, constructors_refuse):
    """Every float option of every algorithm refuses nan and inf (the examples above draw them only now and
    then for each option)."""
    import dataclasses
    import typing

    from siac.algos.registry import ALGORITHMS
    from siac.core.configs import _alternatives, _field_types

    hints = _field_types(ALGORITHMS[algo].config_class)
    floats = [f.name for f in dataclasses.fields(ALGORITHMS[algo].config_class)
              if float in _alternatives(hints[f.name]) and typing.get_origin(hints[f.name]) is not typing.Annotated]
    assert floats
    for name in floats:
        for value in ("nan", "inf", "-inf"):
            argv = ["train", "--env", "Pendulum-v1", "--algo", algo, "--out", str(tmp_path / "run"),
                    "--" + name.replace("_", "-"), value]
            assert main(argv) == 2, argv
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{name} must be" in err, (argv, err)


def test_the_oracle_covers_every_algorithm_and_every_field():
    """A new algorithm or hyperparameter needs its valid and invalid values in tests/fuzzing.py."""
    import dataclasses

    from siac.algos.registry import ALGORITHMS
    from tests.fuzzing import FIELDS

    assert sorted(FIELDS) == sorted(ALGORITHMS)
    for name, entry in ALGORITHMS.items():
        fields = {f.name for f in dataclasses.fields(entry.config_class)} - {"base", "zoo_source"}  # set by presets
        assert fields == set(FIELDS[name]), name


@settings(max_examples=150)
@given(case=bench_cases())
def test_siac_bench_accepts_valid_input_and_refuses_invalid_input_in_one_line(case, tmp_path, capsys):
    """``siac bench --dry-run`` checks the grid and the driver's options as a bench would before its first run:
    a valid case lists its runs (exit 0), an invalid one is one ``error:`` line and exit 2; neither writes."""
    out = tmp_path / "grid"
    argv = [*case.argv(), "--out", str(out)]
    code = main(argv)
    captured = capsys.readouterr()
    if case.valid:
        assert code == 0, (argv, captured.err)
    else:
        assert code == 2, (argv, captured.out, captured.err)
        assert captured.err.count("\n") == 1 and captured.err.startswith("error: "), (argv, captured.err)
    assert not (out / "runs").exists()
