"""``provenance.json`` beside each run of a study: every session that trained the run, oldest first, and the rule by
which a study's run is complete.

A session is what :func:`tsac_lite.run.origin.provenance` says of the process that trains it (commit, machine,
package versions) with ``started`` and ``from_step`` (the last evaluation on record when it starts) and, when it ends,
``finished`` or ``stopped`` (on request, after a checkpoint) with ``to_step``. A session killed records neither. A run
trained outside a study has no provenance.json.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

from tsac_lite.run.faults import TrainingStopped, utc_now
from tsac_lite.run.files import load_json, save_json
from tsac_lite.run.origin import provenance
from tsac_lite.run.rundir import RunDir

PROVENANCE_FILE = "provenance.json"


def read_sessions(run_dir: str | Path) -> list[dict]:
    """The sessions provenance.json records, oldest first (none for a run trained outside a study)."""
    path = Path(run_dir) / PROVENANCE_FILE
    return load_json(path)["sessions"] if path.exists() else []


def write_sessions(run_dir: str | Path, sessions: list[dict]) -> None:
    save_json(Path(run_dir) / PROVENANCE_FILE, {"sessions": sessions})


@contextlib.contextmanager
def training_session(run_dir: str | Path):
    """Record, in ``run_dir/provenance.json``, the session that trains the run inside the ``with`` block: as it
    starts, and as it ends, finished or stopped (:class:`~tsac_lite.run.faults.TrainingStopped`, which goes on up). A
    session that ends in any other error is left as it started."""
    folder = RunDir(run_dir)
    # from_step: the last evaluation on record. A resume goes on from the last checkpoint, which may be before it
    # (after a kill) or after it (a polite stop checkpoints at the episode's end, between two evaluations).
    record = {**provenance(), "started": utc_now(), "from_step": folder.trained_steps()}
    history = read_sessions(run_dir)
    write_sessions(run_dir, [*history, record])
    try:
        yield
    except TrainingStopped as stopped:
        record.update(stopped=utc_now(), to_step=stopped.step)
        write_sessions(run_dir, [*history, record])
        raise
    record.update(finished=utc_now(), to_step=folder.trained_steps())
    write_sessions(run_dir, [*history, record])


def finished(run_dir: str | Path, steps: int) -> bool:
    """Whether the run in ``run_dir`` is done training to ``steps``: evaluated to them and, where provenance.json
    records its sessions, with its last session finished. The final evaluation row is written before the final
    checkpoint, so a process killed between the two leaves a run that is resumed (from its last checkpoint), not one
    taken as done without its final state."""
    if RunDir(run_dir).trained_steps() < steps:
        return False
    sessions = read_sessions(run_dir)
    return not sessions or "finished" in sessions[-1]
