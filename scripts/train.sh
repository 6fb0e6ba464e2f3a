#!/usr/bin/env bash
# Set everything up, then train SIAC on the default task with the paper's hyperparameters.
# Extra arguments go to `siac train` (e.g. --seed 100 --total-steps 50000).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
exec siac train --env LunarLanderContinuous-v3 "$@"
