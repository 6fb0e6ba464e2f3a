#!/usr/bin/env bash
# What the fast execution options cost in learning: LunarLanderContinuous, development seeds 100 and 101
# (never reported seeds), 150,000 samplings, the default update (fp32, eager) against bf16 autocast with
# torch.compile, each pair of seeds trained together in one process, the two processes side by side.
# Compilation alone reorders float32 arithmetic only (tests/algos/test_siac_execution.py), so bf16 is what
# can change learning. Unfinished runs resume.
#
#   bash benchmarks/execution_learning.sh          (about 2.2 h on a 2-core machine)
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
runs=${RUNS:-runs/execution}
steps=${TOTAL_STEPS:-150000}
mkdir -p "$runs"
common=(--env LunarLanderContinuous-v3 --preset l5 --seeds 100,101 --total-steps "$steps" --threads 1 --no-progress)
OMP_NUM_THREADS=1 siac train "${common[@]}" --out "$runs/fp32" > "$runs/fp32.log" 2>&1 &
OMP_NUM_THREADS=1 siac train "${common[@]}" --precision bf16 --compile-update --out "$runs/bf16-compiled" \
  > "$runs/bf16-compiled.log" 2>&1 &
wait
python -m siac.bench.compare --arm "bf16 + compile" "$runs"/bf16-compiled/seed{100,101} \
  --arm "fp32 eager" "$runs"/fp32/seed{100,101} --png "$runs/execution-learning.png" \
  --per-seed-png "$runs/execution-learning-per-seed.png" --markdown "$runs/execution-learning.md"
