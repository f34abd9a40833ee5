#!/usr/bin/env bash
# Set up bilinear_aod and run the main job, `bilinear-aod demo` (arguments are passed on).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
bash scripts/setup.sh
exec .venv/bin/bilinear-aod demo "$@"
