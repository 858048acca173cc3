"""What a study folder (or its export) records of its runs beside their scores: the study it holds, how its settings
differ from the paper's, where each planned run stands, which sessions on which machines trained each run, and where a
run's critic loss left its usual level.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tsac_lite.experiments import catalogue
from tsac_lite.experiments.layout import study_runs
from tsac_lite.experiments.sessions import finished, read_sessions
from tsac_lite.experiments.study import STUDY_FILE, Study, plan
from tsac_lite.run import config as config_lib
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.files import load_json
from tsac_lite.run.metrics import METRICS_FILE, load_metrics
from tsac_lite.run.rundir import RunDir


def read_study(folder: str | Path) -> Study:
    """The study recorded in a study folder (or its export)."""
    path = Path(folder) / STUDY_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: {folder} is not a study folder")
    return Study.from_dict(load_json(path))


def paper_settings() -> TrainConfig:
    """The paper's settings as far as they are known: TrainConfig's defaults (mtrl's networks, optimiser and batch)
    on the benchmark as mtrl ran it (:data:`tsac_lite.experiments.catalogue.MTRL_BENCHMARK`)."""
    return config_lib.with_overrides(TrainConfig(), catalogue.MTRL_BENCHMARK)


def reduced_settings(folder: str | Path) -> list[str]:
    """How a study's runs differ from the paper's settings (:func:`paper_settings`), beyond method, task, seed,
    horizon (``steps``, which the paper varies itself), the task id of MT-SAC (a method's own), device, and the
    cadence of checkpoints and evaluations (the paper gives none)."""
    spec = plan(read_study(folder))[0]
    return config_lib.compare(paper_settings(), spec.config,
                              may_differ=("algo", "benchmark", "seed", "steps", "device", "torch_threads",
                                          "checkpoint_every", "eval_every", "one_hot_input"))


def _commit(session: dict) -> str:
    """A training session's commit as the tables show it: its first 10 digits, '+changes' for uncommitted edits."""
    return (session.get("commit") or "unknown")[:10] + ("+changes" if session.get("dirty") else "")


def _session_end(session: dict) -> str:
    """How a training session ended, as :func:`provenance_table` shows it: the time it finished; 'stopped at step
    N, <time>' for one stopped on request (with a checkpoint, resumed next time); 'running or killed' for one that
    recorded neither."""
    if "finished" in session:
        return session["finished"]
    if "stopped" in session:
        at = f" at step {session['to_step']:,}" if session.get("to_step") is not None else ""
        return f"stopped{at}, {session['stopped']}"
    return "running or killed"


def provenance_table(folder: str | Path) -> list[dict]:
    """One row per run of a study folder (or its export): commit(s), machine, sessions and steps trained, when the
    first session started and how the last one ended (``finished``: :func:`_session_end`)."""
    rows = []
    for run in study_runs(folder):
        sessions = read_sessions(run.path)
        commits = sorted({_commit(s) for s in sessions})
        rows.append({"run": str(run.path.relative_to(folder)), "steps": RunDir(run.path).trained_steps(),
                     "sessions": len(sessions), "commit": ", ".join(commits) or "unknown",
                     "machine": ", ".join(sorted({s["machine"] for s in sessions})) or "unknown",
                     "started": sessions[0]["started"] if sessions else "",
                     "finished": _session_end(sessions[-1]) if sessions else ""})
    return rows


def progress_table(folder: str | Path, last: int = 5, study: Study | None = None) -> list[dict]:
    """Where each planned run of a study folder (or its export) stands: every run of ``study`` (default: the one its
    study.json records), in plan order,
    with its state (not started: nothing evaluated; complete: done training to the study's horizon, as
    :func:`tsac_lite.experiments.sessions.finished` has it, so a run whose last session never finished is partial and
    is resumed; partial otherwise), the steps evaluated so far, the success of its last evaluation
    and the mean over its ``last`` evaluations so far (each run on its own: no seed waits for another), the sessions
    that trained it and the commit of the last (:func:`provenance_table` lists them all). A partial run also has its
    recent pace, ``rate``: steps per task per second of ``wall_time`` over its last ``last`` evaluation rows
    (evaluation included, as a run pays it; the time between sessions is not in ``wall_time``), and ``hours_left`` to
    the study's horizon at that pace; NaN elsewhere, and where the rows hold no ``wall_time`` or no time passed."""
    folder = Path(folder)
    study = study or read_study(folder)
    rows = []
    for spec in plan(study):
        run_dir = folder / spec.path
        sessions = read_sessions(run_dir)
        metrics = load_metrics(run_dir) if (run_dir / METRICS_FILE).exists() else {"env_steps": np.array([])}
        steps = int(metrics["env_steps"][-1]) if len(metrics["env_steps"]) else 0
        success = metrics.get("eval_success", np.array([]))
        state = "not started" if not steps else "complete" if finished(run_dir, spec.config.steps) else "partial"
        rate = _recent_rate(metrics, last) if state == "partial" else np.nan
        rows.append({"run": str(spec.path), "state": state, "steps": steps,
                     "last_eval": float(success[-1]) if len(success) else np.nan,
                     "last": float(success[-last:].mean()) if len(success) else np.nan,
                     "sessions": len(sessions), "commit": _commit(sessions[-1]) if sessions else "",
                     "rate": rate, "hours_left": (spec.config.steps - steps) / rate / 3600 if rate > 0 else np.nan})
    return rows


def _recent_rate(metrics: dict[str, np.ndarray], last: int) -> float:
    """Steps per second of ``wall_time`` from the row ``last`` rows before the end (or the first row) to the end."""
    steps, wall = metrics["env_steps"], metrics.get("wall_time")
    if wall is None or len(steps) < 2:
        return np.nan
    start = max(0, len(steps) - 1 - last)
    seconds = float(wall[-1] - wall[start])
    return float(steps[-1] - steps[start]) / seconds if np.isfinite(seconds) and seconds > 0 else np.nan


LOSS_SPIKE_FACTOR = 100.0
"""How far above a run's median critic loss an evaluation row's mean must lie to count as a spike."""


def loss_spikes(folder: str | Path, factor: float = LOSS_SPIKE_FACTOR, column: str = "critic_loss") -> list[dict]:
    """The stretches of each run's training in which its critic loss left its usual level, so that a cell read from
    the run can say so: consecutive evaluation rows whose ``column`` (the mean since the previous row) is more than
    ``factor`` times the run's median. Such a run came close to diverging and recovered; one that diverged stops, with
    ``failure.json`` (``docs/reliability.md``). One row per stretch: method, benchmark, seed, the first and last step
    of the stretch, and its peak with the step of the peak."""
    stretches = []
    for run in study_runs(folder, holding=METRICS_FILE):
        metrics = load_metrics(run.path)
        if column not in metrics:
            continue
        loss, steps = metrics[column], metrics["env_steps"]
        finite = np.isfinite(loss)
        if not finite.any():
            continue
        high = finite & (loss > factor * np.median(loss[finite]))
        for start, end in _runs_of_true(high):
            peak = start + int(np.argmax(loss[start:end]))
            stretches.append({"method": run.method, "benchmark": run.benchmark, "seed": run.seed,
                              "from": int(steps[start]), "to": int(steps[end - 1]), "peak": float(loss[peak]),
                              "peak_at": int(steps[peak])})
    return stretches


def _runs_of_true(flags: np.ndarray) -> list[tuple[int, int]]:
    """``(start, end)`` of each run of consecutive True values in ``flags``, end exclusive."""
    edges = np.diff(np.concatenate([[0], flags.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist()))
