#!/usr/bin/env bash
# Set up bilinear_aod on a fresh Debian 12 machine: a venv in .venv with the package and its
# dependencies (torch brings its CUDA wheels: a few GB, a few minutes on the first run).
#
#   scripts/setup.sh           runtime dependencies
#   scripts/setup.sh --test    also the test tools, and the Fast DDS peer for the interop tests
#
# Idempotent: a second run only checks. PYTHON picks the interpreter (default python3,
# which must be 3.11 or newer).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$repo"
python="${PYTHON:-python3}"
with_test=0
[[ "${1:-}" == "--test" ]] && with_test=1

need_apt=()
if ! "$python" -c 'import ensurepip, venv' 2>/dev/null; then
  need_apt+=(python3-venv)
fi
if ((${#need_apt[@]})); then
  echo "setup: installing ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq && apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

"$python" - <<'PY'
import sys
if sys.version_info < (3, 11):
    sys.exit(f'setup: bilinear_aod needs Python >= 3.11, this is {sys.version.split()[0]}')
PY

if [[ ! -x .venv/bin/python ]]; then
  echo "setup: creating .venv"
  "$python" -m venv .venv
fi
stamp=".venv/.bilinear_aod-installed-$with_test"
if [[ ! -f "$stamp" || pyproject.toml -nt "$stamp" ]]; then
  echo "setup: installing the package and its dependencies into .venv"
  .venv/bin/python -m pip install -q --upgrade pip 'setuptools>=77' wheel
  extras=""
  ((with_test)) && extras="[test,bench]"  # the benchmark smoke tests and the ONNX path run in CI
  # uv resolves and installs the same requirements from the same index as pip, about 4x
  # faster (parallel downloads and unpacking; measured here: 36 s against 2 min 47 s for the
  # test extras into a fresh venv); pip does it where uv cannot be had or fails
  if .venv/bin/python -m pip install -q uv \
    && SSL_CERT_FILE="${SSL_CERT_FILE:-${PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}}" \
      .venv/bin/uv pip install -q --python .venv/bin/python -e ".${extras}"; then
    :
  else
    echo "setup: uv did not install the package; installing with pip"
    .venv/bin/python -m pip install -q -e ".${extras}"
  fi
  touch "$stamp"
fi

if ((with_test)); then
  if [[ $(id -u) -eq 0 ]]; then
    bash .ci/interop_setup.sh
  else
    echo "setup: not root, skipping the Fast DDS peer (the interop tests will be skipped)"
  fi
fi
echo "setup: ready (.venv)"
