"""Where a result comes from: the commit of the source the package runs from, read once per process, the machine and
the package versions. A study records it for each session that trains a run (``tsac_lite.experiments.sessions``),
and a robust score beside the scores it made (:func:`tsac_lite.run.evaluation.save_scores`).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import platform
import subprocess
from pathlib import Path
from typing import Any


def provenance() -> dict[str, Any]:
    """Where a run is made: the commit of the source tree the package runs from (and whether it had changes), the
    machine and the package versions. Without a git checkout the commit is None.

    The commit is read once per process (:func:`source_state`), so every run a long-lived study worker trains names
    the code that worker imported, not a later state of the tree it runs from."""
    from importlib import metadata

    packages = {}
    for name in ("tsac_lite", "torch", "metaworld", "mujoco", "gymnasium", "numpy"):
        with contextlib.suppress(metadata.PackageNotFoundError):
            packages[name] = metadata.version(name)
    return {**source_state(), "host": platform.node(),
            "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {_cpu_model()}",
            "python": platform.python_version(), "packages": packages}


@functools.cache
def source_state() -> dict[str, Any]:
    """``commit`` (HEAD of the git checkout the package runs from, or None), ``dirty`` (tracked files changed) and,
    for a dirty tree, ``diff_sha256`` (the SHA-256 of ``git diff HEAD``, so the changes a run trained with can be
    told apart), read at this process's first call; a study's workers call it as they start."""
    source = Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            result = subprocess.run(["git", *args], cwd=source, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return result.stdout.strip() if result.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    state = {"commit": git("rev-parse", "HEAD"), "dirty": bool(status) if status is not None else None}
    if state["dirty"]:
        diff = git("diff", "HEAD")
        state["diff_sha256"] = hashlib.sha256(diff.encode()).hexdigest() if diff is not None else None
    return state


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"
