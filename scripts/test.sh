#!/usr/bin/env bash
# Set up a fresh machine and run the whole test suite (all tiers, as CI does).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
python3 -m pytest -n 2 -q -p no:cacheprovider -p no:benchmark "$@"
