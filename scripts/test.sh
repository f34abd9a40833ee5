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

echo "test: pytest"
set +e
# the 25 slowest tests are listed at the end, so that every CI log shows where the time goes
.venv/bin/python -m pytest --durations=25 "$@"
status=$?
set -e
if [[ $status -eq 5 ]]; then
  echo "test: pytest collected no tests (exit 5); treating as success"
  status=0
fi
exit $status
