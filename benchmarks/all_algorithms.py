"""Every algorithm trains, resumes and logs on a benchmark (MT50 by default; too slow for the test suite).

For each ``--algo`` value: a short run, a resume that extends it, and a check of metrics.csv; prints one line per
algorithm with the seconds it took and the logged columns.

    python benchmarks/all_algorithms.py --benchmark MT50
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from tsac_lite.algos.registry import ALGORITHMS
from tsac_lite.run.config import SACConfig, TrainConfig
from tsac_lite.run.envs import task_names
from tsac_lite.run.metrics import MetricsLog
from tsac_lite.run.training import train


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--benchmark", default="MT50")
    p.add_argument("--algos", nargs="+", default=list(ALGORITHMS))
    args = p.parse_args()
    root = Path(tempfile.mkdtemp())
    n_tasks = len(task_names(args.benchmark))
    try:
        for algo in args.algos:
            start = time.perf_counter()
            cfg = TrainConfig(algo=algo, benchmark=args.benchmark, steps=20, warmup_steps=10, max_episode_steps=10,
                              checkpoint_every=10, eval_every=20, eval_episodes=1, batch_size_per_task=4,
                              sac=SACConfig(hidden_sizes=(32, 32)))
            train(cfg, root / algo, progress=False)
            cfg.steps = 30
            train(cfg, root / algo, resume=True, progress=False)
            rows = MetricsLog(root / algo / "metrics.csv").rows()
            per_task = [k for k in rows[0] if k.startswith("eval_success/")]
            assert [int(r["env_steps"]) for r in rows] == [20, 30], rows
            assert len(per_task) == n_tasks
            print(f"{algo:10s} ok  {time.perf_counter() - start:6.0f} s  {len(rows[0])} columns, "
                  f"{len(per_task)} per-task success columns, final eval_success {float(rows[-1]['eval_success']):.2f}")
    finally:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
