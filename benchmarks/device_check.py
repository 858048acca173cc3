"""Updates/s and whole-loop steps/s of mtsac, care and tsac-care on one torch device at the paper's MT10 settings
(3 x 400, 128 per task, 500-step episodes), at each precision, with the hours a 150k-step run would take.

    python benchmarks/device_check.py [--device cuda] [--updates 30] [--loop-steps 300] [--json FILE]

This is what ``benchmarks/gpu_check.sh`` runs on a GPU machine; on the CPU, ``benchmarks/throughput.py`` measures
more (threads, sharing, the eager reference). ``--json`` writes the figures to FILE, rewritten after each row, so a
run stopped part-way leaves the rows it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

import torch
from throughput import PAPER_LOOP_ALGOS, loop_rate, paper_config, synthetic_batch

from tsac_lite.algos.precision import PRECISIONS, supports_bf16
from tsac_lite.run.agents import make_agent


def update_rate(algo: str, precision: str, device: torch.device, updates: int) -> float:
    """Updates/s on one fixed batch already on the device (best of 3), synchronising the device around each timing."""
    agent = make_agent(dataclasses.replace(paper_config(algo, precision=precision), device=str(device)), 49, 4, 10)
    batch = synthetic_batch().to(device)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for _ in range(3):
        agent.update(batch)
    best = 0.0
    for _ in range(3):
        sync()
        start = time.perf_counter()
        for _ in range(updates):
            agent.update(batch)
        sync()
        best = max(best, updates / (time.perf_counter() - start))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--updates", type=int, default=30)
    p.add_argument("--loop-steps", type=int, default=300, help="loop steps timed after the warm-up, per run")
    p.add_argument("--algos", nargs="+", default=list(PAPER_LOOP_ALGOS))
    p.add_argument("--json", type=Path, help="write the figures to this file as well")
    args = p.parse_args()
    for flag in ("updates", "loop_steps"):
        if getattr(args, flag) < 1:
            p.error(f"--{flag.replace('_', '-')} {getattr(args, flag)}: must be at least 1")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit(f"--device {args.device}: this torch ({torch.__version__}) sees no CUDA device")
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    precisions = [q for q in PRECISIONS if q == "fp32" or supports_bf16(device)]
    print(f"device: {name}; torch {torch.__version__}; precisions: {', '.join(precisions)}")
    cfg = paper_config(args.algos[0])
    figures = {"device": name, "torch": torch.__version__, "cuda": torch.version.cuda,
               "python": platform.python_version(), "precisions": precisions,
               "settings": {"benchmark": cfg.benchmark, "hidden_sizes": list(cfg.sac.hidden_sizes),
                            "batch_size_per_task": cfg.batch_size_per_task,
                            "max_episode_steps": cfg.max_episode_steps, "updates_timed": args.updates,
                            "loop_steps_timed": args.loop_steps},
               "rows": []}
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2) + "\n")
    print(f"{'algo':>10} {'precision':>9} {'updates/s':>10} {'loop steps/s':>13} {'150k steps':>11}")
    for precision in precisions:
        for algo in args.algos:
            updates = update_rate(algo, precision, device, args.updates)
            cfg = dataclasses.replace(paper_config(algo, precision=precision), device=str(device))
            steps = loop_rate(cfg, args.loop_steps)
            hours = 150_000 / steps / 3600
            print(f"{algo:>10} {precision:>9} {updates:>10.1f} {steps:>13.1f} {hours:>9.1f} h", flush=True)
            figures["rows"].append({"algo": algo, "precision": precision, "updates_per_s": round(updates, 2),
                                    "loop_steps_per_s": round(steps, 2), "hours_per_150k_steps": round(hours, 2)})
            if args.json:
                args.json.write_text(json.dumps(figures, indent=2) + "\n")


if __name__ == "__main__":
    main()
