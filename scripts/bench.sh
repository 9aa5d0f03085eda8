#!/usr/bin/env bash
# Set up (scripts/setup.sh) and run the main job, the search benchmark, on its
# defaults: `bash scripts/bench.sh [oscid bench flags]`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
source scripts/env.sh
exec .venv/bin/oscid bench "$@"
