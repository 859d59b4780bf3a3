#!/usr/bin/env bash
# Creates (or reuses) the Python virtual environment of the Python package's tests and of the
# rectification's OpenCV agreement tests: <repo>/.venv-python with numpy, pytest and OpenCV
# (opencv-python-headless, pinned: the agreement tests compare to this version's stereoRectify).
# With --with-package it also installs the package from ./python (`pip install ./python`, which
# builds it with maturin from PyPI). Idempotent; prints the venv's python on the last line.
#
# Usage: scripts/python_venv.sh [--with-package]     (env STEREODNN_PY_VENV overrides the location)
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${STEREODNN_PY_VENV:-$repo/.venv-python}"
py="$venv/bin/python"
opencv="opencv-python-headless==5.1.0.95"
with_package=0
[ "${1:-}" = "--with-package" ] && with_package=1

have_deps() { [ -x "$py" ] && "$py" -c "import numpy, pytest, cv2" >/dev/null 2>&1; }

mkdir -p "$venv"
# Tests may call this script in parallel: one creates the venv, the others wait for it.
exec 9>"$venv/.stereodnn.lock"
if command -v flock >/dev/null 2>&1; then
    flock 9
fi
if ! have_deps; then
    if ! command -v python3 >/dev/null 2>&1; then
        echo "python_venv.sh: error: python3 not found (install python3 and python3-venv)" >&2
        exit 1
    fi
    if [ ! -x "$py" ]; then
        echo "python_venv.sh: creating $venv" >&2
        python3 -m venv "$venv" || {
            echo "python_venv.sh: error: 'python3 -m venv' failed (on Debian: apt-get install python3-venv)" >&2
            exit 1
        }
    fi
    echo "python_venv.sh: installing numpy, pytest, $opencv into $venv" >&2
    "$py" -m pip install --quiet --disable-pip-version-check numpy pytest "$opencv" >&2
    "$py" -c "import numpy, pytest, cv2" >&2
fi
if [ "$with_package" = 1 ]; then
    echo "python_venv.sh: pip install $repo/python" >&2
    "$py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps "$repo/python" >&2
fi
echo "$py"
