#!/usr/bin/env bash
# The check a GPU node runs in one go, with no network, in at most 8 minutes: it installs tsac_lite's missing
# dependencies from the wheels that benchmarks/gpu_wheels.sh downloads, measures updates/s, whole-loop steps/s and
# the hours of a 150k-step run of mtsac, care and tsac-care at the paper's MT10 settings at each precision
# (benchmarks/device_check.py), then runs the device tests (tests/test_device.py).
#
#   bash benchmarks/gpu_check.sh [OUT [DEVICE [ARGS...]]]
#
#   OUT     folder for the printout (gpu_check.txt) and the figures (gpu_check.json); default runs/gpu-check
#   DEVICE  cuda (the default), or cpu to try the script on a machine without a GPU
#   ARGS    go to benchmarks/device_check.py, e.g. --loop-steps 20 --updates 3
#
# PYTHON names the node's interpreter (default python3): CPython 3.11 or later whose torch is the node's own build,
# with the packages gpu_wheels.sh lists as the node's, tqdm and pytest. The wheels (TSAC_LITE_WHEELS, default
# benchmarks/wheelhouse) are installed with --no-index and --no-deps into TSAC_LITE_SITE (default a new temporary
# folder), which goes on PYTHONPATH with src/; no torch is installed, and no step reaches for the network.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
OUT=${1:-runs/gpu-check}
DEVICE=${2:-cuda}
PY=${PYTHON:-python3}
WHEELS=${TSAC_LITE_WHEELS:-benchmarks/wheelhouse}
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
SITE=${TSAC_LITE_SITE:-$(mktemp -d)}
# The check draws no frame, so MuJoCo loads no GL library (a node may have no EGL or X libraries).
export MUJOCO_GL=${MUJOCO_GL:-disable}
export PYTHONUNBUFFERED=1
BUDGET_S=460  # seconds all phases may take together; 8 minutes leave room for a stopped phase's 10 s of grace

# pip install with no index and no configuration: PIP_CONFIG_FILE=/dev/null skips every pip.conf (one could name an
# index or a find-links address), --isolated every PIP_* variable, --no-index every index; only wheels are taken.
PIP_OFFLINE=(env PIP_CONFIG_FILE=/dev/null "$PY" -m pip --isolated --disable-pip-version-check install --no-index
             --only-binary=:all: --root-user-action=ignore)

# Seconds left to a phase: its own limit, or what is left of BUDGET_S if that is less.
limit() {
  local left=$((BUDGET_S - SECONDS))
  if ((left < 10)); then left=10; fi
  echo $(($1 < left ? $1 : left))
}

# What a phase's exit status $1 means; $2 is the word for success.
status() {
  case $1 in
    0) echo "$2" ;;
    124 | 137) echo "stopped at its time limit (exit $1)" ;;
    *) echo "failed (exit $1)" ;;
  esac
}

main() {
  echo "== gpu_check on ${HOSTNAME:-this machine} at $(date -u +%FT%TZ): device $DEVICE, Python $PY, wheels $WHEELS"
  timeout -k 5 "$(limit 40)" "$PY" - "$DEVICE" <<'PY'
import sys
if sys.version_info < (3, 11):
    sys.exit(f"Python {sys.version.split()[0]} at {sys.executable}: tsac_lite needs 3.11 or later (set PYTHON)")
try:
    import torch
except ImportError:
    sys.exit(f"{sys.executable} has no torch: the node's own CUDA build of torch must be importable")
device = sys.argv[1]
if device.startswith("cuda") and not torch.cuda.is_available():
    sys.exit(f"torch {torch.__version__} sees no CUDA device (built for CUDA {torch.version.cuda})")
print(f"Python {sys.version.split()[0]}; torch {torch.__version__} (CUDA {torch.version.cuda}) at {torch.__file__};",
      torch.cuda.get_device_name() if device.startswith("cuda") else "CPU")
PY

  if ! compgen -G "$WHEELS/*.whl" >/dev/null; then
    echo "no wheels in $WHEELS: run 'bash benchmarks/gpu_wheels.sh' where PyPI is reachable and copy the folder along"
    return 1
  fi
  echo "== install from $WHEELS into $SITE (no index, no network)"
  # The node's packages and the folder's wheels must together meet every requirement, or the install stops here.
  if ! timeout -k 5 "$(limit 30)" "${PIP_OFFLINE[@]}" --dry-run --find-links "$WHEELS" "$WHEELS"/*.whl tqdm pytest; then
    echo "the wheels in $WHEELS and this Python's packages do not cover what the wheels require (pip's word above):"
    echo "add the missing package to CARRIED in benchmarks/gpu_wheels.sh and run it again"
    return 1
  fi
  timeout -k 5 "$(limit 60)" "${PIP_OFFLINE[@]}" -q --no-deps --upgrade --target "$SITE" "$WHEELS"/*.whl
  export PYTHONPATH="$SITE:$ROOT/src${PYTHONPATH:+:$PYTHONPATH}"
  timeout -k 5 "$(limit 40)" "$PY" - "$SITE" <<'PY'
import sys
from importlib import metadata
from pathlib import Path

try:
    import pytest  # noqa: F401
    import tsac_lite.cli  # noqa: F401  (the command line, the studies and the training loop)
    import tsac_lite.run.training  # noqa: F401
    import torch
except ImportError as e:
    sys.exit(f"{e}: neither the node's packages nor the wheels provide it (CARRIED in benchmarks/gpu_wheels.sh)")
import tsac_lite

site = Path(sys.argv[1]).resolve()
if site in Path(torch.__file__).resolve().parents:
    sys.exit(f"torch was imported from {site}: the wheelhouse must not hold torch")
print("imports:", ", ".join(f"{n} {metadata.version(n)}" for n in ("metaworld", "mujoco", "gymnasium", "tyro")),
      f"from {site}; tsac_lite from {Path(tsac_lite.__file__).parent}; torch {torch.__version__} stays the node's")
PY

  local figures=0 tests=0
  echo "== updates/s, loop steps/s and hours per 150k-step run at the paper's settings"
  timeout -k 10 "$(limit 240)" "$PY" benchmarks/device_check.py --device "$DEVICE" --json "$OUT/gpu_check.json" \
    "${@:3}" || figures=$?
  echo "== device tests"
  TSAC_LITE_TEST_DEVICE=$DEVICE timeout -k 10 "$(limit 150)" "$PY" -m pytest -q -p no:cacheprovider -m device \
    tests/test_device.py || tests=$?

  echo "== summary after ${SECONDS} s: figures $(status $figures complete) ($OUT/gpu_check.json)," \
    "device tests $(status $tests passed)"
  ((figures == 0 && tests == 0))
}

main "$@" 2>&1 | tee "$OUT/gpu_check.txt"
