#!/usr/bin/env bash
# Set up a fresh machine: Debian packages (as root, only when missing), .venv/ at the repository
# root, and the project with its test extra. Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

# open3d needs libusb-1.0 at import time; matplotlib/open3d need libgomp (usually present)
need_apt=()
for pkg in libusb-1.0-0 libgomp1; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  if [ "$(id -u)" -ne 0 ]; then
    echo "setup: missing Debian packages ${need_apt[*]}; run as root or install them" >&2
    exit 1
  fi
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}"
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
# no wheel cache: the CUDA-enabled torch wheels alone are ~4 GB, twice that with a cache copy
.venv/bin/python -m pip install -q --no-cache-dir --upgrade pip setuptools wheel
.venv/bin/python -m pip install -q --no-cache-dir -e ".[test]"
test -x .venv/bin/adaptive-slam
