"""The dense rewards a run trained on, as its replay buffer holds them: per task, after mtrl's running-std scaling.

Reads each run's last checkpoint (``checkpoint.pt``: the replay buffer, which stores rewards already divided by the
running standard deviation, and the normaliser's state) and prints, per task, the normaliser's running mean and
standard deviation at that step and the stored rewards of the newest ``--last`` transitions (mean, standard
deviation, largest magnitude, mean / std): the scale the critic was fitted to. A run without reward normalisation
stores its rewards as the env gave them.

    python benchmarks/reward_scale.py ~/tsac-studies/mtsac-gap-mt10/MT10/v2-rewards/seed1 \\
        ~/tsac-studies/mtsac-gap-mt10/MT10/reset-next-obs/seed1 --last 15000
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tsac_lite.run.checkpoint import CHECKPOINT_FILE, load_checkpoint
from tsac_lite.run.replay import newest
from tsac_lite.run.rundir import RunDir


def reward_scale(run: Path, last: int) -> list[dict]:
    """One row per task of the run in ``run``: its normaliser's state and its newest ``last`` stored rewards (mean,
    standard deviation, largest magnitude, and ``offset``, mean / std: nan where they do not vary)."""
    state = load_checkpoint(run / CHECKPOINT_FILE)
    rewards, normalizer = newest(state["buffer"], "reward", last), state["reward_normalizer"]
    rows = []
    for k, task in enumerate(state["task_names"]):
        r = rewards[k].astype(np.float64)
        mean, std = float(r.mean()), float(r.std())
        rows.append({"task": task, "norm_mean": float(normalizer["mean"][k]) if normalizer else np.nan,
                     "norm_std": float(np.sqrt(normalizer["var"][k])) if normalizer else np.nan,
                     "mean": mean, "std": std, "largest": float(np.abs(r).max()),
                     "offset": mean / std if std > 0 else np.nan, "read": r.size})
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
              f"{cfg.reward_normalization}), the newest {rows[0]['read']:,} stored rewards per task:")
        print(f"  {'task':24s} {'running mean':>12s} {'running std':>12s} {'stored mean':>12s} {'stored std':>11s} "
              f"{'largest':>9s} {'mean / std':>10s}")
        for r in rows:
            print(f"  {r['task']:24s} {r['norm_mean']:12.3f} {r['norm_std']:12.4f} {r['mean']:12.2f} {r['std']:11.2f} "
                  f"{r['largest']:9.1f} {r['offset']:10.2f}")
        offsets = [r for r in rows if np.isfinite(r["offset"])]
        far = max(offsets, key=lambda r: abs(r["offset"]), default=None)
        print(f"  median over tasks: stored std {np.median([r['std'] for r in rows]):.2f}, mean / std "
              f"{np.median([r['offset'] for r in offsets]) if offsets else np.nan:.2f}; largest |mean / std| "
              + (f"{abs(far['offset']):.2f} ({far['task']})" if far else "none (no stored reward varies)") + "\n")


if __name__ == "__main__":
    main()
