"""TSAC's whole training loop with the reference policy update against the fused one, in alternating runs.

Each measurement is a short real run of the Table I study's TSAC (on CARE) in a fresh process, on one torch thread:
``--warmup`` random steps (not timed), then ``--updates`` steps with one update each; its figure is the loop's own
steps/s (per task) over the updating steps (``study_time.measure``). The two paths run in turn, reference first,
``--pairs`` times, and each pair gives the ratio fused / reference; the median of the ratios is the verdict.

    python benchmarks/tsac_paths.py --setting table1   # the study's CPU settings: 3 x 256, 64 per task
    python benchmarks/tsac_paths.py --setting paper    # the paper's widths and batch: 3 x 400, 128 per task
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

SETTINGS = {"table1": {}, "paper": {"sac.hidden_sizes": [400, 400, 400], "batch_size_per_task": 128}}
"""Overrides of the Table I study's TSAC config: none (its CPU scale), or the paper's widths and batch."""


def one(path: str, setting: str, warmup: int, updates: int) -> float:
    """Steps/s of one short run on ``path`` ('reference' or 'fused'), in this process."""
    import torch
    from study_time import measure

    from tsac_lite.algos.tsac import TSAC
    from tsac_lite.experiments import study as study_lib
    from tsac_lite.experiments.catalogue import load_study
    from tsac_lite.run import config as config_lib

    torch.set_num_threads(1)
    TSAC.fused = path == "fused"
    spec = next(s for s in study_lib.plan(load_study("table1-mt10-cpu")) if s.method == "tsac")
    cfg = config_lib.with_overrides(spec.config, {**SETTINGS[setting], "torch_threads": 1})
    return measure(cfg, warmup, updates)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--setting", choices=list(SETTINGS), default="table1")
    p.add_argument("--pairs", type=int, default=4)
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--updates", type=int, default=150)
    p.add_argument("--one", choices=["reference", "fused"], help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.one:
        print(one(args.one, args.setting, args.warmup, args.updates))
        return
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    here = Path(__file__).resolve()
    rates: dict[str, list[float]] = {"reference": [], "fused": []}
    print(f"setting {args.setting} {SETTINGS[args.setting]}; {args.warmup} warm-up + {args.updates} timed steps a run")
    print(f"{'pair':>4} {'reference':>10} {'fused':>10} {'fused/ref':>10}")
    for k in range(args.pairs):
        for path in ("reference", "fused"):
            out = subprocess.run([sys.executable, str(here), "--one", path, "--setting", args.setting,
                                  "--warmup", str(args.warmup), "--updates", str(args.updates)],
                                 env=env, check=True, capture_output=True, text=True).stdout
            rates[path].append(float(out.strip().splitlines()[-1]))
        print(f"{k + 1:4d} {rates['reference'][-1]:10.3f} {rates['fused'][-1]:10.3f} "
              f"{rates['fused'][-1] / rates['reference'][-1]:10.3f}", flush=True)
    ratios = [f / r for f, r in zip(rates["fused"], rates["reference"])]
    print(f"median steps/s: reference {statistics.median(rates['reference']):.3f}, fused "
          f"{statistics.median(rates['fused']):.3f}; median ratio fused/reference {statistics.median(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f})")


if __name__ == "__main__":
    main()
