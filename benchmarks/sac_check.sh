#!/usr/bin/env bash
# Is either SAC broken? Our SAC (preset zoo-lunarlander) against Stable-Baselines3's SAC through the anchor
# adapter (preset zoo), both with rl-baselines3-zoo's LunarLanderContinuous settings (their learning rate
# decays over the zoo's 500,000 samplings in both arms), development seeds 100-103, 150,000 samplings,
# 100-episode evaluations every 10,000, the same evaluator. Our four seeds train together in one process;
# SB3's one after another. The criterion is fixed in docs/results.md ("Our SAC against Stable-Baselines3's").
# Unfinished runs resume from their checkpoints; finished ones are only read. Needs the anchors extra.
#
#   bash benchmarks/sac_check.sh                 both arms side by side, then the comparison
#   bash benchmarks/sac_check.sh ours [SEEDS]    our seeds only, batched in one process (default 100-103;
#                                                a part such as 100,101 trains and resumes on its own)
#   bash benchmarks/sac_check.sh sb3 [SEED ...]  SB3's seeds only, one after another (default 100-103)
#   bash benchmarks/sac_check.sh compare         the comparison of finished runs only
#
# Cost, one thread each on a 2-core AMD EPYC machine with one other run beside it (commit e0948a7): a part of
# two of our seeds took 2.1-2.2 hours, one SB3 seed 0.75-0.8 hours; each part resumes where it stopped.
set -euo pipefail
cd "$(dirname "$0")/.."
. "${VENV:-.venv}/bin/activate"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
runs=${RUNS:-runs/sac-check}
steps=${TOTAL_STEPS:-150000}
mkdir -p "$runs"
common=(--env LunarLanderContinuous-v3 --total-steps "$steps" --threads 1 --no-progress)

ours() {
  local part=${1:-100-103}
  OMP_NUM_THREADS=1 siac train --algo sac --preset zoo-lunarlander --seeds "$part" "${common[@]}" \
    --out "$runs/ours" >> "$runs/ours-$part.log" 2>&1
}
sb3() {
  local seeds=("$@")
  [ "${#seeds[@]}" -gt 0 ] || seeds=(100 101 102 103)
  for seed in "${seeds[@]}"; do
    OMP_NUM_THREADS=1 siac train --algo sb3-sac --preset zoo --seed "$seed" "${common[@]}" \
      --out "$runs/sb3/seed$seed" >> "$runs/sb3-seed$seed.log" 2>&1
  done
}
compare() {
  python -m siac.bench.compare --arm "our SAC (zoo)" "$runs"/ours/seed{100,101,102,103} \
    --arm "SB3 SAC (zoo)" "$runs"/sb3/seed{100,101,102,103} --png "$runs/sac-check.png" \
    --per-seed-png "$runs/sac-check-per-seed.png" --markdown "$runs/sac-check.md"
}

case "${1:-all}" in
  all) ours & sb3 & wait; compare ;;
  ours) ours "${2:-}" ;;
  sb3) shift; sb3 "$@" ;;
  compare) compare ;;
  *) echo "usage: bash benchmarks/sac_check.sh [ours [SEEDS] | sb3 [SEED ...] | compare]" >&2; exit 2 ;;
esac
