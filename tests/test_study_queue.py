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


def test_the_next_phases_last_lane_starts_on_the_worker_the_gap_study_leaves_idle(tmp_path):
    log = _queue(tmp_path, {"mtsac-gap-mt10": 4, "table1-mt10-cpu": 1, "fig6-mt10-cpu": 1}, "0 1")
    early = next(i for i, line in enumerate(log) if line.startswith("begin fig6-mt10-cpu"))
    assert early < log.index("end mtsac-gap-mt10")  # Fig. 6 begins while the gap study's last run trains
    assert "threads=1" in log[early]
    assert log.index("begin table1-mt10-cpu threads=1") > log.index("end mtsac-gap-mt10")
    assert [line for line in log if line.startswith("begin")] == [
        "begin mtsac-gap-mt10 threads=default", "begin fig6-mt10-cpu threads=1", "begin table1-mt10-cpu threads=1",
        "begin table1-mt10-cpu threads=1"]  # Fig. 6 once; Soft-Mod and PCGrad, then the one-hot runs
    assert log[-1] == "queue ended"


def test_no_early_start_while_the_gap_study_has_runs_to_start_or_both_workers_busy(tmp_path):
    for counts in ("1 1", "0 2"):
        log = _queue(tmp_path, {"mtsac-gap-mt10": 3, "table1-mt10-cpu": 0, "fig6-mt10-cpu": 0}, counts)
        assert log.index("begin fig6-mt10-cpu threads=1") > log.index("end mtsac-gap-mt10"), counts


def test_a_stop_ends_the_queue_once_the_running_step_ends(tmp_path):
    (tmp_path / "stop-during-mtsac-gap-mt10").touch()
    started = time.monotonic()
    log = _queue(tmp_path, {"mtsac-gap-mt10": 2, "table1-mt10-cpu": 0, "fig6-mt10-cpu": 0}, "1 2", check_every=30)
    assert log == ["begin mtsac-gap-mt10 threads=default", "end mtsac-gap-mt10", "queue ended"]  # no phase 2
    assert time.monotonic() - started < 2 + 5  # within a poll or two of the step's end, not a whole check interval
