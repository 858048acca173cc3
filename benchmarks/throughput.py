"""Throughput on MT10 at the default config, all figures from one run of this script.

1. raw vector-env steps/s with random actions (no learning, no buffer);
2. the training loop's collection steps/s (policy acting, buffer writes; updates switched off);
3. updates/s of every algorithm's update at batch 1280 (128 per task), 1 and 2 torch threads, beside a plain
   eager MT-SAC reference update written here (two critics as two separate modules, one backward per loss through
   everything, as mtrl does), and each algorithm's cost relative to our MT-SAC in the same run.

    python benchmarks/throughput.py [--env-steps 1500] [--updates 40] [--skip-env]
"""

from __future__ import annotations

import argparse
import copy
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tsac_lite.agents import ALGORITHMS, make_agent
from tsac_lite.checkpoint import load_metrics
from tsac_lite.config import TrainConfig
from tsac_lite.envs import MultiTaskEnv
from tsac_lite.networks import mlp
from tsac_lite.replay import Batch


def raw_env_rate(steps: int) -> float:
    with MultiTaskEnv("MT10", seed=0) as env:
        rng = np.random.default_rng(0)
        env.reset()
        start = time.perf_counter()
        for _ in range(steps):
            result = env.step(rng.uniform(-1, 1, size=(10, 4)))
            if result.done.any():
                env.reset(result.done)
        return steps / (time.perf_counter() - start)


def collection_rate(steps: int) -> float:
    """The real loop with updates off: a utd ratio so small that no update is ever due; the first steps are the
    warm-up (random actions), the rest use the policy. Evaluation time is not counted in steps_per_second."""
    out = Path(tempfile.mkdtemp()) / "run"
    try:
        cfg = TrainConfig(benchmark="MT10", steps=steps + 10, warmup_steps=10, utd_ratio=1e-12,
                          eval_every=steps + 10, eval_episodes=1, checkpoint_every=500 * (steps // 500 + 1))
        from tsac_lite.training import train

        train(cfg, out, progress=False)
        return float(load_metrics(out)["steps_per_second"][-1])
    finally:
        shutil.rmtree(out.parent)


class ReferenceSAC:
    """A plain eager MT-SAC update in mtrl's style, for comparison only."""

    def __init__(self, obs_dim, act_dim, num_tasks, hidden=(400, 400, 400)):
        self.actor = mlp(obs_dim, hidden, 2 * act_dim)
        self.q1, self.q2 = mlp(obs_dim + act_dim, hidden, 1), mlp(obs_dim + act_dim, hidden, 1)
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.log_alpha = torch.zeros(num_tasks, requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.critic_opt = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()), lr=3e-4)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=3e-4)
        self.target_entropy = -act_dim

    def sample(self, obs):
        mean, log_std = self.actor(obs).chunk(2, -1)
        log_std = -20 + 11 * (torch.tanh(log_std) + 1)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        a = torch.tanh(u)
        logp = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * np.log(2 * np.pi)).sum(-1)
        logp = logp - torch.log(F.relu(1 - a.pow(2)) + 1e-6).sum(-1)
        return a, logp

    def update(self, b: Batch):
        alpha = self.log_alpha.exp()[b.task].detach()
        with torch.no_grad():
            na, nlp = self.sample(b.next_obs)
            x = torch.cat([b.next_obs, na], -1)
            target_v = torch.min(self.q1_t(x), self.q2_t(x)).squeeze(-1) - alpha * nlp
            y = b.reward + 0.99 * (1 - b.terminal) * target_v
        x = torch.cat([b.obs, b.action], -1)
        loss_q = F.mse_loss(self.q1(x).squeeze(-1), y) + F.mse_loss(self.q2(x).squeeze(-1), y)
        self.critic_opt.zero_grad()
        loss_q.backward()
        self.critic_opt.step()
        a, logp = self.sample(b.obs)
        x = torch.cat([b.obs, a], -1)
        loss_pi = (alpha * logp - torch.min(self.q1(x), self.q2(x)).squeeze(-1)).mean()
        self.actor_opt.zero_grad()
        loss_pi.backward()
        self.actor_opt.step()
        loss_alpha = (self.log_alpha.exp()[b.task] * (-logp - self.target_entropy).detach()).mean()
        self.alpha_opt.zero_grad()
        loss_alpha.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            for t, s in ((self.q1_t, self.q1), (self.q2_t, self.q2)):
                for pt, ps in zip(t.parameters(), s.parameters()):
                    pt.lerp_(ps, 0.005)


def synthetic_batch(n=1280, obs_dim=49, act_dim=4, num_tasks=10) -> Batch:
    g = torch.Generator().manual_seed(0)
    return Batch(obs=torch.randn(n, obs_dim, generator=g), action=torch.rand(n, act_dim, generator=g) * 2 - 1,
                 reward=torch.rand(n, generator=g) * 10, sparse_reward=torch.zeros(n),
                 next_obs=torch.randn(n, obs_dim, generator=g), terminal=torch.zeros(n),
                 task=torch.arange(num_tasks).repeat_interleave(n // num_tasks))


def updates_per_second(update, batch: Batch, n: int, repeats: int = 3) -> float:
    """Best of ``repeats`` timings of ``n`` updates (after 5 warm-up updates)."""
    for _ in range(5):
        update(batch)
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            update(batch)
        best = max(best, n / (time.perf_counter() - start))
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env-steps", type=int, default=1500)
    p.add_argument("--updates", type=int, default=40)
    p.add_argument("--skip-env", action="store_true", help="only time the updates")
    args = p.parse_args()

    if not args.skip_env:
        raw = raw_env_rate(args.env_steps)
        collected = collection_rate(args.env_steps)
        print(f"MT10 raw vector env, random actions: {raw:8.0f} steps/s ({raw * 10:.0f} transitions/s)")
        print(f"training-loop collection (policy):   {collected:8.0f} steps/s ({collected * 10:.0f} transitions/s)"
              f"  = {collected / raw:.0%} of raw (target >= 90%)")

    batch = synthetic_batch()
    print(f"\nupdates/s at batch {len(batch)} (3 x 400 networks), best of 3 x {args.updates}:")
    names = ["eager reference MT-SAC", *ALGORITHMS]
    print(f"{'threads':>7} " + " ".join(f"{n:>22}" for n in names) + "   cost relative to our mtsac")
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        updates = {"eager reference MT-SAC": ReferenceSAC(49, 4, 10).update}
        for name in ALGORITHMS:
            updates[name] = make_agent(TrainConfig(algo=name), 49, 4, 10).update
        rates = {n: updates_per_second(u, batch, args.updates) for n, u in updates.items()}
        # A second pass, best of both: a noisy neighbour during one pass then affects every algorithm alike.
        rates = {n: max(r, updates_per_second(updates[n], batch, args.updates, repeats=1)) for n, r in rates.items()}
        ratios = ", ".join(f"{n} {rates['mtsac'] / rates[n]:.2f}x" for n in names)
        print(f"{threads:>7} " + " ".join(f"{rates[n]:>22.1f}" for n in names) + f"   {ratios}")

    print("\nPCGrad's per-task gradients, updates/s (1 thread): one backward pass per task vs one vmapped pass")
    torch.set_num_threads(1)
    agent = make_agent(TrainConfig(algo="pcgrad"), 49, 4, 10)
    for method in ("loop", "batched"):
        agent.gradient_method = method
        print(f"  {method:8s} {updates_per_second(agent.update, batch, max(3, args.updates // 4), repeats=2):.2f}")


if __name__ == "__main__":
    main()
