"""Studies: every combination of methods x benchmarks x seeds at one horizon, run on this machine or on Ray.

A :class:`Study` is a JSON-ready description; :func:`plan` expands it into one :class:`RunSpec` per combination, each
a validated :class:`~tsac_lite.run.config.TrainConfig` and a run directory ``OUT/<benchmark>/<method>/seed<k>``. Every
run calls :func:`tsac_lite.run.training.train` (the function the CLI and the notebooks call), so each is resumable:
:func:`run_local` and :func:`run_ray` skip runs that are complete, resume partial ones from their last checkpoint and
start the rest. ``OUT/study.json`` records the study; each run directory gets ``provenance.json`` (commit, machine,
package versions, the steps each session trained) next to the ``config.json`` and ``metrics.csv`` that training
writes. :func:`export` copies the small files of a study to another folder (the repository keeps them in
``data/results/``). The built-in studies are in :mod:`tsac_lite.experiments.catalogue`; reading a study folder and
reporting on it is :mod:`tsac_lite.experiments.results`.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import json
import multiprocessing
import os
import shutil
import signal
import socket
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from tqdm.auto import tqdm

from tsac_lite.run import config as config_lib
from tsac_lite.run.checkpoint import (
    CONFIG_FILE,
    METRICS_FILE,
    RunFileError,
    _atomic_write,
    _short,
    load_json,
    run_path,
    save_json,
    study_runs,
)
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.faults import FAILURE_FILE, StopRequest, TrainingStopped, utc_now
from tsac_lite.run.rundir import PROVENANCE_FILE, RunDir, provenance, source_state
from tsac_lite.run.threads import process_alive, sleeping_workers

STUDY_FILE = "study.json"
LOG_FILE = "train.log"
_LOG_BAR = {"TQDM_MININTERVAL": "30"}
"""The environment of a worker whose progress bar goes to its run's train.log: a line every 10-30 s (tqdm's monitor
thread still prints a bar left alone for 10 s), not ten a second. tqdm reads it when it is imported, so it is set
before a worker starts."""
LOCK_FILE = "study.lock"
STOP_FILE = "STOP"
"""Present in a study folder while the study is stopping: each run stops at its next checkpoint, and no new run
starts. A file, so that workers on any machine that shares the folder see it (local processes and Ray alike)."""


@dataclass
class Study:
    """Methods x benchmarks x seeds, each trained for ``steps`` steps per task."""

    name: str
    """Names the study (and its default output folder, runs/study/<name>)."""
    methods: dict[str, dict[str, Any]]
    """Method label -> config overrides for it; at least ``{"algo": ...}``. A list of algorithm names is shorthand."""
    benchmarks: list[str]
    """Meta-World benchmarks (MT10, MT50) or single tasks."""
    seeds: list[int]
    """One run per seed; the paper uses 4."""
    steps: int
    """Steps per task of every run."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config overrides applied to every run before the method's own (dotted paths: ``"sac.hidden_sizes"``)."""
    description: str = ""
    """What the study is for (shown by ``--list`` and kept in study.json)."""
    exclude: list[list[str]] = field(default_factory=list)
    """[method, benchmark] pairs left out (the paper runs no PCGrad on MT50 at the long horizon)."""

    def __post_init__(self) -> None:
        check_plain_name("study name", self.name)
        if isinstance(self.methods, (list, tuple)):
            self.methods = {m: {"algo": m} for m in self.methods}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, as study.json holds it (tuples become lists)."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Study:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"study: unknown key(s) {unknown}; valid keys are {sorted(known)}")
        missing = sorted(k for k in ("name", "methods", "benchmarks", "seeds", "steps") if k not in data)
        if missing:
            raise ConfigError(f"study: missing key(s) {missing}")
        return cls(**data)

    def with_steps(self, steps: int) -> Study:
        return dataclasses.replace(self, steps=steps)


def check_plain_name(what: str, name: Any) -> None:
    """A ConfigError unless ``name`` is a plain folder name: a non-empty string with no path separator, not '.' or
    '..', not absolute and without a drive. A study's name becomes the folder runs/study/<name>, a method's label
    the folder of its runs: neither may lead elsewhere (``--out`` is how another folder is chosen)."""
    if not isinstance(name, str) or not name:
        raise ConfigError(f"{what} {_short(name)} must be a non-empty string")
    if (any(c in name for c in "/\\\0") or name in (".", "..") or PurePosixPath(name).is_absolute()
            or PureWindowsPath(name).drive):
        raise ConfigError(f"{what} {_short(name)} must be a plain folder name: no path separator, not '.' or '..', "
                          "not absolute (choose the folder with --out)")


@dataclass
class RunSpec:
    """One run of a study: its labels, its full config and its directory relative to the study's folder."""

    method: str
    benchmark: str
    seed: int
    config: TrainConfig

    @property
    def path(self) -> Path:
        return run_path(self.benchmark, self.method, self.seed)


def plan(study: Study) -> list[RunSpec]:
    """Every run of the study, each config built and validated (a bad override fails here, before any training)."""
    if not study.methods or not study.benchmarks or not study.seeds:
        raise ConfigError(f"study {study.name!r}: methods, benchmarks and seeds must each name at least one")
    for field_name in ("benchmarks", "seeds"):
        counts = collections.Counter(str(v) for v in getattr(study, field_name))
        repeated = sorted(v for v, n in counts.items() if n > 1)
        if repeated:
            raise ConfigError(f"study {study.name!r}: {field_name} names {repeated} more than once (each run would be "
                              "trained twice, into one folder)")
    for label in study.methods:
        check_plain_name(f"study {study.name!r}: method label", label)
        if label.startswith("."):
            raise ConfigError(f"study {study.name!r}: method label {label!r} must be a plain folder name")
    specs = []
    for method, method_overrides in study.methods.items():
        if "algo" not in method_overrides:
            raise ConfigError(f"study {study.name!r}: method {method!r} must set 'algo'")
    excluded = {tuple(pair) for pair in study.exclude}
    for pair in excluded:
        if len(pair) != 2 or pair[0] not in study.methods or pair[1] not in study.benchmarks:
            raise ConfigError(f"study {study.name!r}: exclude entry {list(pair)} must be [method, benchmark] of "
                              f"this study")
    for seed in study.seeds:  # seed-major order: a study cut short has every method and benchmark at its first seeds
        for benchmark in study.benchmarks:
            for method, method_overrides in study.methods.items():
                if (method, benchmark) in excluded:
                    continue
                overrides = {**study.overrides, **method_overrides, "benchmark": benchmark, "seed": seed,
                             "steps": study.steps}
                cfg = config_lib.with_overrides(TrainConfig(), overrides)
                try:
                    cfg.validate()
                except ConfigError as err:
                    raise ConfigError(f"study {study.name!r}, {method} on {benchmark} seed {seed}: {err}") from None
                specs.append(RunSpec(method, benchmark, seed, cfg))
    return specs


def run_state(run_dir: Path, cfg: TrainConfig) -> str:
    """'complete', 'partial' (resumable) or 'new' (:meth:`~tsac_lite.run.rundir.RunDir.state`)."""
    return RunDir(run_dir).state(cfg)


def trained_steps(run_dir: Path) -> int:
    """Steps per task of the last evaluation written to ``run_dir/metrics.csv`` (0 if none)."""
    return RunDir(run_dir).trained_steps()


def execute(spec: RunSpec, out: str | Path, *, progress: bool = True, torch_threads: int | None = None) -> dict:
    """Run (or resume, or skip) one run of a study; return its summary. This is what a worker or a Ray task calls.

    While ``out/STOP`` exists a run that has not started does not start, and one that trains stops at its next
    checkpoint (:class:`tsac_lite.run.faults.TrainingStopped`)."""
    run_dir = Path(out) / spec.path
    stop_file = Path(out) / STOP_FILE
    state = run_state(run_dir, spec.config)
    if state == "complete":
        return _summary(spec, run_dir, "skipped (complete)")
    if stop_file.exists():
        return _summary(spec, run_dir, "not started (stopping)")
    from tsac_lite.run.training import train

    run_dir.mkdir(parents=True, exist_ok=True)
    folder = RunDir(run_dir)
    # from_step: the last evaluation on record. A resume goes on from the last checkpoint, which may be before it
    # (after a kill) or after it (a polite stop checkpoints at the episode's end, between two evaluations).
    record = {**provenance(), "started": utc_now(), "from_step": folder.trained_steps()}
    history = folder.sessions()
    folder.record_session([*history, record])
    try:
        train(spec.config, run_dir, resume=state == "partial", progress=progress, stop_file=stop_file,
              torch_threads=torch_threads)
    except TrainingStopped as stopped:
        record.update(stopped=utc_now(), to_step=stopped.step)
        folder.record_session([*history, record])
        raise
    record.update(finished=utc_now(), to_step=folder.trained_steps())
    folder.record_session([*history, record])
    return _summary(spec, run_dir, "resumed" if state == "partial" else "trained")


def _summary(spec: RunSpec, run_dir: Path, what: str) -> dict:
    return {"run": str(spec.path), "status": what, "steps": trained_steps(run_dir)}


def _write_study(study: Study, out: Path) -> None:
    """Record the study in OUT/study.json. A folder's study may grow (a longer horizon, more seeds, methods or
    benchmarks, a new description); any other change is refused, so every run in the folder stays one of its runs."""
    changed = _study_changes(study, out)
    if changed:
        saved = load_json(out / STUDY_FILE)
        detail = ""
        if "overrides" in changed:
            detail = f" (overrides: {', '.join(config_lib.compare(saved.get('overrides', {}), study.overrides))})"
        raise ConfigError(f"{out} holds study {saved.get('name')!r}, which differs in {changed}{detail}; give the "
                          "settings it was started with (a device too: --device), or use another --out")
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / STUDY_FILE, study.to_dict())


def _study_changes(study: Study, out: Path) -> list[str]:
    """How ``study`` differs from the one recorded in ``out`` beyond growing; empty if it only grew or none is."""
    path = out / STUDY_FILE
    if not path.exists():
        return []
    new, saved = study.to_dict(), load_json(path)
    changed = sorted(_other_settings(study, out))
    changed += [f"methods[{m!r}] (dropped)" for m in saved.get("methods", {}) if m not in new["methods"]]
    changed += [f"{k} (dropped {sorted(set(map(str, saved.get(k, []))) - set(map(str, new[k])))})"
                for k in ("benchmarks", "seeds") if not set(map(str, saved.get(k, []))) <= set(map(str, new[k]))]
    if not {tuple(p) for p in new["exclude"]} <= {tuple(p) for p in saved.get("exclude", [])}:
        changed.append("exclude")
    if new["steps"] < saved.get("steps", 0):
        changed.append(f"steps ({saved['steps']:,} -> {new['steps']:,}: steps may only grow)")
    return changed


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
    other_settings = _other_settings(study, out)
    if not other_settings:
        changes = _study_changes(study, out)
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


def _other_settings(study: Study, out: Path) -> list[str]:
    """What makes the study recorded in ``out`` another study than ``study``, not a larger or smaller version of it:
    its name, its overrides, or the overrides of a method both have."""
    path = out / STUDY_FILE
    if not path.exists():
        return []
    new, saved = study.to_dict(), load_json(path)
    changed = [k for k in ("name", "overrides") if saved.get(k) != new[k]]
    return changed + [f"methods[{m!r}]" for m, o in saved.get("methods", {}).items()
                      if m in new["methods"] and new["methods"][m] != o]


def status(study: Study, out: str | Path) -> list[tuple[RunSpec, str, int]]:
    """Each run of the study with its state and the steps it has trained so far."""
    out = Path(out)
    return [(s, run_state(out / s.path, s.config), trained_steps(out / s.path)) for s in plan(study)]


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


def run_order(specs: list[RunSpec], out: str | Path) -> list[tuple[RunSpec, str]]:
    """The order a study takes its runs in, each with its state in ``out`` (:func:`run_state`'s, or the reason a run
    folder holding another run is refused, which that run reports when it is started): first the runs already begun
    (a checkpoint to resume from), then the other runs of the study that ``out`` records, then the runs it grew by
    (methods, seeds or benchmarks study.json does not list yet), each group in plan order. So a study stopped and run
    again finishes what it began first, and one that grew queues its new runs after those it had already planned.
    Read before the study is recorded again."""
    out = Path(out)
    try:
        saved = Study.from_dict(load_json(out / STUDY_FILE)) if (out / STUDY_FILE).exists() else None
        recorded = {str(s.path) for s in plan(saved)} if saved else None
    except (ConfigError, OSError, ValueError):  # an unreadable record: plan order after the runs begun
        recorded = None

    def state(spec: RunSpec) -> str:
        try:
            return run_state(out / spec.path, spec.config)
        except ConfigError as err:
            return f"refused: {err}"

    def group(item: tuple[RunSpec, str]) -> int:
        spec, run = item
        return 0 if run == "partial" else 1 if recorded is None or str(spec.path) in recorded else 2

    return sorted(((spec, state(spec)) for spec in specs), key=group)  # a stable sort keeps plan order in a group


def select(specs: list[RunSpec], *, methods: list[str] | None = None, seeds: list[int] | None = None
           ) -> list[RunSpec]:
    """The runs of ``specs`` of the given methods and seeds (all of either when None), in their order; a method or
    seed the study does not have is a :class:`ValueError` naming the valid ones."""
    for name, given, valid in (("method", methods, list(dict.fromkeys(s.method for s in specs))),
                               ("seed", seeds, sorted({s.seed for s in specs}))):
        unknown = [v for v in given or [] if v not in valid]
        if unknown:
            raise ValueError(f"{name}(s) {unknown} not in this study; its {name}s are {valid}")
    return [s for s in specs if (methods is None or s.method in methods) and (seeds is None or s.seed in seeds)]


def run_local(study: Study, out: str | Path, *, workers: int | None = None, progress: bool = True,
              methods: list[str] | None = None, seeds: list[int] | None = None) -> list[dict]:
    """Run the study on this machine, ``workers`` runs at a time (default: one per core), each on its own process,
    in :func:`run_order`'s order. ``methods`` and ``seeds`` restrict this start to those runs (:func:`select`); the
    folder's study.json records the whole study all the same.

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
    _write_study(study, out)
    results, failures = [], []
    with _StudyStop(study, out) as stop:
        if workers == 1:
            for spec, _ in order:
                try:
                    results.append(execute(spec, out, progress=progress))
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
        todo = [s for s, state in order if state != "complete"]
        threads = max(1, (os.cpu_count() or 1) // workers)
        os.environ.update(sleeping_workers())  # read when a worker's torch loads
        for name, value in _LOG_BAR.items():
            os.environ.setdefault(name, value)
        context = multiprocessing.get_context("spawn")  # a fresh interpreter per worker: no forked torch or MuJoCo
        pool = concurrent.futures.ProcessPoolExecutor(workers, mp_context=context, initializer=_start_worker)
        try:
            futures = {pool.submit(_execute_logged, s, str(out), threads): s for s in todo}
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


def _execute_logged(spec: RunSpec, out: str, torch_threads: int) -> dict:
    """execute() with stdout and stderr (the progress bar) appended to the run's train.log."""
    run_dir = Path(out) / spec.path
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / LOG_FILE).open("a") as log, contextlib.redirect_stderr(log), contextlib.redirect_stdout(log):
        try:
            return execute(spec, out, progress=True, torch_threads=torch_threads)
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
    specs = [spec for spec, _ in run_order(specs, out)]  # submitted in this order; Ray does not promise to keep it
    _write_study(study, out)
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
            refs = {task.remote(s, str(out), threads): s for s in specs}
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


def export(out: str | Path, dest: str | Path, *, weights: bool = False) -> Path:
    """Copy a study's small files (study.json, and each run's config, provenance and metrics) to ``dest``.

    Checkpoints stay behind. The copy is what data/results/ holds and what ``results.load_curves`` reads. With
    ``weights=True`` each finished run (its last checkpoint at its steps) also gets its final policy, as
    ``policy.safetensors`` beside ``policy.json`` (``tsac_lite.run.policy``: the networks the policy acts with, no
    critic, no replay buffer), which :func:`tsac_lite.run.policy.load_policy` rebuilds. A run still training gets
    none, so a snapshot of a study that grows holds only final policies; a policy an earlier export left beside a run
    that has since grown past it is removed. A run that diverged and was resumed with other optimisation settings
    keeps its ``failure.json``, which says so.
    """
    out, dest = Path(out), Path(dest)
    if not (out / STUDY_FILE).exists():
        raise FileNotFoundError(f"{out / STUDY_FILE} does not exist: {out} is not a study folder")
    from tsac_lite.run.policy import POLICY_CONFIG_FILE, POLICY_WEIGHTS_FILE, export_run_policy

    _check_export_folder(out, dest, load_json(out / STUDY_FILE).get("name"))
    dest.mkdir(parents=True, exist_ok=True)
    _copy(out / STUDY_FILE, dest / STUDY_FILE)
    for run in study_runs(out):
        run_dir = run.path
        target = dest / run_dir.relative_to(out)
        target.mkdir(parents=True, exist_ok=True)
        for name in (CONFIG_FILE, PROVENANCE_FILE, METRICS_FILE, FAILURE_FILE):
            if (run_dir / name).exists():
                _copy(run_dir / name, target / name)
            elif name == FAILURE_FILE:
                (target / name).unlink(missing_ok=True)  # an earlier export's, of a run trained anew since
        written = weights and export_run_policy(run_dir, target, finished_only=True) is not None
        spec = target / POLICY_CONFIG_FILE
        if not written and spec.exists() and load_json(spec).get("step", 0) < RunDir(target).config().steps:
            for name in (POLICY_CONFIG_FILE, POLICY_WEIGHTS_FILE):
                (target / name).unlink(missing_ok=True)
    return dest


def _copy(source: Path, target: Path) -> None:
    """Copy ``source`` to ``target`` through a temporary file renamed into place: a link at ``target`` is replaced,
    never written through."""
    _atomic_write(target, lambda tmp: shutil.copy2(source, tmp))


def _check_export_folder(out: Path, dest: Path, name: Any) -> None:
    """A FileExistsError unless ``dest`` may receive an export of the study in ``out``, named ``name``: a folder that
    does not exist yet, an empty one, or an earlier export of the same study (its study.json names it), with no link
    anywhere inside it, and neither the study folder itself nor a folder within it."""
    if dest.is_symlink():
        raise FileExistsError(f"cannot export to {dest}: it is a link; give the folder it points to, or another")
    if dest.exists() and not dest.is_dir():
        raise FileExistsError(f"cannot export to {dest}: it is a file, not a folder")
    source, target = out.resolve(), dest.resolve()
    if target == source or source in target.parents:
        raise FileExistsError(f"cannot export {out} to {dest}: that is the study folder itself, or inside it")
    if not dest.exists() or not any(dest.iterdir()):
        return
    recorded = dest / STUDY_FILE
    if not recorded.is_file() or recorded.is_symlink():
        raise FileExistsError(f"cannot export to {dest}: it holds files and no {STUDY_FILE}, so it is not an earlier "
                              "export of this study; export into an empty or new folder")
    try:
        other = load_json(recorded).get("name")
    except (OSError, ValueError, AttributeError, RunFileError):
        other = None
    if other != name:
        raise FileExistsError(f"cannot export study {_short(name)} to {dest}: it holds an export of "
                              f"{_short(other) if other is not None else 'another study'}, whose files an export "
                              "would overwrite; export into an empty or new folder")
    for folder, dirs, files in os.walk(dest):
        for entry in (*dirs, *files):
            if os.path.islink(os.path.join(folder, entry)):
                raise FileExistsError(f"cannot export to {dest}: {Path(folder, entry)} is a link, which an export "
                                      "does not write through; remove it, or export into a new folder")
