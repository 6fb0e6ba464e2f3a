#!/usr/bin/env bash
# What the fast execution options cost in learning: LunarLanderContinuous, development seeds 100-103 (never
# reported seeds), 150,000 samplings, the default update (fp32, eager) against bf16 autocast with
# torch.compile. Each arm trains seeds 100 and 101 together in one process, then 102 and 103 each alone; the
# two arms run side by side. Compilation alone reorders float32 arithmetic only
# (tests/algos/test_siac_execution.py), so bf16 is what can change learning. Unfinished runs resume, and a
# finished one is only reopened.
#
#   bash benchmarks/execution_learning.sh          (about 3.5 h on a 2-core machine)
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
runs=${RUNS:-runs/execution}
steps=${TOTAL_STEPS:-150000}
mkdir -p "$runs"
common=(--env LunarLanderContinuous-v3 --preset l5 --total-steps "$steps" --threads 1 --no-progress)

train_arm() {  # NAME [OPTIONS...]
  local name=$1 seeds
  shift
  for seeds in 100,101 102 103; do
    OMP_NUM_THREADS=1 siac train "${common[@]}" --seeds "$seeds" "$@" --out "$runs/$name" >> "$runs/$name.log" 2>&1
  done
}

train_arm fp32 &
train_arm bf16-compiled --precision bf16 --compile-update &
wait
python -m siac.bench.compare --arm "bf16 + compile" "$runs"/bf16-compiled/seed{100,101,102,103} \
  --arm "fp32 eager" "$runs"/fp32/seed{100,101,102,103} --png "$runs/execution-learning.png" \
  --per-seed-png "$runs/execution-learning-per-seed.png" --markdown "$runs/execution-learning.md"
