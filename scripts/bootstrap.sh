#!/usr/bin/env bash
# Set up everything `make demo` and `make test` need, idempotently:
# the system packages, the software Vulkan driver (SAPIEN renders on CPU with it),
# a virtual environment in .venv with CPU PyTorch and the project with all extras.
# Re-running it is cheap: each step is skipped when its result is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-}
if [ -z "$PYTHON" ]; then
  for candidate in python3.11 python3.12 python3; do
    if command -v "$candidate" >/dev/null 2>&1; then PYTHON=$candidate; break; fi
  done
fi
[ -n "$PYTHON" ] || { echo "bootstrap: no python3 found; install Python 3.11 or 3.12" >&2; exit 1; }
"$PYTHON" -c 'import sys; sys.exit(0 if (3, 11) <= sys.version_info[:2] <= (3, 12) else 1)' \
  || { echo "bootstrap: $PYTHON is $("$PYTHON" --version); Python 3.11 or 3.12 is needed" >&2; exit 1; }

# 1. System packages and the software Vulkan driver.
if [ -f scripts/setup_vulkan.sh ]; then
  bash scripts/setup_vulkan.sh
fi
# PostgreSQL's binaries, for the job store's tests against a real server.
bash scripts/setup_postgres.sh
# docker-compose and iproute2, for the compose and network-namespace tests.
bash scripts/setup_tools.sh

# 2. The virtual environment. The stamp holds a hash of what the install depends on.
stamp_src=$(cat pyproject.toml scripts/bootstrap.sh | sha256sum | cut -c1-16)
stamp=.venv/.bootstrap-$stamp_src
if [ -f "$stamp" ]; then
  exit 0
fi
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
PIP=".venv/bin/python -m pip"
$PIP install --quiet --upgrade pip setuptools wheel
# torch first and pinned: 2.13.0 is the CPU build; any other version pulls CUDA.
$PIP install --quiet torch==2.13.0
$PIP install --quiet -e ".[all]"
# sapien depends on opencv-python (GUI build, needs libGL); both provide cv2, so
# put the headless build back on top.
$PIP install --quiet --force-reinstall --no-deps "$(.venv/bin/python -m pip list --format=freeze | grep -i '^opencv-python-headless==')"
rm -f .venv/.bootstrap-*
touch "$stamp"
echo "bootstrap: environment ready in .venv"
