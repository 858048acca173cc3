"""A study's small files copied to another folder: what the repository keeps in ``data/results/``, and what a study
goes on from on another machine (``docs/studies.md``).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from tsac_lite.experiments.layout import study_runs
from tsac_lite.experiments.sessions import PROVENANCE_FILE
from tsac_lite.experiments.study import STUDY_FILE
from tsac_lite.run.faults import FAILURE_FILE
from tsac_lite.run.files import RunFileError, atomic_write, load_json, quoted
from tsac_lite.run.metrics import METRICS_FILE
from tsac_lite.run.rundir import CONFIG_FILE, RunDir


def export(out: str | Path, dest: str | Path, *, weights: bool = False) -> Path:
    """Copy a study's small files (study.json, and each run's config, provenance and metrics) to ``dest``.

    Checkpoints stay behind. The copy is what data/results/ holds and what
    :func:`~tsac_lite.experiments.study_curves.load_curves` reads. With ``weights=True`` each finished run (its last
    checkpoint at its steps) also gets its final policy, as ``policy.safetensors`` beside ``policy.json``
    (``tsac_lite.run.policy``: the networks the policy acts with, no critic, no replay buffer), which
    :func:`tsac_lite.run.policy.load_policy` rebuilds. A run still training gets none, so a snapshot of a study that
    grows holds only final policies; a policy an earlier export left beside a run that has since grown past it is
    removed. A run that diverged and was resumed with other optimisation settings keeps its ``failure.json``, which
    says so.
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
    atomic_write(target, lambda tmp: shutil.copy2(source, tmp))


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
        raise FileExistsError(f"cannot export study {quoted(name)} to {dest}: it holds an export of "
                              f"{quoted(other) if other is not None else 'another study'}, whose files an export "
                              "would overwrite; export into an empty or new folder")
    for folder, dirs, files in os.walk(dest):
        for entry in (*dirs, *files):
            if os.path.islink(os.path.join(folder, entry)):
                raise FileExistsError(f"cannot export to {dest}: {Path(folder, entry)} is a link, which an export "
                                      "does not write through; remove it, or export into a new folder")
