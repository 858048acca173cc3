"""Throughput on MT10, every figure from one run of this script, so that its ratios compare like with like.

1. raw vector-env steps/s with random actions, and the training loop's collection steps/s (policy acting, buffer
   writes, no updates);
2. acting: one ``agent.act`` call on 10 rows, fp32 against bf16 autocast;
3. updates/s at batch 1280 (128 per task, 3 x 400 networks) of every algorithm and of a plain eager MT-SAC reference
   written here (mtrl's style: two critic modules, per-tensor Adam, fp32), for fp32 and bf16, 1 and 2 threads;
4. the whole loop (acting, env steps, buffer, updates) of mtsac, care and tsac-care at the paper's settings on MT10
   (3 x 400, 128 per task, 500-step episodes), 2 threads, and the hours a 150k-step run would take at that rate;
5. sharing the two cores: one run on 2 threads against two runs at once on 1 thread each (the machine's total
   steps/s both ways), and two runs at once at the default threads against a lone run;
6. the thread policy (``tsac_lite.run.threads``): lone runs of the command line, one task (batch 128) and MT10 (batch
   1,280), under the package's OpenMP setting (``GOMP_SPINCOUNT``, set on import), libgomp's default spin count,
   ``OMP_WAIT_POLICY=ACTIVE`` (spinning) and ``PASSIVE``; then two one-task runs started together, each as a user
   would start it, against the lone figure.

    python benchmarks/throughput.py [--env-steps 1500] [--updates 15] [--loop-steps 150] [--skip-env] [--skip-loop]
    python benchmarks/throughput.py --only-env --repeats 2   # section 1's raw env on one thread and on two
    python benchmarks/throughput.py --only-threads   # section 6 alone (about 13 minutes here, 21 with --repeats 4)
    python benchmarks/throughput.py --only-threads --repeats 3 --lone mt10   # MT10's figures, medians of 3 (19 min)
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import multiprocessing as mp
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from tsac_lite.algos.contract import Batch
from tsac_lite.algos.precision import PRECISIONS, supports_bf16
from tsac_lite.algos.registry import ALGORITHMS
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import PCGradConfig, TrainConfig
from tsac_lite.run.envs import MultiTaskEnv
from tsac_lite.run.metrics import load_metrics

PAPER_LOOP_ALGOS = ("mtsac", "care", "tsac-care")


def raw_env_rate(steps: int, threads: int = 1) -> float:
    """MT10 vector-env steps/s with random actions; ``threads`` > 1 steps the ten tasks' envs on that many threads of
    this process (MuJoCo's ``mj_step`` releases Python's lock, Meta-World's Python around it does not)."""
    with MultiTaskEnv("MT10", seed=0) as env, ThreadPoolExecutor(threads) as pool:
        rng = np.random.default_rng(0)
        envs = env.vec.envs  # type: ignore[attr-defined]
        env.reset()
        start = time.perf_counter()
        for _ in range(steps):
            actions = rng.uniform(-1, 1, size=(10, 4))
            if threads == 1:
                done = env.step(actions).done
            else:
                results = pool.map(lambda sub_env, action: sub_env.step(action), envs, actions.astype(np.float32))
                done = np.array([terminated or truncated for _, _, terminated, truncated, _ in results])
            if done.any():
                env.reset(done)
        return steps / (time.perf_counter() - start)


def loop_rate(cfg: TrainConfig, measured_steps: int) -> float:
    """Steps/s of the real training loop after a warm-up of the same length: the loop's own figure for the steps
    between the evaluation at the end of the warm-up and the last one (evaluation time not counted)."""
    out = Path(tempfile.mkdtemp()) / "run"
    try:
        total = 2 * measured_steps
        cfg = dataclasses.replace(cfg, steps=total, warmup_steps=measured_steps, eval_every=measured_steps,
                                  eval_episodes=1,
                                  checkpoint_every=cfg.max_episode_steps * (1 + total // cfg.max_episode_steps))
        from tsac_lite.run.training import train

        train(cfg, out, progress=False)
        return float(load_metrics(out)["steps_per_second"][-1])
    finally:
        shutil.rmtree(out.parent)


def collection_rate(steps: int) -> float:
    """The loop with updates off (a utd ratio so small that no update is ever due), the policy acting."""
    return loop_rate(TrainConfig(benchmark="MT10", utd_ratio=1e-12), steps)


def _loop_worker(algo: str, threads: int, steps: int, precision: str) -> float:
    torch.set_num_threads(threads)
    return loop_rate(paper_config(algo, threads, precision), steps)


def paper_config(algo: str, threads: int = 0, precision: str = "fp32") -> TrainConfig:
    """The paper's (mtrl's) settings: 3 x 400, 128 per task, 500-step episodes (the warm-up is shortened by
    ``loop_rate``: the rate after it does not depend on its length)."""
    return TrainConfig(algo=algo, benchmark="MT10", torch_threads=threads, precision=precision)


def concurrent_rates(jobs: list[tuple[str, int, int, str]]) -> list[float]:
    """Start every job (algo, threads, steps, precision) at once, each in its own process; their steps/s."""
    with ProcessPoolExecutor(len(jobs), mp_context=mp.get_context("spawn")) as pool:
        return list(pool.map(_loop_worker, *zip(*jobs)))


class ReferenceSAC:
    """A plain eager MT-SAC update in mtrl's style (fp32, two critic modules, per-tensor Adam), for comparison."""

    def __init__(self, obs_dim, act_dim, num_tasks, hidden=(400, 400, 400)):
        from tsac_lite.algos.networks import mlp

        self.actor = mlp(obs_dim, hidden, 2 * act_dim)
        self.q1, self.q2 = mlp(obs_dim + act_dim, hidden, 1), mlp(obs_dim + act_dim, hidden, 1)
        self.q1_t, self.q2_t = copy.deepcopy(self.q1), copy.deepcopy(self.q2)
        self.log_alpha = torch.zeros(num_tasks, requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4, foreach=False)
        self.critic_opt = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()), lr=3e-4,
                                           foreach=False)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=3e-4, foreach=False)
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
    obs = torch.randn(n, obs_dim, generator=g)
    obs[:, -num_tasks:] = F.one_hot(torch.arange(num_tasks).repeat_interleave(n // num_tasks), num_tasks)
    return Batch(obs=obs, action=torch.rand(n, act_dim, generator=g) * 2 - 1,
                 reward=torch.rand(n, generator=g) * 10, sparse_reward=(torch.rand(n, generator=g) < 0.1).float(),
                 next_obs=obs + 0.01 * torch.randn(n, obs_dim, generator=g), terminal=torch.zeros(n),
                 task=torch.arange(num_tasks).repeat_interleave(n // num_tasks))


def rate(fn, n: int, *args, repeats: int = 3, warmup: int = 3) -> float:
    """Best of ``repeats`` timings of ``n`` calls ``fn(*args)``, in calls per second (after ``warmup`` calls)."""
    for _ in range(warmup):
        fn(*args)
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(n):
            fn(*args)
        best = max(best, n / (time.perf_counter() - start))
    return best


def acting_rates() -> dict[str, float]:
    """act() calls/s on 10 rows for each algorithm at fp32 and under bf16 autocast (1 thread, as act runs)."""
    obs = synthetic_batch(10).obs.numpy()
    out = {}
    for algo in ("mtsac", "tsac-care"):
        agent = make_agent(TrainConfig(algo=algo), 49, 4, 10)
        out[f"{algo} fp32"] = rate(agent.act, 300, obs)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out[f"{algo} bf16"] = rate(agent.act, 300, obs)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env-steps", type=int, default=1500)
    p.add_argument("--updates", type=int, default=15)
    p.add_argument("--loop-steps", type=int, default=150, help="loop steps timed after warm-up, per run")
    p.add_argument("--skip-env", action="store_true", help="skip the env and collection rates")
    p.add_argument("--skip-loop", action="store_true", help="skip the whole-loop and sharing figures")
    p.add_argument("--only-env", action="store_true", help="only the env figures: one thread, then two")
    p.add_argument("--only-sharing", action="store_true", help="only the whole-loop and sharing figures")
    p.add_argument("--only-threads", action="store_true", help="only the thread-policy figures (section 6)")
    p.add_argument("--skip-threads", action="store_true", help="skip the thread-policy figures")
    p.add_argument("--repeats", type=int, default=1,
                   help="section 6: lone runs of each OpenMP setting, taken in turn (the median is the figure)")
    p.add_argument("--lone", choices=("task", "mt10", "both"), default="both",
                   help="section 6: which lone runs to time (one task at batch 128, MT10 at batch 1,280)")
    args = p.parse_args()
    cores = len(os.sched_getaffinity(0))
    bf16 = supports_bf16(torch.device("cpu"))
    print(f"machine: {cores} cores, torch {torch.__version__}, bf16 matmuls native: {bf16}"
          f", OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', '(unset)')}"
          f", GOMP_SPINCOUNT={os.environ.get('GOMP_SPINCOUNT', '(unset)')}")

    if args.only_threads:
        thread_policy(args.repeats, args.lone)
        return
    if args.only_env:
        for _ in range(args.repeats):
            one, two = raw_env_rate(args.env_steps), raw_env_rate(args.env_steps, threads=2)
            print(f"MT10 raw vector env, random actions: {one:6.1f} steps/s in one thread, {two:6.1f} on two"
                  f" ({two / one:.2f}x)")
        return
    if args.only_sharing:
        args.skip_env = True
    if not args.skip_env:
        torch.set_num_threads(cores)
        raw = raw_env_rate(args.env_steps)
        collected = collection_rate(args.env_steps)
        print(f"\nMT10 raw vector env, random actions: {raw:8.0f} steps/s ({raw * 10:.0f} transitions/s)")
        print(f"training-loop collection (policy):   {collected:8.0f} steps/s ({collected * 10:.0f} transitions/s)"
              f"  = {collected / raw:.0%} of raw (target >= 90%)")

    if not args.only_sharing:
        updates_and_acting(args)
    if not args.skip_loop:
        whole_loop_and_sharing(args, cores)
    if not args.skip_threads:
        thread_policy(args.repeats, args.lone)


def updates_and_acting(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    print("\nact() on 10 rows, calls/s (1 thread):",
          ", ".join(f"{k} {v:.0f}" for k, v in acting_rates().items()))

    batch = synthetic_batch()
    names = ["reference", *ALGORITHMS]
    print(f"\nupdates/s at batch {len(batch)} (3 x 400 networks), best of 3 x {args.updates}; 'reference' is the eager "
          "fp32 MT-SAC update written in this script")
    print(f"{'precision':>9} {'threads':>7} " + " ".join(f"{n:>10}" for n in names))
    rates = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        reference = ReferenceSAC(49, 4, 10)
        ref_rate = rate(reference.update, args.updates, batch)
        for precision in PRECISIONS:
            for name in ALGORITHMS:
                agent = make_agent(TrainConfig(algo=name, precision=precision), 49, 4, 10)
                n = args.updates if name not in ("pcgrad", "softmod") else max(3, args.updates // 3)
                rates[precision, threads, name] = rate(agent.update, n, batch)
            rates[precision, threads, "reference"] = ref_rate
            print(f"{precision:>9} {threads:>7} " + " ".join(f"{rates[precision, threads, n]:>10.1f}" for n in names))
    print("\nratios (same run):")
    for threads in (1, 2):
        for precision in PRECISIONS:
            r = {n: rates[precision, threads, n] for n in names}
            print(f"  {precision} {threads} thread(s): mtsac / reference {r['mtsac'] / r['reference']:.2f}x, "
                  f"tsac-care costs {r['mtsac'] / r['tsac-care']:.2f}x mtsac, tsac {r['mtsac'] / r['tsac']:.2f}x, "
                  f"care {r['mtsac'] / r['care']:.2f}x (target: mtsac >= 3.0x reference at 2 threads, default "
                  "precision; tsac-care <= 2.0x mtsac)")
        print(f"  bf16 / fp32 at {threads} thread(s): " + ", ".join(
            f"{n} {rates['bf16', threads, n] / rates['fp32', threads, n]:.2f}x" for n in ALGORITHMS))
    n = max(3, args.updates // 3)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        others = {m: make_agent(TrainConfig(algo="pcgrad", pcgrad=PCGradConfig(gradient_method=m)), 49, 4, 10)
                  for m in ("loop", "batched")}
        print(f"  pcgrad, fp32, {threads} thread(s), updates/s: one backward pass summed by task in each layer (the "
              f"default) {rates['fp32', threads, 'pcgrad']:.2f}, one backward pass per task "
              f"{rate(others['loop'].update, n, batch):.2f}, one vmapped pass "
              f"{rate(others['batched'].update, n, batch):.2f}")


def whole_loop_and_sharing(args: argparse.Namespace, cores: int) -> None:
    print(f"\nwhole loop at the paper's settings on MT10 (3 x 400, 128 per task, 500-step episodes), {cores} threads, "
          f"{args.loop_steps} steps after warm-up:")
    lone = {}
    for precision in PRECISIONS:
        for algo in PAPER_LOOP_ALGOS:
            lone[algo, precision] = rate_ = concurrent_rates([(algo, cores, args.loop_steps, precision)])[0]
            print(f"  {algo:>10} {precision}: {rate_:6.1f} steps/s -> a 150k-step run in "
                  f"{150_000 / rate_ / 3600:5.1f} h")

    precision = TrainConfig().precision
    solo = lone["tsac-care", precision]
    print(f"\nsharing the machine (tsac-care, whole loop, {precision}):")
    two_by_one = concurrent_rates([("tsac-care", 1, args.loop_steps, precision)] * 2)
    print(f"  1 run x {cores} threads: {solo:6.1f} steps/s in all")
    print(f"  2 runs x 1 thread at once: {two_by_one[0]:.1f} + {two_by_one[1]:.1f} = {sum(two_by_one):6.1f} steps/s "
          f"in all ({sum(two_by_one) / solo:.2f}x)")
    both = concurrent_rates([("tsac-care", cores, args.loop_steps, precision)] * 2)
    print(f"  2 runs x {cores} threads at once: {both[0]:.1f} and {both[1]:.1f} steps/s, each "
          f"{min(both) / solo:.0%} of a lone run (target >= 40%)")


LONE_TASK = ("drawer-close-v3", 4_500, 3_000)
"""A one-task run of the command line (batch 128, 3 x 400): benchmark, steps, evaluation interval. Its figure is the
loop's own steps/s between the evaluation at 3,000 steps and the end (evaluation time not counted)."""
LONE_MT10 = ("MT10", 2_400, 1_800)
"""An MT10 run (batch 1,280, 3 x 400), timed over its last 600 steps the same way."""


PACKAGE_SETTING = "the package's"
WAIT_SETTINGS: dict[str, dict[str, str]] = {
    PACKAGE_SETTING: {},
    "libgomp's default": {"GOMP_SPINCOUNT": "300000"},
    "ACTIVE": {"OMP_WAIT_POLICY": "ACTIVE"},
    "PASSIVE": {"OMP_WAIT_POLICY": "PASSIVE"},
}
"""Section 6's OpenMP settings, each on top of an environment with neither variable: the package's (importing
``tsac_lite`` sets ``GOMP_SPINCOUNT``), libgomp's own spin count when no policy is set, spinning, sleeping."""


def _cli_run(benchmark: str, steps: int, eval_every: int, setting: str, folder: Path) -> subprocess.Popen:
    """``python -m tsac_lite train`` as a user starts it (torch's default threads), under ``WAIT_SETTINGS[setting]``."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(WAIT_SETTINGS[setting])
    args = [sys.executable, "-m", "tsac_lite", "train", "--algo", "mtsac", "--benchmark", benchmark, "--steps",
            str(steps), "--eval-every", str(eval_every), "--eval-episodes", "1", "--max-episode-steps", "150",
            "--checkpoint-every", str(steps - steps % 150), "--seed", "5", "--out", str(folder), "--no-progress"]
    return subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _last_rate(process: subprocess.Popen, folder: Path) -> float:
    _, err = process.communicate()
    if process.returncode != 0:
        raise RuntimeError(f"training in {folder} failed:\n{err[-2000:]}")
    return float(load_metrics(folder)["steps_per_second"][-1])


def thread_policy(repeats: int = 1, which: str = "both") -> None:
    """Section 6: lone runs under each OpenMP setting, ``repeats`` times each (the settings taken in turn, so that a
    slow spell of the machine falls on all; PASSIVE once, as a reference), of one task, MT10 or both (``which``); then
    two one-task runs started together under the package's setting."""
    root = Path(tempfile.mkdtemp())
    try:
        print("\nthread policy: lone command-line runs (mtsac, 3 x 400, torch's default threads), steps/s:")
        lone: dict[tuple[str, str], float] = {}
        chosen = {"task": (LONE_TASK,), "mt10": (LONE_MT10,), "both": (LONE_TASK, LONE_MT10)}[which]
        for benchmark, steps, every in chosen:
            rates: dict[str, list[float]] = {setting: [] for setting in WAIT_SETTINGS}
            for k in range(repeats):
                for setting in WAIT_SETTINGS:
                    if setting == "PASSIVE" and k > 0:
                        continue
                    folder = root / f"{benchmark}-{setting.split()[0]}-{k}"
                    rates[setting].append(_last_rate(_cli_run(benchmark, steps, every, setting, folder), folder))
            for setting, values in rates.items():
                lone[benchmark, setting] = statistics.median(values)
            active = lone[benchmark, "ACTIVE"]
            print(f"  {benchmark} (batch {128 if benchmark == LONE_TASK[0] else 1280})"
                  + ("" if repeats == 1 else f", medians of {repeats}") + ":")
            for setting, values in rates.items():
                runs = "" if len(values) == 1 else " (runs: " + ", ".join(f"{v:.1f}" for v in values) + ")"
                target = ", target >= 95%" if setting == PACKAGE_SETTING else ""
                print(f"    {setting:>17}: {lone[benchmark, setting]:6.1f} "
                      f"({lone[benchmark, setting] / active:4.0%} of ACTIVE{target}){runs}")
        benchmark, steps, every = LONE_TASK
        if (benchmark, PACKAGE_SETTING) not in lone:
            return
        folders = [root / f"together-{k}" for k in range(2)]
        first = _cli_run(benchmark, steps, every, PACKAGE_SETTING, folders[0])
        time.sleep(1.0)  # the second starts while the first is setting up, as two commands typed one after the other
        second = _cli_run(benchmark, steps, every, PACKAGE_SETTING, folders[1])
        rates = [_last_rate(first, folders[0]), _last_rate(second, folders[1])]
        solo = lone[benchmark, PACKAGE_SETTING]
        print(f"  two {benchmark} runs started together, the package's setting: {rates[0]:.1f} and {rates[1]:.1f} "
              f"steps/s, each {min(rates) / solo:.0%} of the lone run (target >= 50%)")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
