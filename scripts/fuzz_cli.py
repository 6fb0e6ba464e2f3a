"""Fuzz ``siac train``'s command line with hypothesis: 5,000 cases (tests/fuzzing.py) across every algorithm,
valid and invalid values of every option, in this process. An invalid case must print one ``error:`` line and
return 2 without reaching an environment or network constructor (gymnasium.make and torch.nn.Linear raise a
sentinel here); a valid case must reach one. Writes the statistics (cases per algorithm, valid and invalid
counts, failures, time) to benchmarks/results/reliability/fuzz-stats.json.

    python scripts/fuzz_cli.py [--examples 5000] [--seed 0] [--out benchmarks/results/reliability/fuzz-stats.json]

With ``--command bench`` it fuzzes ``siac bench --dry-run`` instead (grids, protocol and driver options,
backends): a valid case must list its runs and exit 0, an invalid one print one ``error:`` line and exit 2,
neither write a run; the statistics go to benchmarks/results/reliability/fuzz-bench-stats.json.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import gymnasium  # noqa: E402
import hypothesis  # noqa: E402
import torch  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402

from siac.cli import main as cli  # noqa: E402
from tests.fuzzing import BenchCase, Case, bench_cases, cases  # noqa: E402


class Reached(Exception):
    pass


def _reached(*args, **kwargs):
    raise Reached


def outcome(case: Case, out: Path) -> str | None:
    """None if the property holds for ``case``, else what went wrong."""
    argv = [*case.argv(), "--out", str(out)]
    err = io.StringIO()
    threads = torch.get_num_threads()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = cli(argv)
    except Reached:
        return None if case.valid else f"an invalid input reached a constructor: {argv}"
    except BaseException as exc:  # noqa: BLE001 - any other exception is what the fuzzing looks for
        return f"{type(exc).__name__}: {exc} for {argv}"
    finally:
        torch.set_num_threads(threads)
    text = err.getvalue()
    if case.valid:
        return f"a valid input was refused: {argv}: {text.strip()}"
    if code != 2 or text.count("\n") != 1 or not text.startswith("error: ") or out.exists():
        return f"exit {code}, stderr {text!r} for {argv}"
    return None


def bench_outcome(case: BenchCase, out: Path) -> str | None:
    """None if the property holds for the ``siac bench`` case, else what went wrong."""
    argv = [*case.argv(), "--out", str(out)]
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = cli(argv)
    except BaseException as exc:  # noqa: BLE001 - any exception is what the fuzzing looks for
        return f"{type(exc).__name__}: {exc} for {argv}"
    text = err.getvalue()
    if (out / "runs").exists():
        return f"a dry run wrote runs: {argv}"
    if case.valid:
        return None if code == 0 else f"a valid input was refused: {argv}: {text.strip()}"
    if code != 2 or text.count("\n") != 1 or not text.startswith("error: "):
        return f"exit {code}, stderr {text!r} for {argv}"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0, help="hypothesis's seed (the cases are reproducible)")
    parser.add_argument("--command", choices=["train", "bench"], default="train", help="the command fuzzed")
    parser.add_argument("--out", type=Path, help="the statistics file (default: benchmarks/results/reliability/"
                        "fuzz-stats.json, or fuzz-bench-stats.json for bench)")
    args = parser.parse_args(argv)
    if args.out is None:
        name = "fuzz-stats.json" if args.command == "train" else "fuzz-bench-stats.json"
        args.out = REPO / "benchmarks" / "results" / "reliability" / name

    per_algo: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    failures: list[str] = []
    if args.command == "train":  # a bench's dry run builds each task's environment to check its spaces
        gymnasium.make = _reached
        torch.nn.Linear.__init__ = _reached
    scratch = Path(tempfile.mkdtemp(prefix="siac-fuzz-"))

    strategy, check, out = ((cases(), outcome, scratch / "run") if args.command == "train"
                            else (bench_cases(), bench_outcome, scratch / "grid"))

    @hypothesis.seed(args.seed)
    @settings(max_examples=args.examples, deadline=None, database=None, derandomize=False,
              suppress_health_check=list(HealthCheck), phases=[hypothesis.Phase.generate])
    @given(case=strategy)
    def run(case: Case | BenchCase) -> None:
        counts = per_algo[getattr(case, "algo", "bench")]
        counts["valid" if case.valid else "invalid"] += 1
        problem = check(case, out)
        if problem is not None:
            counts["failures"] += 1
            failures.append(problem)

    started = time.perf_counter()
    run()
    seconds = time.perf_counter() - started
    total = collections.Counter()
    for counts in per_algo.values():
        total.update(counts)
    stats = {
        "command": f"python scripts/fuzz_cli.py --examples {args.examples} --seed {args.seed}"
                   + ("" if args.command == "train" else " --command bench"),
        "examples": sum(total[k] for k in ("valid", "invalid")), "valid": total["valid"],
        "invalid": total["invalid"], "failures": total["failures"], "seconds": round(seconds, 1),
        "per_algorithm": {a: {k: per_algo[a][k] for k in ("valid", "invalid", "failures")} for a in sorted(per_algo)},
        "failure_messages": failures[:50],
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "hypothesis": hypothesis.__version__},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(stats, indent=2) + "\n")
    print(json.dumps({k: v for k, v in stats.items() if k != "failure_messages"}, indent=2))
    for message in failures[:20]:
        print("FAILURE:", message, file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
