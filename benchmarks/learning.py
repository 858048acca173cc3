"""Learning benchmark: does an algorithm solve a task within a step budget, for several seeds?

Trains one run per seed (in parallel processes, one torch thread each) and prints, per seed, the first evaluated
step at which eval success reached the threshold, and the wall time. Not part of the test suite.

    python benchmarks/learning.py --algo mtsac --benchmark reach-v3 --steps 30000 --seeds 1 2 3
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from tsac_lite.run.config import TrainConfig
from tsac_lite.run.metrics import load_metrics
from tsac_lite.run.training import train


def run_seed(cfg: TrainConfig, out: Path) -> tuple[int, float, list[tuple[int, float]]]:
    start = time.perf_counter()
    train(cfg, out, resume=(out / "config.json").exists(), progress=False)
    m = load_metrics(out)
    curve = [(int(s), float(v)) for s, v in zip(m["env_steps"], m["eval_success"])]
    return cfg.seed, time.perf_counter() - start, curve


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", default="mtsac")
    p.add_argument("--benchmark", default="reach-v3")
    p.add_argument("--steps", type=int, default=30_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--eval-every", type=int, default=2_500)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threshold", type=float, default=0.9)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("runs/benchmark_learning"))
    args = p.parse_args()
    base = TrainConfig(algo=args.algo, benchmark=args.benchmark, steps=args.steps, eval_every=args.eval_every,
                       eval_episodes=args.eval_episodes, checkpoint_every=args.eval_every, torch_threads=1)
    jobs = [(dataclasses.replace(base, seed=s), args.out / f"{args.algo}_{args.benchmark}_s{s}") for s in args.seeds]
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_seed, *zip(*jobs)))
    print(f"{args.algo} on {args.benchmark}, {args.steps} steps, eval every {args.eval_every} "
          f"({args.eval_episodes} episodes), threshold {args.threshold}")
    print(f"{'seed':>4} {'first step >= thr':>18} {'final success':>14} {'best':>6} {'wall s':>8}")
    for seed, wall, curve in results:
        first = next((s for s, v in curve if v >= args.threshold), None)
        print(f"{seed:>4} {str(first) if first else 'not reached':>18} {curve[-1][1]:>14.2f} "
              f"{max(v for _, v in curve):>6.2f} {wall:>8.0f}")
    print("curves (step: success):")
    for seed, _, curve in results:
        print(f"  seed {seed}: " + ", ".join(f"{s}: {v:.2f}" for s, v in curve))


if __name__ == "__main__":
    main()
