#!/usr/bin/env bash
# The background queue of the long CPU studies (docs/studies.md, "The background queue"). Each study is trained by
# code pinned at one commit for its whole life: a clone of this repository at that commit, with its own virtual
# environment, outside the work tree, so that edits in progress here never reach a running study.
#
#   bash benchmarks/study_queue.sh start     # in the background; every study resumes from its checkpoints
#   bash benchmarks/study_queue.sh status    # where each study's runs stand, and what the queue is doing
#   bash benchmarks/study_queue.sh stop      # polite: each run checkpoints at its next episode boundary
#   bash benchmarks/study_queue.sh export    # snapshots into data/results/<study>: final policies, robust scores
#
# A study's commit is recorded in $TSAC_STUDIES/pins/<study> the first time the queue starts with it: this
# checkout's HEAD (what is committed; changes not committed never reach a study). Later starts use the recorded
# commit whatever this checkout holds. A study folder that is missing is first filled from the finished runs of its
# committed snapshot in data/results/, if there is one; the others train again from step 0.
set -euo pipefail

ROOT=${TSAC_STUDIES:-$HOME/tsac-studies}
REPO=$(cd "$(dirname "$0")/.." && pwd)
CHECK_EVERY=${TSAC_QUEUE_CHECK_EVERY:-300}  # seconds between two looks at whether a phase leaves a worker idle
POLL=${TSAC_QUEUE_POLL:-5}                  # seconds between two looks at a stop or a phase's end
SETUP_RETRY_AFTER=${TSAC_QUEUE_SETUP_RETRY_AFTER:-60}  # seconds before a failed set-up of a pinned clone is tried again

# The queue, in order. Phases run one after another. A phase's lanes (separated by ' | ') run side by side, and a
# lane's steps (separated by ' ; ') one after another. A step is a study name and its `study` flags.
# Why this order: docs/studies.md, "The background queue".
TABLE1_LANE="table1-mt10-cpu --workers 1 --methods softmod pcgrad ; table1-v2-mt10-cpu --workers 1 --seeds 1 ;\
 table1-mt10-cpu --workers 1"
FIG6_LANE="fig6-mt10-cpu --workers 1"
PHASES=(
  "mtsac-gap-mt10 --workers 2"
  "$TABLE1_LANE | $FIG6_LANE"
  "table1-v2-mt10-cpu --workers 2"
)
STUDIES=(mtsac-gap-mt10 table1-v2-mt10-cpu table1-mt10-cpu fig6-mt10-cpu)

log() { echo "$(date -u +%FT%TZ) $*"; }

pin() {  # the commit that trains study $1, recorded on first use
  local file="$ROOT/pins/$1"
  if [ ! -s "$file" ]; then
    mkdir -p "$ROOT/pins"
    git -C "$REPO" rev-parse HEAD > "$file"
    log "pinned $1 to $(cat "$file")" >&2
  fi
  cat "$file"
}

checkout() {  # a clean clone at commit $1 with its own .venv (the Makefile's set-up); prints its folder
  local dir="$ROOT/code/$1"
  if [ ! -f "$dir/.venv/.installed-stamp" ]; then
    log "preparing $dir" >&2
    [ -d "$dir/.git" ] || git clone -q --no-checkout "$REPO" "$dir"
    git -C "$dir" checkout -q --detach "$1"
    local attempt
    for attempt in 1 2 3; do  # the set-up fetches from the package index: a dropped connection is tried again
      make -C "$dir" setup >> "$ROOT/code/$1.setup.log" 2>&1 && break
      log "setting up $dir failed (attempt $attempt of 3, $ROOT/code/$1.setup.log)" >&2
      [ "$attempt" -lt 3 ] && sleep "$SETUP_RETRY_AFTER"
    done
    if [ ! -f "$dir/.venv/.installed-stamp" ]; then
      echo "error: $dir could not be set up; its study waits for the next start" >&2
      return 1
    fi
  fi
  if [ -n "$(git -C "$dir" status --porcelain --untracked-files=no)" ]; then
    echo "error: $dir has changes to tracked files; a study runs only from a clean checkout" >&2
    return 1
  fi
  echo "$dir"
}

step() {  # one step of a lane: a study and its flags, from its pinned checkout, with $1 threads per process
  local threads=$1 study=$2
  shift 2
  local dir
  dir=$(checkout "$(pin "$study")") || return 1
  if [ ! -d "$ROOT/$study" ] && [ -d "$REPO/data/results/$study" ]; then
    log "filling $ROOT/$study from data/results/$study (its finished runs)"
    rm -rf "$ROOT/$study.filling"
    cp -r "$REPO/data/results/$study" "$ROOT/$study.filling"
    # A snapshot holds no checkpoints: a run it has not finished trains again from step 0, in a folder of its own.
    # Which runs are finished is read with this checkout's package (the rule of experiments.sessions.finished), as the
    # status and export commands read a study: a pinned checkout may lack that module.
    [ -x "$REPO/.venv/bin/python" ] || make -C "$REPO" setup >> "$ROOT/code/checkout.setup.log" 2>&1
    (cd "$REPO" && .venv/bin/python -c '
import shutil, sys
from pathlib import Path
from tsac_lite.experiments.sessions import finished
from tsac_lite.run.rundir import RunDir
for config in sorted(Path(sys.argv[1]).glob("*/*/seed*/config.json")):
    if not finished(config.parent, RunDir(config.parent).config().steps):
        shutil.rmtree(config.parent)
        print(f"left out {config.parent.name} of {config.parent.parent.name}: not finished in the snapshot")
' "$ROOT/$study.filling")
    mv "$ROOT/$study.filling" "$ROOT/$study"
  fi
  log "start $study $* (code $(git -C "$dir" rev-parse --short HEAD))"
  local rc=0
  (cd "$dir" && env ${threads:+OMP_NUM_THREADS=$threads OMP_WAIT_POLICY=PASSIVE} MUJOCO_GL=egl \
    .venv/bin/python -m tsac_lite study "$study" --out "$ROOT/$study" --no-progress "$@" \
    >> "$ROOT/$study.log" 2>&1) || rc=$?
  log "end $study $* (exit $rc)"
}

lane() {  # the steps of one lane, one after another, until the queue is stopped
  local threads=$1 steps=$2 item
  IFS=';' read -ra items <<< "$steps"
  for item in "${items[@]}"; do
    [ -e "$ROOT/queue.stopping" ] && return 0
    # shellcheck disable=SC2086
    step "$threads" $item
  done
}

open_runs() {  # "<not started> <begun, not complete>" over the studies named in phase text $1
  # A study is read from its folder's study.json (what its pinned code trains), or from the catalogue while it has no
  # folder yet, whose runs then all count as not started.
  local study names=()
  for study in "${STUDIES[@]}"; do
    [[ " $1 " == *" $study "* ]] && names+=("$study")
  done
  (cd "$REPO" && .venv/bin/python -c '
import sys
from pathlib import Path
from tsac_lite.experiments.catalogue import load_study
from tsac_lite.experiments.study import STUDY_FILE, status
from tsac_lite.experiments.study_record import read_study
root, names = Path(sys.argv[1]), sys.argv[2:]
states = []
for name in names:
    study = read_study(root / name) if (root / name / STUDY_FILE).exists() else load_study(name)
    states += [state for _, state, _ in status(study, root / name)]
print(states.count("new"), states.count("partial"))
' "$ROOT" "${names[@]}")
}

any_alive() {  # whether any of the processes $@ still runs
  local pid
  for pid in "$@"; do kill -0 "$pid" 2>/dev/null && return 0; done
  return 1
}

workers_of() {  # the workers a phase's text $1 asks for at most at once: over its lanes, each lane's largest step
  local n=0 lane most w lanes_of
  IFS='|' read -ra lanes_of <<< "$1"
  for lane in "${lanes_of[@]}"; do
    most=0
    for w in $(grep -o -- '--workers [0-9]*' <<< "$lane" | cut -d' ' -f2); do [ "$w" -gt "$most" ] && most=$w; done
    n=$((n + most))
  done
  echo "$n"
}

# A phase's last lane, where it has several, starts before the phase ahead of it has ended, as soon as that phase has
# no run left to start and leaves a worker idle: a study's last run would otherwise train alone on one core for hours.
# (A phase of one lane waits: its study is the one training in the folder, study.lock.) The test counts the runs of
# every study the phase names and the most workers its lanes run at once, which is right for a phase of one step (as
# the second is); for a phase of several steps in turn it would need the step that is running.
run_queue() {
  local idx phase lanes part pids threads early="" nxt nxt_lanes counts
  for idx in "${!PHASES[@]}"; do
    [ -e "$ROOT/queue.stopping" ] && break
    phase=${PHASES[$idx]}
    IFS='|' read -ra lanes <<< "$phase"
    threads=""
    [ "${#lanes[@]}" -gt 1 ] && threads=1  # lanes side by side: one thread each, sleeping while they wait
    pids=()
    if [ -n "$early" ]; then  # this phase's last lane runs already
      pids+=("$early")
      unset 'lanes[-1]'
      early=""
    fi
    for part in "${lanes[@]}"; do
      lane "$threads" "$part" &
      pids+=($!)
    done
    nxt=${PHASES[$((idx + 1))]:-}
    IFS='|' read -ra nxt_lanes <<< "$nxt"
    while [ "${#nxt_lanes[@]}" -gt 1 ] && [ -z "$early" ] && any_alive "${pids[@]}"; do
      for _ in $(seq "$((CHECK_EVERY / POLL))"); do  # ended early by a stop or by the phase's end
        sleep "$POLL"
        [ -e "$ROOT/queue.stopping" ] || ! any_alive "${pids[@]}" && break
      done
      [ -e "$ROOT/queue.stopping" ] && break
      any_alive "${pids[@]}" || break
      counts=$(open_runs "$phase") || continue
      if [ "${counts% *}" -eq 0 ] && [ "${counts#* }" -lt "$(workers_of "$phase")" ]; then
        log "phase $((idx + 1)) has no run left to start and an idle worker: starting${nxt_lanes[-1]} now"
        lane 1 "${nxt_lanes[-1]}" &
        early=$!
      fi
    done
    wait "${pids[@]}" || true
  done
  [ -z "$early" ] || wait "$early" || true
  log "queue ended"
}

running() { [ -s "$ROOT/queue.pid" ] && kill -0 "$(cat "$ROOT/queue.pid")" 2>/dev/null; }

main() {
case "${1:-}" in
  start)
    mkdir -p "$ROOT"
    if running && [ -e "$ROOT/queue.stopping" ]; then  # a queue asked to stop: let it end first
      echo "waiting for the queue being stopped (pid $(cat "$ROOT/queue.pid")) to end"
      for _ in $(seq 120); do running || break; sleep 5; done
    fi
    if running && [ -e "$ROOT/queue.stopping" ]; then
      echo "the queue (pid $(cat "$ROOT/queue.pid")) is still stopping; start it again once 'status' says it ended" >&2
      exit 1
    fi
    if running; then echo "the queue runs already (pid $(cat "$ROOT/queue.pid"))"; exit 0; fi
    rm -f "$ROOT/queue.stopping"
    for s in "${STUDIES[@]}"; do pin "$s" > /dev/null; done
    nohup bash "$0" run >> "$ROOT/queue.log" 2>&1 &
    echo $! > "$ROOT/queue.pid"
    echo "queue started (pid $!), log $ROOT/queue.log; studies in $ROOT"
    ;;
  run)
    run_queue
    ;;
  stop)
    touch "$ROOT/queue.stopping"
    pkill -TERM -f "tsac_lite study .* --out $ROOT/" || true
    echo "asked every study to stop at its next checkpoint; 'status' shows when the queue has ended"
    ;;
  status)
    if running; then echo "queue running (pid $(cat "$ROOT/queue.pid"))"; else echo "queue not running"; fi
    tail -n 5 "$ROOT/queue.log" 2>/dev/null || true
    for s in "${STUDIES[@]}"; do
      [ -d "$ROOT/$s" ] || continue
      echo
      "$REPO/.venv/bin/python" -m tsac_lite study "$s" --out "$ROOT/$s" --list | sed -n '3,$p'
    done
    ;;
  export)
    for s in "${STUDIES[@]}"; do
      [ -d "$ROOT/$s" ] || continue
      "$REPO/.venv/bin/python" -m tsac_lite study "$s" --out "$ROOT/$s" --export "$REPO/data/results/$s" --weights \
        --robust
    done
    ;;
  *)
    echo "usage: bash benchmarks/study_queue.sh start|status|stop|export" >&2
    exit 2
    ;;
esac
}

# One line, read whole before it runs: an edit to this file never reaches a queue that is running.
main "$@"; exit $?
