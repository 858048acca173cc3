"""How long a study takes on this machine: measured steps/s of a short real run per (method, benchmark), projected.

For each method and benchmark of the study (optionally a subset), trains one short run with the study's own config
(warm-up cut to ``--warmup`` steps, then ``--updates`` steps with their updates) on ``--device``, reads the training
loop's steps/s (evaluation excluded) and projects the study's training time: every run of that group for
``study.steps`` steps, one run at a time on this device. Evaluation adds time on top (not projected here).

    python benchmarks/study_time.py paper-long --device cuda
    python benchmarks/study_time.py paper-short --methods tsac mtsac --benchmarks MT10 --device cpu
    python benchmarks/study_time.py table1-mt10-cpu --methods pcgrad --set pcgrad.gradient_method=loop
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import torch

from tsac_lite.experiments import study as study_lib
from tsac_lite.experiments.catalogue import load_study
from tsac_lite.run import config as config_lib
from tsac_lite.run.metrics import load_metrics
from tsac_lite.run.training import train


def measure(cfg, warmup: int, updates: int) -> float:
    """Steps/s (per task) of the training loop after a short warm-up, for ``cfg`` cut to warmup + updates steps.

    An evaluation at the end of the warm-up restarts the loop's clock, so the last row's steps/s covers updating
    steps only (the last ``warmup`` of them, or all when ``updates <= warmup``). A burst of updates at the end of the
    warm-up (``warmup_updates``, mtrl's 1,500) is left out: it is paid once per run, not per step."""
    short = config_lib.with_overrides(cfg, {
        "steps": warmup + updates, "warmup_steps": warmup, "warmup_updates": 0, "eval_every": warmup,
        "eval_episodes": 1,
        "checkpoint_every": cfg.max_episode_steps * (1 + (warmup + updates) // cfg.max_episode_steps),
        "buffer_capacity": min(cfg.buffer_capacity, 100_000)})
    out = Path(tempfile.mkdtemp()) / "run"
    try:
        train(short.validate(), out, progress=False)
        return float(load_metrics(out)["steps_per_second"][-1])
    finally:
        shutil.rmtree(out.parent)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("study", help="a built-in study name or a study JSON file")
    p.add_argument("--device", default="cpu")
    p.add_argument("--methods", nargs="*", default=None, help="only these methods of the study")
    p.add_argument("--benchmarks", nargs="*", default=None, help="only these benchmarks of the study")
    p.add_argument("--warmup", type=int, default=200, help="warm-up steps of each short run (not timed)")
    p.add_argument("--updates", type=int, default=100, help="timed steps (one update each at utd 1)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="a config field set in every measured run, its value JSON or a plain string (repeatable; "
                        "e.g. pcgrad.gradient_method=loop)")
    args = p.parse_args()
    overrides = {}
    for item in args.set:
        field, sep, raw = item.partition("=")
        if not sep or not field:
            p.error(f"--set {item!r} is not FIELD=VALUE")
        try:
            overrides[field] = json.loads(raw)
        except ValueError:
            overrides[field] = raw
    if args.threads:
        torch.set_num_threads(args.threads)

    study = load_study(args.study)
    specs = study_lib.plan(study)
    cuda = args.device.startswith("cuda")
    device_name = torch.cuda.get_device_name() if cuda else f"cpu, {torch.get_num_threads()} threads"
    print(f"study {study.name}: {study.description}")
    print(f"device {args.device} ({device_name}); short runs of {args.warmup} warm-up + {args.updates} timed steps"
          + "".join(f", {k} = {v!r}" for k, v in overrides.items()) + "\n")
    print(f"{'method':>14} {'benchmark':>9} {'steps/s':>9} {'runs':>5} {'hours per run':>14} {'hours, all runs':>16}")
    total, covered = 0.0, 0
    groups = {}
    for s in specs:
        groups.setdefault((s.method, s.benchmark), []).append(s)
    for (method, benchmark), group in groups.items():
        if (args.methods and method not in args.methods) or (args.benchmarks and benchmark not in args.benchmarks):
            continue
        try:
            cfg = config_lib.with_overrides(group[0].config, {"device": args.device, **overrides}).validate()
        except config_lib.ConfigError as err:
            p.error(str(err))
        rate = measure(cfg, args.warmup, args.updates)
        hours = study.steps / rate / 3600
        total += hours * len(group)
        covered += len(group)
        print(f"{method:>14} {benchmark:>9} {rate:9.2f} {len(group):5d} {hours:14.1f} {hours * len(group):16.1f}")
    print(f"\n{covered} of {len(specs)} runs measured: {total:,.1f} hours of training one run at a time on this device "
          f"({total / 24:.1f} days), evaluation not included")


if __name__ == "__main__":
    main()
