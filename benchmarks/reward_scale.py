"""The dense rewards a run trained on, as its replay buffer holds them: per task, after mtrl's running-std scaling.

Reads each run's last checkpoint (``checkpoint.pt``: the replay buffer, which stores rewards already divided by the
running standard deviation, and the normaliser's state) and prints, per task, the normaliser's running mean and
standard deviation at that step and the stored rewards of the last ``--last`` transitions (mean, standard deviation,
largest): the scale the critic was fitted to. A run without reward normalisation stores its rewards as the env gave
them.

    python benchmarks/reward_scale.py ~/tsac-studies/mtsac-gap-mt10/MT10/v2-rewards/seed1 \\
        ~/tsac-studies/mtsac-gap-mt10/MT10/reset-next-obs/seed1 --last 15000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tsac_lite.run.checkpoint import CHECKPOINT_FILE, load_checkpoint
from tsac_lite.run.rundir import RunDir


def reward_scale(run: Path, last: int) -> list[dict]:
    """One row per task of the run in ``run``: its normaliser's state and its last ``last`` stored rewards."""
    state = load_checkpoint(run / CHECKPOINT_FILE)
    buffer, normalizer = state["buffer"], state["reward_normalizer"]
    size, pos = int(buffer["size"]), int(buffer["pos"])
    # The buffer is a ring per task: the newest transition sits just before pos once it has wrapped.
    order = np.arange(size) if size < int(buffer["capacity_per_task"]) else (np.arange(size) + pos) % size
    rewards = np.asarray(buffer["reward"])[:, order[-last:]]
    rows = []
    for k, task in enumerate(state["task_names"]):
        r = rewards[k]
        rows.append({"task": task, "norm_mean": float(normalizer["mean"][k]) if normalizer else np.nan,
                     "norm_std": float(np.sqrt(normalizer["var"][k])) if normalizer else np.nan,
                     "mean": float(r.mean()), "std": float(r.std()), "max": float(np.abs(r).max())})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="run folders, each with its checkpoint.pt")
    parser.add_argument("--last", type=int, default=15_000, help="stored transitions per task to read, the newest")
    args = parser.parse_args()
    if args.last < 1:
        parser.error(f"--last {args.last}: give at least 1")
    for run in args.runs:
        cfg = RunDir(run).config()
        rows = reward_scale(run, args.last)
        print(f"{run} ({cfg.algo}, reward_version {cfg.reward_version}, reward_normalization "
              f"{cfg.reward_normalization}), the last {args.last:,} stored rewards per task:")
        print(f"  {'task':24s} {'running mean':>12s} {'running std':>12s} {'stored mean':>12s} {'stored std':>11s} "
              f"{'largest':>9s} {'mean / std':>10s}")
        for r in rows:
            print(f"  {r['task']:24s} {r['norm_mean']:12.3f} {r['norm_std']:12.4f} {r['mean']:12.2f} {r['std']:11.2f} "
                  f"{r['max']:9.1f} {r['mean'] / r['std']:10.2f}")
        print(f"  median over tasks: stored std {np.median([r['std'] for r in rows]):.2f}, stored mean / std "
              f"{np.median([r['mean'] / r['std'] for r in rows]):.2f}, largest {max(r['max'] for r in rows):.1f}\n")


if __name__ == "__main__":
    main()
