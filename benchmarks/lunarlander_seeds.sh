#!/usr/bin/env bash
# Train (or resume) SIAC on LunarLanderContinuous for the reported seeds, two at a time (one per core),
# each to 300,000 samplings, then summarise them. Run directories go under $RUNS (default runs/ll).
#
#   bash benchmarks/lunarlander_seeds.sh [PRESET] [SEED ...]      e.g.  l5-no-mixed 0 1 2
#
# A run directory that already holds the same run resumes from its last checkpoint.
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
preset=${1:-l5-no-mixed}
[ $# -gt 0 ] && shift
if [ $# -gt 0 ]; then seeds=("$@"); else seeds=(0 1 2); fi
runs=${RUNS:-runs/ll}
mkdir -p "$runs"
running=0
for seed in "${seeds[@]}"; do
  out="$runs/$preset-s$seed"
  OMP_NUM_THREADS=1 siac train --env LunarLanderContinuous-v3 --preset "$preset" --seed "$seed" \
    --total-steps "${TOTAL_STEPS:-300000}" --threads 1 --no-progress --out "$out" > "$out.log" 2>&1 &
  running=$((running + 1))
  if [ "$running" -ge "${PARALLEL:-2}" ]; then wait -n; running=$((running - 1)); fi
done
wait
python -m siac.bench.summarize "${seeds[@]/#/$runs/$preset-s}" --label "SIAC $preset" \
  --png "$runs/$preset-curves.png" --markdown "$runs/$preset-summary.md"
