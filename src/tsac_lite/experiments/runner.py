"""Running a study (:mod:`tsac_lite.experiments.study`): on this machine, a process per core, or on Ray, a task per run.

Every run calls :func:`tsac_lite.run.training.train` (the function the CLI and the notebooks call), so each is
resumable: :func:`run_local` and :func:`run_ray` skip runs that are complete, resume partial ones from their last
checkpoint and start the rest, in :func:`~tsac_lite.experiments.study.run_order`'s order, each with the state worked
out there. Each session that trains a run is recorded in its ``provenance.json``
(:func:`~tsac_lite.experiments.sessions.training_session`).

While a study trains in a folder, the folder holds ``study.lock`` (one study process per folder) and, while it
stops, ``STOP`` (each run stops at its next checkpoint); with several workers each run's output goes to its
``train.log``, and this process shows the steps of the whole study.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import time
import uuid
from pathlib import Path

from tqdm.auto import tqdm

from tsac_lite.experiments.sessions import training_session
from tsac_lite.experiments.study import (
    REFUSED,
    RunSpec,
    Study,
    other_settings,
    plan,
    run_order,
    select,
    status,
    study_changes,
    trained_steps,
    write_study,
)
from tsac_lite.run.config import ConfigError
from tsac_lite.run.faults import StopRequest, TrainingStopped, utc_now
from tsac_lite.run.origin import source_state
from tsac_lite.run.threads import process_alive, sleeping_workers

LOG_FILE = "train.log"
_LOG_BAR = {"TQDM_MININTERVAL": "30"}
"""The environment of a worker whose progress bar goes to its run's train.log: a line every 10-30 s (tqdm's monitor
thread still prints a bar left alone for 10 s), not ten a second. tqdm reads it when it is imported, so it is set
before a worker starts."""
LOCK_FILE = "study.lock"
STOP_FILE = "STOP"
"""Present in a study folder while the study is stopping: each run stops at its next checkpoint, and no new run
starts. A file, so that workers on any machine that shares the folder see it (local processes and Ray alike)."""


def execute(spec: RunSpec, out: str | Path, *, state: str, progress: bool = True,
            torch_threads: int | None = None) -> dict:
    """Run (or resume, or skip) one run of a study, in the ``state`` :func:`~tsac_lite.experiments.study.run_order`
    gave it; return its summary. This is what a worker or a Ray task calls. A run refused there (its folder holds
    another run) is a ConfigError here, as it starts.

    While ``out/STOP`` exists a run that has not started does not start, and one that trains stops at its next
    checkpoint (:class:`tsac_lite.run.faults.TrainingStopped`)."""
    run_dir = Path(out) / spec.path
    stop_file = Path(out) / STOP_FILE
    if state.startswith(REFUSED):
        raise ConfigError(state.removeprefix(REFUSED))
    if state == "complete":
        return _summary(spec, run_dir, "skipped (complete)")
    if stop_file.exists():
        return _summary(spec, run_dir, "not started (stopping)")
    from tsac_lite.run.training import train

    run_dir.mkdir(parents=True, exist_ok=True)
    with training_session(run_dir):
        train(spec.config, run_dir, resume=state == "partial", progress=progress, stop_file=stop_file,
              torch_threads=torch_threads)
    return _summary(spec, run_dir, "resumed" if state == "partial" else "trained")


def _summary(spec: RunSpec, run_dir: Path, what: str) -> dict:
    return {"run": str(spec.path), "status": what, "steps": trained_steps(run_dir)}


def start_over_if_changed(study: Study, out: str | Path) -> bool:
    """Delete the study folder ``out`` if it holds another study, or a run with another config, than ``study`` (a
    notebook re-run with changed parameters); return whether it did. A folder whose study only grew is kept, and so is
    one holding a larger or longer version of ``study`` (the same settings, more steps, seeds, methods or benchmarks):
    that is a ConfigError, since a smaller re-run must not wipe it. A folder a study is training now is never deleted.
    """
    out = Path(out)
    plan(study)  # a study that is invalid in itself is an error, never a reason to delete anything
    if not out.exists():
        return False
    if not other_settings(study, out):
        changes = study_changes(study, out)
        if changes:
            raise ConfigError(f"{out} holds a larger or longer version of study {study.name!r} ({'; '.join(changes)}); "
                              "it is kept: choose another folder for the smaller one, or delete this one yourself")
        try:
            status(study, out)  # a run folder holding another config raises ConfigError
            return False
        except ConfigError:
            pass
    _check_not_in_use(out)
    shutil.rmtree(out)
    return True


class StudyError(RuntimeError):
    """Some runs of a study failed; the others finished. The message names each failure and its log."""


class StudyStopped(KeyboardInterrupt):
    """A study stopped on request: every run that was training wrote a checkpoint; running it again resumes it."""


class _StudyLock:
    """``out/study.lock`` while a study trains in ``out``: the process, host and start time of that study, and a token
    of its own. A second study process on the same folder (another terminal, a notebook beside the command line) is
    refused, since two would train the same runs into the same files. A lock whose process is gone (on this host),
    or that carries this process's pid but another token (a container restarted with the same pid), is taken over;
    one that cannot be read is taken for a lock being written, until it is a minute old."""

    def __init__(self, out: Path):
        self.out, self.path = out, out / LOCK_FILE
        self.token = uuid.uuid4().hex

    def __enter__(self) -> _StudyLock:
        _check_not_in_use(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and _lock_holder(self.out) is None:
            self.path.unlink(missing_ok=True)  # left by a study process that is gone
        record = {"pid": os.getpid(), "host": socket.gethostname(), "started": utc_now(), "token": self.token}
        written = self.path.with_name(f".{LOCK_FILE}.{self.token}")
        written.write_text(json.dumps(record))
        try:
            os.link(written, self.path)  # appears whole, and only if no other process has linked one first
        except FileExistsError:
            _check_not_in_use(self.out)
            raise FileExistsError(f"{self.path} appeared while this study was starting: another study process "
                                  "took the folder") from None
        finally:
            written.unlink(missing_ok=True)
        _LIVE_TOKENS.add(self.token)
        return self

    def __exit__(self, *exc) -> None:
        holder = _lock_holder(self.out)
        if holder is not None and holder.get("token") == self.token:
            self.path.unlink(missing_ok=True)
        _LIVE_TOKENS.discard(self.token)


_UNREADABLE_LOCK_AGE = 60.0
"""Seconds after which a study.lock that cannot be read is taken for the leftover of a process killed while writing
it (a lock is written whole before it appears, so a readable one is the normal case)."""


def _lock_holder(out: Path) -> dict | None:
    """Who holds ``out``'s study lock: its record, or None if there is none or it is stale (its process gone, on this
    host; this process's pid with another token; unreadable and older than :data:`_UNREADABLE_LOCK_AGE`)."""
    path = out / LOCK_FILE
    try:
        holder = json.loads(path.read_text())
        if not isinstance(holder, dict):
            raise ValueError("not a record")
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        try:
            age = time.time() - path.stat().st_mtime
        except OSError:
            return None
        return None if age > _UNREADABLE_LOCK_AGE else {"pid": "?", "host": "?", "started": "a moment ago"}
    if holder.get("host") == socket.gethostname():
        try:
            pid = int(holder["pid"])
        except (KeyError, TypeError, ValueError):
            return holder
        if not process_alive(pid):
            return None
        if pid == os.getpid() and holder.get("token") not in _LIVE_TOKENS:
            return None  # this pid's earlier life (a restarted container): nothing of this process wrote it
    return holder


_LIVE_TOKENS: set[str] = set()
"""The tokens of the study locks this process holds now."""


def _check_not_in_use(out: Path) -> None:
    """A FileExistsError naming the process if another study process is training in ``out`` now."""
    holder = _lock_holder(out)
    if holder is not None and holder.get("token") not in _LIVE_TOKENS:
        raise FileExistsError(f"{out} is in use: a study has trained there since {holder.get('started')} (pid "
                              f"{holder.get('pid')} on {holder.get('host')}); stop it first (SIGTERM to that pid stops "
                              f"every run at its next checkpoint), or, if that process is gone, delete "
                              f"{out / LOCK_FILE}")


class _StudyStop(StopRequest):
    """The study's own process: the first SIGINT or SIGTERM writes ``out/STOP``, so that every run stops at its next
    checkpoint and no new one starts; a second stops at once (the runs then resume from their last checkpoints)."""

    message = "each run of the study stops at its next checkpoint (send it again to stop at once)"

    def __init__(self, study: Study, out: Path):
        super().__init__()
        self.study, self.file = study, out / STOP_FILE

    def __enter__(self) -> _StudyStop:
        self.file.unlink(missing_ok=True)  # left by a study killed while stopping
        super().__enter__()
        return self

    def stop(self, reason: str) -> None:
        super().stop(reason)
        self.file.touch()

    def __exit__(self, *exc) -> None:
        super().__exit__(*exc)
        self.file.unlink(missing_ok=True)

    def raise_if_stopped(self, results: list[dict]) -> None:
        if self.reason is None:
            return
        stopped = [f"{r['run']} (step {r['steps']:,})" for r in results if r["status"].startswith("stopped")]
        raise StudyStopped(f"{self.reason}: study {self.study.name} stopped; "
                           + (f"checkpointed and stopped: {', '.join(stopped)}; " if stopped else "")
                           + f"run the same command again to resume it ({self.file.parent})")


def _stopped_summary(spec: RunSpec, run_dir: Path, step: int) -> dict:
    return {"run": str(spec.path), "status": f"stopped at step {step:,}", "steps": step}


def _report_failure(failures: list[str], failure: str) -> None:
    failures.append(failure)
    tqdm.write(f"run failed (the study goes on with the others): {failure}", file=sys.stderr)


def _raise_failures(failures: list[str], runs: int) -> None:
    if failures:
        raise StudyError(f"{len(failures)} of {runs} runs failed:\n" + "\n".join(failures))


def run_local(study: Study, out: str | Path, *, workers: int | None = None, progress: bool = True,
              methods: list[str] | None = None, seeds: list[int] | None = None) -> list[dict]:
    """Run the study on this machine, ``workers`` runs at a time (default: one per core), each on its own process,
    in :func:`~tsac_lite.experiments.study.run_order`'s order. ``methods`` and ``seeds`` restrict this start to those
    runs (:func:`~tsac_lite.experiments.study.select`); the folder's study.json records the whole study all the same.

    With one worker the runs go one after another in this process, with their own progress bars. With more, each
    run's progress bar goes to its ``train.log`` and this process shows the steps of the whole study.
    """
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"workers={workers}: a study needs at least 1 worker (leave it out for one per core)")
    out = Path(out)
    specs = select(plan(study), methods=methods, seeds=seeds)
    with _StudyLock(out):
        return _run_local(study, specs, out, workers, progress)


def _run_local(study: Study, specs: list[RunSpec], out: Path, workers: int, progress: bool) -> list[dict]:
    order = run_order(specs, out)
    write_study(study, out)
    results, failures = [], []
    with _StudyStop(study, out) as stop:
        if workers == 1:
            for spec, state in order:
                try:
                    results.append(execute(spec, out, state=state, progress=progress))
                except TrainingStopped as stopped:
                    results.append(_stopped_summary(spec, out / spec.path, stopped.step))
                    stop.stop(stop.reason or stopped.reason)
                    break
                except Exception as err:  # a failed run must not stop the others
                    _report_failure(failures, f"{spec.path}: {type(err).__name__}: {err}")
            stop.raise_if_stopped(results)
            _raise_failures(failures, len(specs))
            return results
        results = [_summary(s, out / s.path, "skipped (complete)") for s, state in order if state == "complete"]
        todo = [(s, state) for s, state in order if state != "complete"]
        threads = max(1, (os.cpu_count() or 1) // workers)
        os.environ.update(sleeping_workers())  # read when a worker's torch loads
        for name, value in _LOG_BAR.items():
            os.environ.setdefault(name, value)
        context = multiprocessing.get_context("spawn")  # a fresh interpreter per worker: no forked torch or MuJoCo
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker)
        try:
            futures = {pool.submit(_execute_logged, s, state, str(out), threads): s for s, state in todo}
            with _StudyBar(study, specs, out, progress) as bar:
                pending = set(futures)
                while pending:
                    done, pending = concurrent.futures.wait(pending, timeout=5.0)
                    for future in done:
                        spec = futures[future]
                        try:
                            results.append(future.result())
                        except concurrent.futures.process.BrokenProcessPool:
                            _report_failure(failures, f"{spec.path}: a worker process died (out of memory, or a "
                                            "crash in native code); the study resumes from the last checkpoints "
                                            "when run again")
                        except Exception as err:  # a failed run must not stop the others
                            _report_failure(failures, f"{spec.path}: {type(err).__name__}: {err} (log: "
                                            f"{out / spec.path / LOG_FILE})")
                    bar.refresh()
        except BaseException:
            # Stopped at once (a second Ctrl-C, a notebook's stop button twice): end the workers now rather than let
            # them finish their episodes. Each run resumes from its last checkpoint next time.
            processes = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for process in processes:
                process.terminate()
            raise
        pool.shutdown()
        stop.raise_if_stopped(results)
    _raise_failures(failures, len(specs))
    return results


def _start_worker() -> None:
    """How a local study worker starts. It ignores SIGINT outside a run: a Ctrl-C in the terminal reaches every
    process of the group, and the study's own process answers it (each run stops at its next checkpoint, through the
    STOP file), so a worker between runs, or still loading one, must not die of it. A run in training answers it as
    a polite stop. It also reads the source's commit as it starts: its runs' provenance names the code it imported."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    source_state()


def _execute_logged(spec: RunSpec, state: str, out: str, torch_threads: int) -> dict:
    """execute() with stdout and stderr (the progress bar) appended to the run's train.log."""
    run_dir = Path(out) / spec.path
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / LOG_FILE).open("a") as log, contextlib.redirect_stderr(log), contextlib.redirect_stdout(log):
        try:
            return execute(spec, out, state=state, progress=True, torch_threads=torch_threads)
        except TrainingStopped as stopped:  # a result, not a failure: the run resumes when the study runs again
            print(stopped, file=sys.stderr)
            return _stopped_summary(spec, run_dir, stopped.step)
        except Exception:
            import traceback

            traceback.print_exc()
            raise


class _StudyBar:
    """A progress bar over the steps of every run of a study, read from their metrics.csv files."""

    def __init__(self, study: Study, specs: list[RunSpec], out: Path, enabled: bool):
        self.specs, self.out = specs, out
        # Steps trained before this session are the bar's initial count, so its rate is this session's alone.
        self.bar = tqdm(total=study.steps * len(specs), initial=self._trained(), disable=not enabled, unit="step",
                        dynamic_ncols=True, desc=f"study {study.name} ({len(specs)} runs)")

    def __enter__(self) -> _StudyBar:
        return self

    def _trained(self) -> int:
        return sum(min(trained_steps(self.out / s.path), s.config.steps) for s in self.specs)

    def refresh(self) -> None:
        self.bar.update(self._trained() - self.bar.n)

    def __exit__(self, *exc) -> None:
        self.refresh()
        self.bar.close()


def run_ray(study: Study, out: str | Path, *, address: str | None = None, cpus_per_run: float = 1.0,
            gpus_per_run: float = 0.0, progress: bool = True) -> list[dict]:
    """Run the study on Ray: one Ray task per run, each calling :func:`execute`.

    ``address=None`` starts a local Ray instance; ``"auto"`` or ``"ray://host:10001"`` joins a cluster, whose nodes
    must all see ``out`` (shared storage) and have tsac_lite installed. Ray schedules the runs by the resources each
    asks for (``cpus_per_run``, ``gpus_per_run``); a run that fails is reported after the others have finished.
    """
    try:
        import ray
    except ImportError:
        raise ImportError("run_ray needs Ray: pip install 'ray[default]' (or use run_local)") from None
    out = Path(out).resolve()
    specs = plan(study)
    with _StudyLock(out):
        return _run_ray(ray, study, specs, out, address, cpus_per_run, gpus_per_run, progress)


def _run_ray(ray, study: Study, specs: list[RunSpec], out: Path, address: str | None, cpus_per_run: float,
             gpus_per_run: float, progress: bool) -> list[dict]:
    order = run_order(specs, out)  # submitted in this order; Ray does not promise to keep it
    write_study(study, out)
    started_here = not ray.is_initialized()
    if started_here and address is None:
        # Ray nices its workers (15) by default: on a busy machine a training run would then get almost no CPU.
        os.environ.setdefault("RAY_worker_niceness", "0")
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False,
                 runtime_env={"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
                                           **sleeping_workers(), **_LOG_BAR}})
    try:
        task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_retries=0)(_execute_logged)
        threads = max(1, int(cpus_per_run))
        results, failures = [], []
        with _StudyStop(study, out) as stop:
            refs = {task.remote(s, state, str(out), threads): s for s, state in order}
            with _StudyBar(study, specs, out, progress) as bar:
                pending = list(refs)
                while pending:
                    done, pending = ray.wait(pending, num_returns=1, timeout=5.0)
                    for ref in done:
                        try:
                            results.append(ray.get(ref))
                        except Exception as err:
                            spec = refs[ref]
                            _report_failure(failures, f"{spec.path}: {err} (log: {out / spec.path / LOG_FILE})")
                    bar.refresh()
            stop.raise_if_stopped(results)
    finally:
        if started_here:
            ray.shutdown()
    _raise_failures(failures, len(specs))
    return results
