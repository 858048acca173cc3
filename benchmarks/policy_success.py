"""Every final policy of an exported study, scored again by its run's success test and by the other one.

For each run holding ``policy.safetensors``: evaluated as its run evaluates it (``evaluation.evaluate_policy``), does
it give the per-task success and the return of the run's last evaluation again; and scored by the other success test
Meta-World 3.1.1 offers (``TrainConfig.success``: 'standard' or 'reward_version'), which tasks change. One line per
run; too slow for the test suite (an MT10 policy takes about 25 s per test on one thread).

    python benchmarks/policy_success.py data/results/table1-mt10-cpu

With ``--robust`` it scores each policy instead by ``tsac_lite.run.evaluation.perturbed_success`` (10 episodes per
task, observation noise 1e-4) beside the protocol's episode, names the tasks whose protocol episode differs from the
run's record, and with ``--save`` writes the scores beside the policy (``robust_score.json``). Run under
``ATEN_CPU_CAPABILITY=default`` (another CPU's vector kernels on this one) it shows which protocol episodes flip.
TSAC's policies are scored as the SP alone too (delta = 0, ``protocol_sp`` and ``perturbed_sp``). ``--methods``
keeps the runs of the methods named:

    python benchmarks/policy_success.py data/results/table1-mt10-cpu --robust --save
    python benchmarks/policy_success.py data/results/table1-mt10-cpu --robust --save --methods tsac
    ATEN_CPU_CAPABILITY=default python benchmarks/policy_success.py data/results/table1-mt10-cpu --robust
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from tsac_lite.run.envs import SUCCESS_CRITERIA
from tsac_lite.run.evaluation import evaluate_policy
from tsac_lite.run.metrics import load_metrics
from tsac_lite.run.policy import POLICY_WEIGHTS_FILE, load_policy


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("study", type=Path, help="an exported study folder (or a study folder)")
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--robust", action="store_true", help="the perturbed score instead of the other success test")
    p.add_argument("--save", action="store_true", help="with --robust: write robust_score.json beside each policy")
    p.add_argument("--methods", nargs="*", default=None, help="only the runs of these methods (default: every run)")
    args = p.parse_args()
    torch.set_num_threads(args.torch_threads)
    found = sorted(w for w in args.study.glob(f"*/*/seed*/{POLICY_WEIGHTS_FILE}")
                   if args.methods is None or w.parent.parent.name in args.methods)
    if not found:
        raise SystemExit(f"no {POLICY_WEIGHTS_FILE} under {args.study}"
                         + (f" for methods {args.methods}" if args.methods is not None else "")
                         + ": export the study with --weights")
    if args.robust:
        robust(found, args)
        return
    print("run | step | last evaluation | again, same test | return again | other test | tasks that change")
    for weights in found:
        folder = weights.parent
        policy = load_policy(folder)
        metrics = load_metrics(folder)
        cfg = policy.config
        recorded = np.array([metrics[f"eval_success/{t}"][-1] for t in policy.task_names])
        again = evaluate_policy(cfg, policy.agent)
        other_test = next(s for s in SUCCESS_CRITERIA if s != cfg.success)
        other = evaluate_policy(dataclasses.replace(cfg, success=other_test).validate(), policy.agent)
        changed = [f"{t.removesuffix('-v3')} {a:.0f}->{b:.0f}"
                   for t, a, b in zip(policy.task_names, again["success"], other["success"]) if a != b]
        same_return = np.isclose(again["return"].mean(), metrics["eval_return"][-1], rtol=1e-9, atol=0)
        same_tasks = "every task the same" if (again["success"] == recorded).all() else "tasks differ"
        print(f"{folder.relative_to(args.study)} | {policy.step:,} | {recorded.mean():.2f} | "
              f"{again['success'].mean():.2f} ({same_tasks}) | "
              f"{'the same' if same_return else 'differs'} | {other_test}: {other['success'].mean():.2f} | "
              f"{', '.join(changed) or 'none'}", flush=True)


def robust(found: list[Path], args: argparse.Namespace) -> None:
    """One line per policy: its recorded protocol success, the protocol episode again (tasks that differ named), the
    perturbed score; per-task scores saved with --save."""
    from tsac_lite.run import evaluation

    print(f"ATen CPU capability {torch.backends.cpu.get_cpu_capability()}")
    print("run | last evaluation | protocol again | tasks that differ | perturbed (10 episodes, noise 1e-4) | "
          "per task | the SP alone (TSAC): protocol, perturbed")
    for weights in found:
        folder = weights.parent
        policy = load_policy(folder)
        cfg = policy.config
        recorded = np.array([load_metrics(folder)[f"eval_success/{t}"][-1] for t in policy.task_names])
        scores = (evaluation.score_and_save(folder, policy) if args.save
                  else evaluation.robust_scores(cfg, policy.agent))
        flipped = [f"{t.removesuffix('-v3')} {a:.0f}->{b:.0f}"
                   for t, a, b in zip(policy.task_names, recorded, scores["protocol"]) if a != b]
        per_task = " ".join(f"{t.removesuffix('-v3')} {s:.1f}" for t, s in zip(policy.task_names, scores["perturbed"]))
        alone = (f"{scores['protocol_sp'].mean():.2f}, {scores['perturbed_sp'].mean():.2f}"
                 if "perturbed_sp" in scores else "—")
        print(f"{folder.relative_to(args.study)} | {recorded.mean():.2f} | {scores['protocol'].mean():.2f} | "
              f"{', '.join(flipped) or 'none'} | {scores['perturbed'].mean():.2f} | {per_task} | {alone}", flush=True)


if __name__ == "__main__":
    main()
