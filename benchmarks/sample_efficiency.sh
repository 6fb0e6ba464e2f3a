#!/usr/bin/env bash
# What SIAC's sample efficiency depends on: the screen of docs/sample-efficiency.md. Each arm changes the
# paper's settings (preset l5) in one or a few places and trains development seeds 100 and 101 together in
# one process to 100,000 samplings on LunarLanderContinuous (100-episode evaluations every 10,000), beside
# the existing fp32 l5 runs of those seeds (benchmarks/results/execution/fp32). Unfinished runs resume from
# their checkpoints; a finished one is only reopened.
#
#   bash benchmarks/sample_efficiency.sh ARM [ARM...]     (about 1.5 h per arm on one core)
#   bash benchmarks/sample_efficiency.sh list
#
# SEEDS=100 and SEEDS=101 train the seeds of an arm in two processes instead (each part logs to
# <arm>-<seeds>.log and must be resumed as the same part), and COMPILE=1 compiles the update
# (--compile-update, float32: the eager update to rounding). One compiled seed per process and core trains
# faster than two eager seeds batched in one: about 50 samplings/s against 2 x 16 on the 2-core VM.
#
# The confirmation trains a committed candidate preset, and l5 beside it, on fresh development seeds
# 104-107 to 150,000 samplings under the same protocol, into runs/sample-efficiency/confirm/<preset>/:
#
#   bash benchmarks/sample_efficiency.sh confirm PRESET [SEEDS]    (SEEDS: 104-107, or a part such as 104,105)
#
# A part of the seeds trains in its own process (the parts resume separately); the seeds of a preset must
# be split the same way every time they are resumed. The confirmation compiles the update
# (--compile-update: float32, the eager update to rounding), both presets alike.
set -euo pipefail
cd "$(dirname "$0")/.."
. "${VENV:-.venv}/bin/activate"
# This checkout's code, also when it is a worktree pinned at a commit that uses another checkout's .venv.
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
runs=${RUNS:-runs/sample-efficiency}
steps=${TOTAL_STEPS:-100000}
seeds=${SEEDS:-100,101}

arm_options() {  # ARM -> the options that differ from l5
  case "$1" in
    neg-dim) echo "--target-entropy neg-dim" ;;                        # hypothesis 1
    eta-2e-8) echo "--polyak 0.00390625" ;;                              # hypothesis 2: eta = 2^-8
    lr-7.3e-4) echo "--lr 0.00073" ;;                                    # hypothesis 3
    reward-half) echo "--reward-scale 0.5" ;;                            # hypothesis 4
    kappa-0.2) echo "--kappa 0.2" ;;                                     # hypothesis 8
    sac-like) echo "--target-entropy neg-dim --polyak 0.01 --lr 0.00073" ;;
    eta-0.01) echo "--polyak 0.01" ;;                                     # sac-like's eta alone
    eta-0.01-lr-7.3e-4) echo "--polyak 0.01 --lr 0.00073" ;;             # sac-like without its entropy target
    authors) echo "" ;;                                                  # the authors' public code (its preset)
    *) echo "unknown arm $1; run with 'list'" >&2; return 1 ;;
  esac
}

if [ "${1:-list}" = list ]; then
  for arm in neg-dim eta-2e-8 lr-7.3e-4 reward-half kappa-0.2 sac-like eta-0.01 eta-0.01-lr-7.3e-4 authors; do
    if [ "$arm" = authors ]; then echo "$arm: --preset authors (in place of l5)"; else echo "$arm: $(arm_options "$arm")"; fi
  done
  exit 0
fi
mkdir -p "$runs"
if [ "$1" = confirm ]; then
  [ "$#" -ge 2 ] || { echo "usage: bash benchmarks/sample_efficiency.sh confirm PRESET [SEEDS]" >&2; exit 2; }
  preset=$2
  part=${3:-104-107}
  mkdir -p "$runs/confirm"
  OMP_NUM_THREADS=1 siac train --env LunarLanderContinuous-v3 --preset "$preset" --total-steps "${TOTAL_STEPS:-150000}" \
    --threads 1 --no-progress --compile-update --seeds "$part" --out "$runs/confirm/$preset" >> "$runs/confirm/$preset-$part.log" 2>&1
  exit 0
fi
compile=()
[ "${COMPILE:-0}" = 1 ] && compile=(--compile-update)
for arm in "$@"; do
  read -r -a options <<< "$(arm_options "$arm")"
  preset=l5
  [ "$arm" = authors ] && preset=authors
  log="$runs/$arm.log"
  [ "$seeds" = 100,101 ] || log="$runs/$arm-$seeds.log"
  OMP_NUM_THREADS=1 siac train --env LunarLanderContinuous-v3 --preset "$preset" --total-steps "$steps" --threads 1 \
    --no-progress --seeds "$seeds" "${compile[@]}" "${options[@]}" --out "$runs/$arm" >> "$log" 2>&1
done
