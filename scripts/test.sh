#!/usr/bin/env bash
# Set everything up, then run the default test suite (learning tests marked `slow` are skipped).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
ruff check siac tests benchmarks scripts
exec python -m pytest -q "$@"
