"""The committed studies as yardsticks for shorter runs: what the notebooks draw their own runs over, and how a
run's settings differ from those of the committed runs it is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tsac_lite.experiments.layout import run_path
from tsac_lite.experiments.study_curves import Curves, load_curves, rows_at
from tsac_lite.run import config as config_lib
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.metrics import METRICS_FILE, load_metrics
from tsac_lite.run.rundir import RunDir

COMMITTED_STUDIES = ("table1-mt10-cpu", "tsac-diagnosis-mt10", "tsac-diagnosis", "cpu-mt10")
"""The committed study exports (folders of the repository's ``data/results/``) that a short run can be drawn over,
longest horizon first (a folder that is not there yet is skipped)."""
IGNORED_IN_COMPARISONS = ("seed", "steps", "device", "torch_threads", "checkpoint_every")
"""Config fields that never make two runs' curves incomparable: which seed, how far, where, and checkpoint cadence."""


@dataclass
class Reference:
    """One method of a committed study on one benchmark, over its seeds: what a shorter run is drawn over."""

    study: str
    folder: Path
    curves: Curves

    @property
    def label(self) -> str:
        """'<study>: <method label>, <n> seed(s), <steps> steps'."""
        c = self.curves
        seeds = f"{len(c.seeds)} seed{'s' if len(c.seeds) > 1 else ''}"
        return f"{self.study}: {c.label}, {seeds}, {int(c.steps[-1]):,} steps"

    def run_dirs(self) -> list[Path]:
        return [self.folder / run_path(self.curves.benchmark, self.curves.method, s) for s in self.curves.seeds]

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(steps, values) of one metrics.csv column: values (seeds, evaluations) on the evaluations every seed has,
        NaN where a run does not log the column."""
        steps = self.curves.steps
        rows = []
        for run_dir in self.run_dirs():
            m = load_metrics(run_dir)
            rows.append(m[name][rows_at(m["env_steps"], steps)] if name in m else np.full(len(steps), np.nan))
        return steps, np.array(rows, dtype=float)

    def wall_time_at(self, step: int) -> float:
        """Seconds the reference's runs took to reach ``step`` (their mean over seeds, interpolated between
        evaluations; NaN past their horizon): the time a run of the same settings takes on the machine they ran on."""
        steps, seconds = self.column("wall_time")
        if step > steps[-1]:
            return float("nan")
        return float(np.mean([np.interp(step, np.r_[0, steps], np.r_[0.0, s]) for s in seconds]))

    def config(self) -> TrainConfig:
        """The TrainConfig its first seed trained with (fields saved before they existed read as they trained)."""
        return RunDir(self.run_dirs()[0]).config()

    def differences(self, cfg) -> list[str]:
        """How this reference's runs were configured unlike ``cfg`` (a TrainConfig), as 'field: ours -> theirs',
        leaving out :data:`IGNORED_IN_COMPARISONS`, config sections neither algorithm reads, and the success test
        under v2 rewards (where both tests are the same)."""
        theirs = self.config()
        return config_lib.compare(cfg, theirs, may_differ=IGNORED_IN_COMPARISONS, read_by=(cfg.algo, theirs.algo),
                                  success_alike=True)


def committed_references(benchmark: str, methods: dict[str, list[str]] | None = None, *,
                         root: str | Path) -> list[Reference]:
    """The committed runs on ``benchmark`` to draw a short run over: for each study of ``methods`` ({study folder
    name: [method, ...]}; default every method of every :data:`COMMITTED_STUDIES` folder), the methods it holds, in
    the order asked. ``root`` is the folder that holds the study exports (the repository's ``data/results``); studies
    or methods not (yet) in it are skipped. A study still growing gives each method's furthest seeds, so a seed just
    started does not cut a longer reference back to its first evaluations."""
    root = Path(root)
    wanted = methods if methods is not None else {s: None for s in COMMITTED_STUDIES}
    found = []
    for study, names in wanted.items():
        folder = root / study
        if not any(folder.glob(f"{benchmark}/*/seed*/{METRICS_FILE}")):
            continue
        curves = {m: c for (m, b), c in load_curves(folder, furthest=True).items() if b == benchmark}
        for name in (names if names is not None else sorted(curves)):
            if name in curves:
                found.append(Reference(study, folder, curves[name]))
    return found
