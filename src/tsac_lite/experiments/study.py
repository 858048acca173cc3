"""Studies: every combination of methods x benchmarks x seeds at one horizon, planned and recorded.

A :class:`Study` is a JSON-ready description; :func:`plan` expands it into one :class:`RunSpec` per combination, each
a validated :class:`~tsac_lite.run.config.TrainConfig` and a run directory ``OUT/<benchmark>/<method>/seed<k>``
(:mod:`tsac_lite.experiments.layout`). ``OUT/study.json`` records the study; a folder's study may grow (a longer
horizon, more seeds, methods or benchmarks) and not otherwise change (:func:`write_study`). Each run is in one state
in its folder (:func:`run_state`: new, partial or complete), and :func:`run_order` gives the order a study takes its
runs in, each with its state, worked out once per start.

Running a study is :mod:`tsac_lite.experiments.runner`, copying its small files elsewhere
:mod:`tsac_lite.experiments.export`; the built-in studies are in :mod:`tsac_lite.experiments.catalogue`.
"""

from __future__ import annotations

import collections
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Any

from tsac_lite.experiments.layout import run_path
from tsac_lite.experiments.sessions import finished
from tsac_lite.run import config as config_lib
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.files import load_json, quoted, save_json
from tsac_lite.run.rundir import RunDir

STUDY_FILE = "study.json"
REFUSED = "refused: "
"""How :func:`run_order` gives the state of a run whose folder holds another run than the study asks for, the reason
following it."""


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
        raise ConfigError(f"{what} {quoted(name)} must be a non-empty string")
    if (any(c in name for c in "/\\\0") or name in (".", "..") or PurePosixPath(name).is_absolute()
            or PureWindowsPath(name).drive):
        raise ConfigError(f"{what} {quoted(name)} must be a plain folder name: no path separator, not '.' or '..', "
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
    """'complete', 'partial' (resumable) or 'new' for ``cfg``; a ConfigError if the folder holds another run (the resume
    rule, :meth:`~tsac_lite.run.rundir.RunDir.differences`). Complete means done training to ``cfg.steps``
    (:func:`~tsac_lite.experiments.sessions.finished`)."""
    run = RunDir(run_dir)
    if not run.holds_run():
        return "new"
    refused, _ = run.differences(cfg)
    if refused:
        raise ConfigError(f"{run.path} holds a run with another config than the study asks for: "
                          f"{'; '.join(refused)}")
    return "complete" if finished(run.path, cfg.steps) else "partial"


def trained_steps(run_dir: Path) -> int:
    """Steps per task of the last evaluation written to ``run_dir/metrics.csv`` (0 if none)."""
    return RunDir(run_dir).trained_steps()


def status(study: Study, out: str | Path) -> list[tuple[RunSpec, str, int]]:
    """Each run of the study with its state and the steps it has trained so far."""
    out = Path(out)
    return [(s, run_state(out / s.path, s.config), trained_steps(out / s.path)) for s in plan(study)]


def write_study(study: Study, out: Path) -> None:
    """Record the study in OUT/study.json. A folder's study may grow (a longer horizon, more seeds, methods or
    benchmarks, a new description); any other change is refused, so every run in the folder stays one of its runs."""
    changed = study_changes(study, out)
    if changed:
        saved = load_json(out / STUDY_FILE)
        detail = ""
        if "overrides" in changed:
            detail = f" (overrides: {', '.join(config_lib.compare(saved.get('overrides', {}), study.overrides))})"
        raise ConfigError(f"{out} holds study {saved.get('name')!r}, which differs in {changed}{detail}; give the "
                          "settings it was started with (a device too: --device), or use another --out")
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / STUDY_FILE, study.to_dict())


def study_changes(study: Study, out: Path) -> list[str]:
    """How ``study`` differs from the one recorded in ``out`` beyond growing; empty if it only grew or none is."""
    path = out / STUDY_FILE
    if not path.exists():
        return []
    new, saved = study.to_dict(), load_json(path)
    changed = sorted(other_settings(study, out))
    changed += [f"methods[{m!r}] (dropped)" for m in saved.get("methods", {}) if m not in new["methods"]]
    changed += [f"{k} (dropped {sorted(set(map(str, saved.get(k, []))) - set(map(str, new[k])))})"
                for k in ("benchmarks", "seeds") if not set(map(str, saved.get(k, []))) <= set(map(str, new[k]))]
    if not {tuple(p) for p in new["exclude"]} <= {tuple(p) for p in saved.get("exclude", [])}:
        changed.append("exclude")
    if new["steps"] < saved.get("steps", 0):
        changed.append(f"steps ({saved['steps']:,} -> {new['steps']:,}: steps may only grow)")
    return changed


def other_settings(study: Study, out: Path) -> list[str]:
    """What makes the study recorded in ``out`` another study than ``study``, not a larger or smaller version of it:
    its name, its overrides, or the overrides of a method both have."""
    path = out / STUDY_FILE
    if not path.exists():
        return []
    new, saved = study.to_dict(), load_json(path)
    changed = [k for k in ("name", "overrides") if saved.get(k) != new[k]]
    return changed + [f"methods[{m!r}]" for m, o in saved.get("methods", {}).items()
                      if m in new["methods"] and new["methods"][m] != o]


def run_order(specs: list[RunSpec], out: str | Path) -> list[tuple[RunSpec, str]]:
    """The order a study takes its runs in, each with its state in ``out``: :func:`run_state`'s, or for a run folder
    holding another run :data:`REFUSED` and the reason, which that run reports when it is started. A start works the
    states out here, once, and hands each run its own.

    First the runs already begun (a checkpoint to resume from), then the other runs of the study that ``out`` records,
    then the runs it grew by (methods, seeds or benchmarks study.json does not list yet), each group in plan order. So
    a study stopped and run again finishes what it began first, and one that grew queues its new runs after those it
    had already planned. Read before the study is recorded again."""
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
            return f"{REFUSED}{err}"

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
