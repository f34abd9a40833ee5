#!/usr/bin/env bash
# Install what the interop tests need and build interop/ into .ci/build/interop.
#
# Idempotent: apt runs only when a package is missing, and CMake rebuilds only what changed
# (a second run takes a few seconds). Needs root for apt-get (CI and the dev machines run as
# root). Usage: bash .ci/interop_setup.sh   (AOD_PYTHON overrides the Python used to generate
# the IDL; default .venv/bin/python, else python3).
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="$repo/.ci/build/interop"
packages=(cmake g++ make libfastrtps-dev fastddsgen)

missing=()
for pkg in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$pkg")
  fi
done
if ((${#missing[@]})); then
  echo "interop_setup: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

python="${AOD_PYTHON:-}"
if [[ -z "$python" ]]; then
  if [[ -x "$repo/.venv/bin/python" ]]; then
    python="$repo/.venv/bin/python"
  else
    python="$(command -v python3)"
  fi
fi

cmake -S "$repo/interop" -B "$build" -DAOD_PYTHON="$python" >/dev/null
cmake --build "$build" -j 2 >/dev/null
echo "interop_setup: built $build/aod_fastdds"
