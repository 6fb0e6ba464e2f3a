#!/usr/bin/env bash
# The contribution of mixed exploration: L5 against l5-no-mixed on LunarLanderContinuous, seeds 0-2 each
# (300,000 samplings, two runs at a time), then the comparison: sample complexity to 200 per arm with
# bootstrap confidence intervals, their difference, the detectable difference, the helper's usage, and
# both arms' learning curves (mean ± std, and one panel per seed). Unfinished runs resume; finished ones are
# only read.
#
#   bash benchmarks/mixed_exploration.sh            (about 15 core-hours on a 2-core machine)
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${RUNS:-runs/ll}
bash benchmarks/lunarlander_seeds.sh l5-no-mixed 0 1 2
bash benchmarks/lunarlander_seeds.sh l5 0 1 2
. .venv/bin/activate
python -m siac.bench.compare --arm L5 "$runs"/l5-s{0,1,2} --arm l5-no-mixed "$runs"/l5-no-mixed-s{0,1,2} \
  --png "$runs/mixed-exploration.png" \
  --per-seed-png "$runs/mixed-exploration-per-seed.png" --markdown "$runs/mixed-exploration.md"
