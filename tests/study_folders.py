"""Study folders written by hand for the tests of what is read from them: ``<benchmark>/<method>/seed<k>/`` with a
``metrics.csv`` as training writes it and, where a test needs one, a ``config.json`` of a few fields."""

import json

import numpy as np

from tsac_lite.run.metrics import MetricsLog


def write_run(folder, benchmark, method, seed, steps, success, tasks=("reach-v3", "push-v3")):
    """A metrics.csv as training writes it: per-task columns and their mean, one row per step of ``steps``, each
    with the per-task success of the matching entry of ``success``."""
    log = MetricsLog(folder / benchmark / method / f"seed{seed}" / "metrics.csv")
    log.path.parent.mkdir(parents=True)
    for step, per_task in zip(steps, success):
        row = {"env_steps": step, "eval_success": float(np.mean(per_task))}
        row.update({f"eval_success/{t}": float(s) for t, s in zip(tasks, per_task)})
        log.append(row)


def write_config(folder, benchmark, method, seed, **fields):
    """A run's config.json holding only ``fields``."""
    (folder / benchmark / method / f"seed{seed}" / "config.json").write_text(json.dumps(fields))
