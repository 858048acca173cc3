#!/usr/bin/env bash
# The checks a GPU machine runs in one go (under 8 minutes): install, the device tests, and updates/s, whole-loop
# steps/s and the hours of a 150k-step run of mtsac, care and tsac-care at the paper's MT10 settings.
#
#   bash benchmarks/gpu_check.sh [DEVICE [ARGS]]   DEVICE: cuda (the default), or cpu to try the script itself;
#                                                 ARGS go to benchmarks/device_check.py
#
# torch with CUDA must already be importable (PYTHON names the interpreter, default python3); tsac_lite and its other
# dependencies are installed into it when missing.
set -euo pipefail
DEVICE=${1:-cuda}
PY=${PYTHON:-python3}
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}

"$PY" - "$DEVICE" <<'PY'
import sys
try:
    import torch
except ImportError:
    sys.exit("torch is not installed in this Python: install a CUDA build of torch first")
device = sys.argv[1]
if device.startswith("cuda") and not torch.cuda.is_available():
    sys.exit(f"torch {torch.__version__} sees no CUDA device (built for CUDA {torch.version.cuda})")
print(f"torch {torch.__version__}, CUDA {torch.version.cuda}, device {device}:",
      torch.cuda.get_device_name() if device.startswith("cuda") else "CPU")
PY

if ! "$PY" -c "import tsac_lite, metaworld, pytest" 2>/dev/null; then
  # Every dependency but torch (the machine's CUDA build stays), then the package itself.
  deps=$("$PY" -c 'import tomllib; d = tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]
print(" ".join(x for x in d if not x.startswith("torch")), "pytest>=8")')
  # shellcheck disable=SC2086
  "$PY" -m pip install -q $deps && "$PY" -m pip install -q --no-deps -e . \
    || { echo "could not install tsac_lite's dependencies (is PyPI reachable?)"; exit 1; }
fi

echo "== device tests"
TSAC_LITE_TEST_DEVICE=$DEVICE timeout 240 "$PY" -m pytest -q -m device tests/test_device.py

echo "== steps/s at the paper's settings"
timeout 300 "$PY" benchmarks/device_check.py --device "$DEVICE" "${@:2}"
