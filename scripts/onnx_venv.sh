#!/usr/bin/env bash
# Creates (or reuses) the Python virtual environment used by the ONNX tests and benchmarks:
# <repo>/.venv with onnxruntime, numpy and onnx (checker) from PyPI. Idempotent: a no-op (< 1 s) when the
# packages are already importable. Prints the path of the venv's python on the last line.
#
# Usage: scripts/onnx_venv.sh            (env STEREODNN_VENV overrides the location)
set -euo pipefail

repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${STEREODNN_VENV:-$repo/.venv}"
py="$venv/bin/python"

if [ -x "$py" ] && "$py" -c "import onnxruntime, numpy, onnx" >/dev/null 2>&1; then
    echo "$py"
    exit 0
fi

# Tests may call this script in parallel: one creates the venv, the others wait for it.
mkdir -p "$venv"
exec 9>"$venv/.stereodnn.lock"
if command -v flock >/dev/null 2>&1; then
    flock 9
fi
if [ -x "$py" ] && "$py" -c "import onnxruntime, numpy, onnx" >/dev/null 2>&1; then
    echo "$py"
    exit 0
fi

if ! command -v python3 >/dev/null 2>&1; then
    echo "onnx_venv.sh: error: python3 not found (install python3 and python3-venv)" >&2
    exit 1
fi
if [ ! -x "$py" ]; then
    echo "onnx_venv.sh: creating $venv" >&2
    python3 -m venv "$venv" || {
        echo "onnx_venv.sh: error: 'python3 -m venv' failed (on Debian: apt-get install python3-venv)" >&2
        exit 1
    }
fi
echo "onnx_venv.sh: installing onnxruntime, numpy, onnx into $venv" >&2
"$py" -m pip install --quiet --disable-pip-version-check "onnxruntime>=1.14" numpy "onnx>=1.13" >&2
"$py" -c "import onnxruntime, numpy, onnx" >&2
echo "$py"
