"""What bf16 does to what the agents compute and learn, against fp32.

1. Numerics: from one initial state and one fixed MT10-shaped batch, K updates at fp32 and at bf16 with the same
   random draws; the relative difference of each logged loss and of Q at updates 1, 10 and K, and of the parameters
   after K updates (relative to their norm and to how far fp32 moved them). As a yardstick for "numerical noise", the
   same figures for fp32 on 1 thread against fp32 on 2 threads.
2. Learning: MT-SAC and TSAC on reach-v3, the same seeds at fp32 and bf16 (one run per process, one thread each);
   per seed the best and final evaluation success, the first evaluated step with success >= 0.8, and wall time.
   Runs resume from their checkpoints, so the script can be stopped and started again with the same --out.

    python benchmarks/precision.py numerics [--updates 50]
    python benchmarks/precision.py learning [--steps 30000] [--seeds 1 2 3] [--workers 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import dataclasses
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import torch
from throughput import synthetic_batch

from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.metrics import load_metrics
from tsac_lite.run.training import train

NUMERIC_ALGOS = ("mtsac", "tsac-care")
LEARNING_ALGOS = ("mtsac", "tsac")


def trajectory(algo: str, precision: str, updates: int, threads: int) -> tuple[list[dict], dict]:
    """The metrics of ``updates`` updates on one fixed batch and the parameters after them."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    agent = make_agent(TrainConfig(algo=algo, precision=precision), 49, 4, 10)
    start = {k: v.detach().clone() for k, v in agent.state_dict().items()}
    batch = synthetic_batch()
    torch.manual_seed(1)
    metrics = [{k: float(v) for k, v in agent.update(batch).items()} for _ in range(updates)]
    return metrics, {"start": start, "end": {k: v.detach().clone() for k, v in agent.state_dict().items()}}


def _relative(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def compare(label: str, run: tuple, ref: tuple, updates: int) -> None:
    (m, p), (m_ref, p_ref) = run, ref
    keys = [k for k in m_ref[0] if "loss" in k or k in ("q", "q_sparse")]
    print(f"  {label}")
    for k in keys:
        cells = ", ".join(f"{i + 1}: {_relative(m[i][k], m_ref[i][k]):.1e}" for i in (0, 9, updates - 1)
                          if i < updates)
        print(f"    {k:>22}  relative difference at update {cells}")
    params = [k for k in p_ref["end"] if p_ref["end"][k].is_floating_point() and "target" not in k]
    diff = sum((p["end"][k] - p_ref["end"][k]).pow(2).sum() for k in params).sqrt()
    norm = sum(p_ref["end"][k].pow(2).sum() for k in params).sqrt()
    moved = sum((p_ref["end"][k] - p_ref["start"][k]).pow(2).sum() for k in params).sqrt()
    print(f"    parameters after {updates} updates: |diff| / |params| = {diff / norm:.1e}, "
          f"|diff| / |fp32's own change| = {diff / moved:.1e}")


def numerics(updates: int) -> None:
    print(f"numerics: {updates} updates on one fixed batch of 1280 (MT10 shapes, 3 x 400), the same random draws")
    for algo in NUMERIC_ALGOS:
        print(f"\n{algo}")
        ref = trajectory(algo, "fp32", updates, threads=1)
        compare("bf16 vs fp32 (1 thread each)", trajectory(algo, "bf16", updates, threads=1), ref, updates)
        compare("yardstick: fp32 on 2 threads vs fp32 on 1 thread", trajectory(algo, "fp32", updates, threads=2),
                ref, updates)


def run_one(cfg: TrainConfig, out: Path) -> tuple[TrainConfig, float, list[tuple[int, float]]]:
    """Train (or resume, or just read) one run; its config, its training wall time and its success curve."""
    done = (out / "metrics.csv").exists() and int(load_metrics(out)["env_steps"][-1]) >= cfg.steps
    if not done:
        train(cfg, out, resume=(out / "config.json").exists(), progress=False)
    m = load_metrics(out)
    curve = [(int(s), float(v)) for s, v in zip(m["env_steps"], m["eval_success"])]
    return cfg, float(m["wall_time"][-1]), curve


def learning(args: argparse.Namespace) -> None:
    base = TrainConfig(benchmark="reach-v3", steps=args.steps, eval_every=args.eval_every,
                       eval_episodes=args.eval_episodes, checkpoint_every=args.eval_every, torch_threads=1)
    jobs = []
    for algo in args.algos:
        for seed in args.seeds:  # seed-major within an algorithm: both precisions of a seed run side by side
            for precision in ("fp32", "bf16"):
                cfg = dataclasses.replace(base, algo=algo, seed=seed, precision=precision)
                jobs.append((cfg, args.out / f"{algo}_{precision}_s{seed}"))
    with ProcessPoolExecutor(args.workers) as pool:
        results = list(pool.map(run_one, *zip(*jobs)))
    print(f"learning on reach-v3: {args.steps} steps, eval every {args.eval_every} steps ({args.eval_episodes} "
          "episodes, deterministic), one thread per run")
    print(f"{'algo':>6} {'seed':>4} {'precision':>9} {'best':>5} {'final':>5} {'first >= 0.8':>12} {'wall s':>7}")
    for cfg, wall, curve in results:
        first = next((s for s, v in curve if v >= 0.8), None)
        print(f"{cfg.algo:>6} {cfg.seed:>4} {cfg.precision:>9} {max(v for _, v in curve):>5.2f} {curve[-1][1]:>5.2f} "
              f"{str(first) if first else '-':>12} {wall:>7.0f}")
    for algo in args.algos:
        for precision in ("fp32", "bf16"):
            rows = [(max(v for _, v in c), c[-1][1]) for cfg, _, c in results
                    if cfg.algo == algo and cfg.precision == precision]
            print(f"  {algo} {precision}: mean best {sum(r[0] for r in rows) / len(rows):.2f}, "
                  f"mean final {sum(r[1] for r in rows) / len(rows):.2f} over {len(rows)} seeds")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="part", required=True)
    n = sub.add_parser("numerics")
    n.add_argument("--updates", type=int, default=50)
    le = sub.add_parser("learning")
    le.add_argument("--algos", nargs="+", default=list(LEARNING_ALGOS))
    le.add_argument("--steps", type=int, default=30_000)
    le.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    le.add_argument("--eval-every", type=int, default=2_500)
    le.add_argument("--eval-episodes", type=int, default=10)
    le.add_argument("--workers", type=int, default=2)
    le.add_argument("--out", type=Path, default=Path("runs/benchmark_precision"))
    args = p.parse_args()
    if args.part == "numerics":
        numerics(args.updates)
    else:
        learning(args)


if __name__ == "__main__":
    main()
