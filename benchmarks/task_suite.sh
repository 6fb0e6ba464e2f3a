#!/usr/bin/env bash
# SIAC (preset l5, the paper's settings) on the rest of the low-dimensional suite: BipedalWalker, Ant and
# Minitaur (the last two need the pybullet extra), one development seed (100) each, 200,000 samplings,
# evaluations every 10,000 with each task's own number of episodes (`siac envs`). Each task trains in its own
# process, one after another; a run directory resumes from its last checkpoint when the script is run again,
# and a finished one is only reopened.
#
#   bash benchmarks/task_suite.sh                            all three, one after another
#   bash benchmarks/task_suite.sh BipedalWalker Minitaur     the tasks named
#
# Results go to runs/task-suite/<task>/ (RUNS= and TOTAL_STEPS= change them); commit their small files to
# benchmarks/results/task-suite/<task>/.
set -euo pipefail
cd "$(dirname "$0")/.."
. "${VENV:-.venv}/bin/activate"
# This checkout's code, also when it is a worktree pinned at a commit that uses another checkout's .venv.
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
runs=${RUNS:-runs/task-suite}
steps=${TOTAL_STEPS:-200000}
tasks=("$@")
[ "${#tasks[@]}" -gt 0 ] || tasks=(BipedalWalker Ant Minitaur)

mkdir -p "$runs"
for task in "${tasks[@]}"; do
  case "$task" in
    BipedalWalker|Ant|Minitaur) ;;
    *) echo "unknown task $task; the tasks are BipedalWalker, Ant and Minitaur" >&2; exit 2 ;;
  esac
  OMP_NUM_THREADS=1 siac train --env "$task" --preset l5 --seed 100 --total-steps "$steps" --eval-every 10000 \
    --threads 1 --no-progress --out "$runs/$task" >> "$runs/$task.log" 2>&1
done
