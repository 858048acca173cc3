#!/usr/bin/env bash
# Downloads the CPython 3.12 manylinux x86-64 wheels that a GPU node without network needs beyond its own packages
# into a git-ignored folder, then proves offline, with pip's resolver, that the folder and the node's packages
# together hold everything they require. benchmarks/gpu_check.sh installs from that folder with --no-index.
#
#   bash benchmarks/gpu_wheels.sh [FOLDER]   FOLDER: where the wheels go (default benchmarks/wheelhouse)
#
# PYTHON names the interpreter whose pip downloads and resolves (default python3; pip 22.2 or later). The node is
# taken to have CPython 3.12 with a CUDA build of torch and the packages in NODE_HAS below; the wheels of NODE_HAS
# are downloaded to a temporary folder for the proof alone and never travel.
set -euo pipefail
cd "$(dirname "$0")/.."
WHEELS=${1:-benchmarks/wheelhouse}
PY=${PYTHON:-python3}
LIMIT_MIB=60

# What the training path, the device tests and `python -m tsac_lite` import beyond the node's packages, with
# everything these require that the node lacks: exact versions, one of each. torch is never among them (the node's
# CUDA build stays), nor are the notebooks' and videos' packages (mediapy, imageio-ffmpeg, jupyter, rliable).
CARRIED=(
  metaworld==3.1.1             # the benchmarks (pyproject.toml's pin)
  mujoco==3.3.0                # the simulator metaworld 3.1.1 pins
  gymnasium==1.4.0             # the vector envs
  tyro==1.0.17                 # the command line of python -m tsac_lite
  PyOpenGL==4.0.0              # required by mujoco
  glfw==2.11.1                 # required by mujoco; gymnasium's MuJoCo renderer imports it
  farama-notifications==0.0.6  # required by gymnasium
  typeguard==4.7.0             # required by tyro
  docstring-parser==0.18.0     # required by tyro
)
# What CARRIED requires that the node already has (its image holds these next to torch, numpy, tqdm, matplotlib,
# safetensors, pytest and tensorboard).
NODE_HAS=(numpy scipy imageio pillow absl-py etils fsspec zipp cloudpickle typing-extensions)
TARGET=(--only-binary=:all: --python-version 3.12 --implementation cp
        --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64
        --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64)

"$PY" - <<'PY'
import sys
try:
    from pip import __version__
except ImportError:
    sys.exit(f"{sys.executable} has no pip: name an interpreter with pip 22.2 or later in PYTHON")
if tuple(int(x) for x in __version__.split(".")[:2]) < (22, 2):
    sys.exit(f"pip {__version__} of {sys.executable} has no 'install --dry-run --report': it needs pip 22.2 or later")
PY

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT
mkdir -p "$WHEELS"

echo "== downloading ${#CARRIED[@]} wheels into $WHEELS"
"$PY" -m pip download -q --no-deps "${TARGET[@]}" -d "$WHEELS" "${CARRIED[@]}"

# One wheel per pin: a wheel of another name or version left from an earlier list is removed, since two versions of
# one package in the folder would stop the install on the node.
"$PY" - "$WHEELS" "${CARRIED[@]}" <<'PY'
import re
import sys
from pathlib import Path

folder, pins = Path(sys.argv[1]), sys.argv[2:]
norm = lambda name: re.sub(r"[-_.]+", "-", name).lower()  # noqa: E731
wanted = {norm(name): version for name, version in (pin.split("==") for pin in pins)}
found: dict[str, list[str]] = {}
for wheel in sorted(folder.glob("*.whl")):
    name, version = wheel.name.split("-")[:2]
    if wanted.get(norm(name)) == version:
        found.setdefault(norm(name), []).append(wheel.name)
    else:
        print(f"removing {wheel.name}: not one of the pinned wheels")
        wheel.unlink()
for path in folder.iterdir():
    if path.suffix != ".whl":
        sys.exit(f"{path} is not a wheel: {folder} must hold the pinned wheels alone")
missing = sorted(set(wanted) - set(found))
doubled = {name: files for name, files in found.items() if len(files) > 1}
if missing or doubled:
    sys.exit(f"{folder}: no wheel for {missing}; more than one for {doubled}")
PY

echo "== downloading what the node has (for the proof only) into a temporary folder"
"$PY" -m pip download -q --no-deps "${TARGET[@]}" -d "$scratch/node" "${NODE_HAS[@]}"

# The proof: no index, no configuration (PIP_CONFIG_FILE=/dev/null skips every pip.conf, --isolated every PIP_*
# variable), only the two folders; --target resolves into an empty folder, so nothing installed here counts.
echo "== offline resolution for CPython 3.12"
cmd=("$PY" -m pip --isolated install --dry-run --no-index --find-links "$WHEELS" --find-links "$scratch/node"
     "${TARGET[@]}" --target "$scratch/site" --report "$scratch/report.json" "${CARRIED[@]}")
echo "\$ PIP_CONFIG_FILE=/dev/null ${cmd[*]}"
PIP_CONFIG_FILE=/dev/null "${cmd[@]}"

"$PY" - "$scratch/report.json" "$WHEELS" "$scratch/node" "${NODE_HAS[@]}" <<'PY'
import json
import re
import sys
from pathlib import Path
from urllib.parse import unquote, urlparse

report, wheels, node, node_has = sys.argv[1], Path(sys.argv[2]).resolve(), Path(sys.argv[3]).resolve(), sys.argv[4:]
norm = lambda name: re.sub(r"[-_.]+", "-", name).lower()  # noqa: E731
rows, wrong = [], []
for item in json.load(open(report))["install"]:
    name, version = item["metadata"]["name"], item["metadata"]["version"]
    where = Path(unquote(urlparse(item["download_info"]["url"]).path)).parent
    source = "carried" if where == wheels else "the node's" if where == node else str(where)
    rows.append((name, version, source))
    if source == "the node's" and norm(name) not in map(norm, node_has):
        wrong.append(f"{name} {version} is needed but neither carried nor among the node's packages")
    if source not in ("carried", "the node's"):
        wrong.append(f"{name} {version} came from {where}")
used = {norm(name) for name, _, source in rows if source == "carried"}
wrong += [f"{w.name} is carried but nothing needs it" for w in wheels.glob("*.whl")
          if norm(w.name.split("-")[0]) not in used]
for name, version, source in sorted(rows, key=lambda r: (r[2], r[0].lower())):
    print(f"  {name:<22} {version:<12} {source}")
if wrong:
    sys.exit("the wheelhouse is not complete:\n  " + "\n  ".join(wrong))
print(f"resolved offline: {len(rows)} packages, {len(used)} of them carried, the rest the node's own")
PY

bytes=$(du -sb "$WHEELS" | cut -f1)
mib=$(awk -v b="$bytes" 'BEGIN { printf "%.1f", b / 1048576 }')
count=$(find "$WHEELS" -name "*.whl" | wc -l)
echo "$WHEELS: $count wheels, $bytes bytes (${mib} MiB; at most ${LIMIT_MIB} MiB travel with the check)"
if ((bytes > LIMIT_MIB * 1048576)); then
  echo "$WHEELS holds ${mib} MiB, over the ${LIMIT_MIB} MiB that can travel with the check" >&2
  exit 1
fi
