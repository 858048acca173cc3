"""The background queue's schedule (benchmarks/study_queue.sh), with its training steps and run counts stood in for
by shell functions: the order of its phases and lanes, the early start of the next phase's last lane, and a stop."""

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "study_queue.sh"

STAND_INS = r'''
step() {  # a training step that only logs and waits: $1 threads, $2 the study, then its flags
  log "begin $2 threads=${1:-default}"
  log "flags $2 ${*:3}"
  [ -e "$ROOT/stop-during-$2" ] && touch "$ROOT/queue.stopping"  # as 'study_queue.sh stop' does
  sleep "$(cat "$ROOT/duration-$2")"
  log "end $2"
}
open_runs() {  # the counts written by the test for the phase's study: "<not started> <begun, not complete>"
  cat "$ROOT/open-runs"
}
run_queue
'''


def _queue(tmp_path: Path, durations: dict[str, float], open_runs: str, check_every: int = 1) -> list[str]:
    """Run the queue's run_queue with stand-ins; its log lines without their time stamps."""
    if shutil.which("bash") is None:
        pytest.skip("no bash here")
    for study, seconds in durations.items():
        (tmp_path / f"duration-{study}").write_text(str(seconds))
    (tmp_path / "open-runs").write_text(open_runs)
    body = SCRIPT.read_text().replace('main "$@"; exit $?', "")
    assert body != SCRIPT.read_text(), "the script no longer ends with its main call"
    script = tmp_path / "queue.sh"
    script.write_text(body + STAND_INS)
    env = dict(os.environ, TSAC_STUDIES=str(tmp_path), TSAC_QUEUE_CHECK_EVERY=str(check_every), TSAC_QUEUE_POLL="1")
    done = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return [line.split(" ", 1)[1] for line in done.stdout.splitlines()]


GAP, V2, TABLE1, FIG6 = "mtsac-gap-mt10", "table1-v2-mt10-cpu", "table1-mt10-cpu", "fig6-mt10-cpu"


def test_the_phases_in_order_and_the_last_lane_early_on_the_worker_left_idle(tmp_path):
    log = _queue(tmp_path, {GAP: 3, V2: 1, TABLE1: 1, FIG6: 1}, "0 1")
    begins = [line for line in log if line.startswith("begin")]
    assert sorted(begins) == sorted([f"begin {GAP} threads=default", f"begin {TABLE1} threads=1",
                                     f"begin {TABLE1} threads=1", f"begin {FIG6} threads=1",
                                     f"begin {V2} threads=1", f"begin {V2} threads=default"])
    assert begins[0] == f"begin {GAP} threads=default"
    # Fig. 6's lane begins on the worker the gap study's last run leaves idle; Table I's new methods once it ended.
    assert log.index(f"begin {FIG6} threads=1") < log.index(f"end {GAP}") < log.index(f"begin {TABLE1} threads=1")
    # In Table I's lane, the V2 study's first seed comes between Table I's new methods and its one-hot MT-SAC runs;
    # its other seeds, on both workers, follow both lanes.
    table1_begins = [i for i, line in enumerate(log) if line == f"begin {TABLE1} threads=1"]
    table1_ends = [i for i, line in enumerate(log) if line == f"end {TABLE1}"]
    assert table1_ends[0] < log.index(f"begin {V2} threads=1") < log.index(f"end {V2}") < table1_begins[1]
    last_of_phase_2 = max(len(log) - 1 - log[::-1].index(f"end {s}") for s in (TABLE1, FIG6))
    assert log.index(f"begin {V2} threads=default") > last_of_phase_2
    assert log.index(f"begin {V2} threads=default") > log.index(f"end {V2}")
    assert log[-1] == "queue ended"
    # Each step gets its own flags, the lane's line continuation and separators notwithstanding.
    assert sorted(line for line in log if line.startswith("flags")) == sorted([
        f"flags {GAP} --workers 2", f"flags {TABLE1} --workers 1 --methods softmod pcgrad",
        f"flags {V2} --workers 1 --seeds 1", f"flags {TABLE1} --workers 1", f"flags {FIG6} --workers 1",
        f"flags {V2} --workers 2"])


def test_no_early_start_while_a_phase_has_runs_to_start_or_both_workers_busy(tmp_path):
    for counts in ("1 1", "0 2"):
        log = _queue(tmp_path, {GAP: 3, V2: 0, TABLE1: 0, FIG6: 0}, counts)
        assert log.index(f"begin {FIG6} threads=1") > log.index(f"end {GAP}"), counts


def test_a_stop_ends_the_queue_once_the_running_step_ends(tmp_path):
    (tmp_path / f"stop-during-{GAP}").touch()
    started = time.monotonic()
    log = _queue(tmp_path, {GAP: 2, V2: 0, TABLE1: 0, FIG6: 0}, "1 2", check_every=30)
    assert [line for line in log if not line.startswith("flags")] == [f"begin {GAP} threads=default", f"end {GAP}",
                                                                  "queue ended"]  # no later phase
    assert time.monotonic() - started < 2 + 5  # within a poll or two of the step's end, not a whole check interval


def test_a_phase_asks_for_its_lanes_largest_steps_summed():
    if shutil.which("bash") is None:
        pytest.skip("no bash here")
    body = SCRIPT.read_text().replace('main "$@"; exit $?', "")
    phases = {"a --workers 2 ; a --workers 2": "2", "a --workers 1 ; b --workers 3 | c --workers 1": "4", "a": "0"}
    for text, workers in phases.items():
        done = subprocess.run(["bash", "-c", body + f'\nworkers_of "{text}"'], capture_output=True, text=True,
                              timeout=30)
        assert done.stdout.strip() == workers, (text, done.stdout, done.stderr)


@pytest.mark.parametrize("failures, ready", [(2, True), (3, False)])
def test_a_pinned_clone_whose_set_up_fails_is_set_up_again(tmp_path, failures, ready):
    """A dropped connection while a pinned clone installs its packages is tried again, up to three times in all; a
    clone never set up is refused, so its study does not train from a half-made environment."""
    if shutil.which("bash") is None:
        pytest.skip("no bash here")
    body = SCRIPT.read_text().replace('main "$@"; exit $?', "")
    stand_ins = r'''
git() { return 0; }  # the clone exists and is clean
make() {  # fails the first $FAILURES times, then installs
  local dir=$2 n
  n=$(( $(cat "$ROOT/attempts" 2>/dev/null || echo 0) + 1 )); echo "$n" > "$ROOT/attempts"
  [ "$n" -le "$FAILURES" ] && return 1
  mkdir -p "$dir/.venv" && touch "$dir/.venv/.installed-stamp"
}
mkdir -p "$ROOT/code/abc123/.git"
checkout abc123
'''
    script = tmp_path / "queue.sh"
    script.write_text(body + stand_ins)
    env = dict(os.environ, TSAC_STUDIES=str(tmp_path), TSAC_QUEUE_SETUP_RETRY_AFTER="0", FAILURES=str(failures))
    done = subprocess.run(["bash", str(script)], env=env, capture_output=True, text=True, timeout=60)
    assert (tmp_path / "attempts").read_text().strip() == str(min(failures + 1, 3))
    assert done.stderr.count("failed (attempt") == min(failures, 3)
    if ready:
        assert done.returncode == 0 and done.stdout.strip() == str(tmp_path / "code" / "abc123")
    else:
        assert done.returncode != 0 and "could not be set up" in done.stderr
