"""Where a study's runs live in its folder (and in an export of it): ``<benchmark>/<method>/seed<k>/``, each a run
directory (:class:`~tsac_lite.run.rundir.RunDir`). The study folder itself holds ``study.json``
(:mod:`tsac_lite.experiments.study`) and, while a study trains there, ``study.lock`` and ``STOP``
(:mod:`tsac_lite.experiments.runner`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tsac_lite.run.rundir import CONFIG_FILE


@dataclass(frozen=True)
class StudyRun:
    """Where one run of a study lives: ``<benchmark>/<method>/seed<k>/`` under the study folder."""

    benchmark: str
    method: str
    seed: int
    path: Path


def run_path(benchmark: str, method: str, seed: int) -> Path:
    """A run's folder within a study folder."""
    return Path(benchmark) / method / f"seed{seed}"


def study_runs(folder: str | Path, holding: str = CONFIG_FILE) -> list[StudyRun]:
    """The runs of a study folder (or its export) whose folder holds the file ``holding``, sorted by path."""
    runs = []
    for path in sorted(Path(folder).glob(f"*/*/seed*/{holding}")):
        run_dir = path.parent
        seed = run_dir.name.removeprefix("seed")
        if seed.isdigit():
            runs.append(StudyRun(run_dir.parent.parent.name, run_dir.parent.name, int(seed), run_dir))
    return runs
