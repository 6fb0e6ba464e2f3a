"""Is a training round of this checkout as fast as one of an earlier commit? Both run in this one process.

    python benchmarks/round_ratio.py --before 3747c4d --repetitions 10 [--round-steps 500] [--json out.json]

The earlier commit's ``siac`` package is extracted with ``git archive`` into a temporary directory as
``siac_before`` (its absolute imports renamed), so that both versions train side by side: the same task
(LunarLanderContinuous), configuration (``l5-no-mixed`` with a fixed N = 128 and T = K = 500, or
``--round-steps``), seed and one torch thread; shorter rounds alternate more often, which matters on a
machine whose load changes. After an untimed warm-up and round each, the two agents train one round at a time in
alternation, and each round is timed from the start of ``learn`` to the end of its update phase (the
evaluation that ``learn`` ends with is left out). The ratio is the earlier commit's median round time over
this checkout's: at least 1 means this checkout is not slower. Not a test: it asserts nothing.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
ENV = "LunarLanderContinuous-v3"
SETTINGS = dict(batch_growth=False, batch_size=128, round_steps=500, iterations=500)


def import_before(commit: str, into: Path):
    """The ``siac`` package of ``commit``, importable as ``siac_before``."""
    archive = subprocess.run(["git", "archive", commit, "siac"], cwd=REPO, capture_output=True, check=True).stdout
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    package = into / "siac_before"
    (into / "siac").rename(package)
    for path in package.rglob("*.py"):
        text = path.read_text()
        path.write_text(re.sub(r"\b(from|import) siac\b", r"\1 siac_before", text))
    sys.path.insert(0, str(into))
    return importlib.import_module("siac_before")


def timed_agent(package, session_module) -> tuple[object, list[float]]:
    """A fresh agent of ``package`` and the list its sessions append each round's end time to."""
    marks: list[float] = []
    session_cls = session_module.TrainingSession
    original = session_cls.end_round

    def end_round(self, row, **postfix):
        marks.append(time.perf_counter())
        return original(self, row, **postfix)

    session_cls.end_round = end_round
    session_module.git_commit = lambda: None  # the same cost for both: no git call per learn()
    cfg = package.preset("l5-no-mixed", **SETTINGS)
    agent = package.SIAC(ENV, cfg, seed=100, eval_every=10**9, eval_episodes=1, progress=False)
    return agent, marks


def one_round(agent, marks: list[float]) -> float:
    start = time.perf_counter()
    agent.learn(agent.env_steps + SETTINGS["round_steps"])
    return marks[-1] - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--before", required=True, help="the earlier commit")
    parser.add_argument("--repetitions", type=int, default=10)
    parser.add_argument("--round-steps", type=int, default=SETTINGS["round_steps"], help="T = K of a round")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    SETTINGS.update(round_steps=args.round_steps, iterations=args.round_steps)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        before_pkg = import_before(args.before, Path(tmp))
        import siac
        import siac.core.session

        agents = {"before": timed_agent(before_pkg, importlib.import_module("siac_before.core.session")),
                  "after": timed_agent(siac, siac.core.session)}
        for agent, _ in agents.values():
            agent.learn(agent.config.warmup_steps + SETTINGS["round_steps"])  # warm-up and one round, untimed
        times: dict[str, list[float]] = {"before": [], "after": []}
        for rep in range(args.repetitions):
            order = ("before", "after") if rep % 2 == 0 else ("after", "before")
            for name in order:
                times[name].append(one_round(*agents[name]))
        for agent, _ in agents.values():
            agent.close()
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                            text=True).stdout.strip()
    medians = {name: statistics.median(t) for name, t in times.items()}
    result = {
        "before": args.before, "after": commit, "settings": {"env": ENV, "preset": "l5-no-mixed", **SETTINGS},
        "repetitions": args.repetitions, "round_s": times, "median_round_s": medians,
        "ratio_before_over_after": medians["before"] / medians["after"],
        "pairwise_ratios": [b / a for b, a in zip(times["before"], times["after"], strict=True)],
        "torch": torch.__version__, "threads": torch.get_num_threads(),
    }
    print(json.dumps({k: result[k] for k in ("before", "after", "median_round_s", "ratio_before_over_after")}))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
