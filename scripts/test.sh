#!/usr/bin/env bash
# Set up everything the tests need (venv, Fast DDS peer) and run lint and the tests.
# Extra arguments go to pytest, e.g. scripts/test.sh -k envs
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
bash scripts/setup.sh --test

echo "test: ruff"
.venv/bin/ruff check .
.venv/bin/ruff format --check .

# One pytest-xdist worker per core, at most 4 (each holds torch and spawns node processes);
# a test file stays on one worker (its module fixtures are built once). Each worker draws its
# DDS domains from its own slice (tests/conftest.py). TEST_WORKERS=0 runs in this process.
workers="${TEST_WORKERS:-$(nproc)}"
((workers > 4)) && workers=4
parallel=()
# --no-loadscope-reorder: files go out in collection order, the longest first (HEAVY_FIRST in
# tests/conftest.py); xdist's default order (most tests first) left the longest ones last
((workers > 1)) && parallel=(-n "$workers" --dist loadfile --no-loadscope-reorder)

echo "test: pytest (${workers} workers)"
set +e
# the 25 slowest tests are listed at the end, so that every CI log shows where the time goes
.venv/bin/python -m pytest "${parallel[@]}" --durations=25 "$@"
status=$?
set -e
if [[ $status -eq 5 ]]; then
  echo "test: pytest collected no tests (exit 5); treating as success"
  status=0
fi
exit $status
