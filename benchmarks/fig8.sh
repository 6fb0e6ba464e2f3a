#!/usr/bin/env bash
# The paper's Fig. 8 on LunarLanderContinuous: train (or resume) benchmarks/grids/fig8-lunarlander.yaml into
# DIR (default runs/fig8) with two local workers of one torch thread each, then SB3 PPO's companion grid
# (fig8-lunarlander-ppo-1m.yaml, the zoo's 1,000,000 samplings) into DIR-ppo-1m, then write both reports
# under REPORT (default docs/reports/fig8-lunarlander), with SIAC's arms set against every other arm.
#
#   bash benchmarks/fig8.sh [DIR] [REPORT]
#   bash benchmarks/fig8.sh keep [DIR]       (copy the finished runs' records to KEEP, e.g. to commit them)
#
# Rerunning the same command resumes: finished runs are kept, unfinished ones continue from their last
# checkpoint (`siac bench status DIR` shows where the grid stands). The finished runs' records (their run
# directories without checkpoints) live in KEEP (default benchmarks/results/fig8-lunarlander, KEEP-ppo-1m
# for the companion grid): `keep` copies them there (`siac bench export`), and every start first restores
# into DIR the ones DIR lacks, so a fresh checkout trains only what is not kept yet. A run killed before it
# finished starts again from its beginning on a machine that did not keep DIR. GRID and PPO_GRID name other
# grid files (a smaller grid for a check); VENV the virtual environment (default .venv); an empty PPO_GRID
# skips the companion grid; WORKERS the number of local workers (default 2); ARMS (comma-separated arm
# names) trains only those arms of the grid, and not the companion grid, e.g. short SB3 runs in the time a
# SIAC seed would not finish. A second `siac bench` on the same DIR (e.g. `siac bench --grid GRID --out DIR
# --workers 1` once a core frees) claims the runs the first has not.
#
# Cost per seed, projected to 200,000 samplings from the CPU time of a short timed stretch right after each
# arm's warm-up (1,000 samplings with their updates; PPO 2 rollouts of 16 x 1024), one torch thread, on a
# 2-core AMD EPYC VM whose cores were busy with two other training runs and more (load average 5 to 8):
# upper bounds. Evaluations add little (100 episodes took 4 to 7 s in SIAC's runs, 20 of them ~2 min).
#   arm                  ms/sampling  core-h/seed  seeds  core-h
#   siac-l5-sac-like            86.1         4.8      5    23.9   (as siac-l5: the same network and updates)
#   siac-l5                     86.1         4.8      5    23.9   (its committed 300k runs reached 200k in 1.5-2.2 h)
#   sb3-sac-zoo                 19.3         1.1      5     5.4
#   sb3-sac-table-iv-a          12.8         0.7      3     2.1
#   sb3-td3-zoo                 14.1         0.8      3     2.3
#   sb3-ppo-zoo                  0.16        0.01     3     0.03  (1,000,000 companion: ~0.05 + evaluations)
#   sac-zoo                     18.0         1.0      3     3.0
#   grid                                                   61     (upper bounds; 25-30 core-h by the run times below)
# SIAC's stretch costs 2.2-3.1x what its committed runs took per sampling (its uncompiled 300k runs reached
# 200k in 1.5-2.2 h), so for SIAC the contention inflated these figures about that much; SB3's were not
# inflated: zoo SAC's committed 150,000-sampling runs (benchmarks/results/sac-check/sb3) took 2,708-2,994 s
# for three seeds (18-20 ms per sampling, the stretch's figure) and 5,473 s for one. SB3's CrossQ
# (sb3-crossq-zoo) is not in the grid: one of its steps costs 5.5-5.7x SB3 SAC's (docs/performance.md and a
# stretch of 110.6 ms per sampling), about 6 core-h per seed at 200,000 samplings, above the 4 core-h per
# seed the comparison allows it; `- {algo: sb3-crossq, preset: zoo, name: sb3-crossq-zoo}` grows the grid
# by it where that can be afforded. Each SIAC seed trains alone with its update compiled (the grid file
# says why; the compiled update is about 1.4x as fast for one seed, docs/performance.md), so a piece of the
# grid takes one to two hours of one core (about three times as long on a Zen 1 host of the same size:
# docs/performance.md). Every figure above was taken with glibc's mmap threshold fixed at 128 KiB, the
# default then; the default now only releases free pages, which takes SB3 SAC (zoo) 1/1.58 and SIAC 1/1.17
# of the CPU time (docs/performance.md), so they are high. CrossQ (zoo) under the default,
# timed the same way (benchmarks/allocator_speed.py, commit 44145d2): 171 CPU ms per sampling, about 9.5
# core-h per seed at 200,000, still above the 4 allowed.
set -euo pipefail
cd "$(dirname "$0")/.."
. "${VENV:-.venv}/bin/activate"
# This checkout's code, also when it is a worktree pinned at a commit that uses another checkout's .venv.
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
export OMP_NUM_THREADS=1
keep=${KEEP:-benchmarks/results/fig8-lunarlander}
grid=${GRID:-benchmarks/grids/fig8-lunarlander.yaml}
ppo_grid=${PPO_GRID-benchmarks/grids/fig8-lunarlander-ppo-1m.yaml}

restore() {  # KEPT DIR: copy each kept run DIR/runs lacks (kept runs are finished; DIR's own are not touched)
  [ -d "$1" ] || return 0
  find "$1" -name summary.json | sort | while read -r summary; do
    run=$(dirname "$summary")
    target="$2/runs/${run#"$1"/}"
    if [ ! -e "$target" ]; then
      mkdir -p "$(dirname "$target")"
      cp -r "$run" "$target"
    fi
  done
}

if [ "${1:-}" = keep ]; then
  dir=${2:-runs/fig8}
  siac bench export "$dir" "$keep"
  [ -n "$ppo_grid" ] && [ -d "$dir-ppo-1m" ] && siac bench export "$dir-ppo-1m" "$keep-ppo-1m"
  exit 0
fi
dir=${1:-runs/fig8}
report=${2:-docs/reports/fig8-lunarlander}
restore "$keep" "$dir"
siac bench --grid "$grid" --out "$dir" --workers "${WORKERS:-2}" ${ARMS:+--arms "$ARMS"}
siac bench export "$dir" "$keep"
against=()  # SIAC's arms against every other arm, where the grid has runs of them
for arm in siac-l5 siac-l5-sac-like; do [ -d "$dir/runs/$arm" ] && against+=(--against "$arm"); done
siac report "$dir" --out "$report" "${against[@]}"
if [ -n "$ppo_grid" ] && [ -z "${ARMS:-}" ]; then
  restore "$keep-ppo-1m" "$dir-ppo-1m"
  siac bench --grid "$ppo_grid" --out "$dir-ppo-1m" --workers "${WORKERS:-2}"
  siac bench export "$dir-ppo-1m" "$keep-ppo-1m"
  siac report "$dir-ppo-1m" --out "$report/ppo-1m"
fi
