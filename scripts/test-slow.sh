#!/usr/bin/env bash
# Set everything up, then run only the slow learning tests (tens of minutes on 2 CPU cores).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
. .venv/bin/activate
exec python -m pytest -q -m slow -p no:cacheprovider "$@"
