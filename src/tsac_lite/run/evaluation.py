"""Robust scores of a trained policy, beside the evaluation protocol's own.

Under fixed goals with a deterministic policy the protocol (mtrl's, by which the paper's cells are read) evaluates
one episode per task, and it is the same episode every time. A policy that ends near the edge of a task's goal region
flips between solved and not solved with the last digits of float32 arithmetic, which differ between processors, so
a cell moves in steps of 1/N for N tasks. Two scores say how much of a protocol success is the policy's
(``docs/decisions.md``, "Robust scores"):

- :func:`perturbed_success`: success at the run's own goals over K episodes per task, each episode with its own
  small Gaussian noise added to the policy's view of the state at every step (the env itself is untouched);
- :func:`goal_sweep_success`: success over the first G of each task's train goals (Meta-World's 50 of the run's
  seed), one deterministic episode per goal: how far the policy carries beyond the one goal it trained on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tsac_lite.run.checkpoint import save_json
from tsac_lite.run.config import EVAL_SEED_OFFSET, TrainConfig
from tsac_lite.run.envs import MultiTaskEnv
from tsac_lite.run.rundir import ROBUST_SCORE_FILE, provenance
from tsac_lite.run.training import env_options, evaluate, evaluate_policy, evaluation_env, training_env

PERTURBED_EPISODES = 10
"""Episodes per task of :func:`perturbed_success`."""
OBSERVATION_NOISE = 1e-4
"""Standard deviation of :func:`perturbed_success`'s noise, in the observation's units (metres for positions): a
tenth of a millimetre, far below any MT10 task's success radius (5 cm and more) and the spread of its goals, and
enough to make the episodes of a policy on the edge of a goal region differ (``docs/decisions.md``)."""
SWEEP_GOALS = 50
"""Goals per task of :func:`goal_sweep_success` unless told: all 50 train goals Meta-World gives each task."""


class _Perturbed:
    """``agent`` acting on observations whose state entries (all but the one-hot task id) carry Gaussian noise."""

    def __init__(self, agent, noise: float, state_dim: int, rng: np.random.Generator):
        self.agent, self.noise, self.state_dim, self.rng = agent, noise, state_dim, rng

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        seen = np.array(obs, dtype=np.float32, copy=True)
        seen[:, :self.state_dim] += self.rng.normal(0.0, self.noise, (len(seen), self.state_dim)).astype(np.float32)
        return self.agent.act(seen, deterministic=True)


def perturbed_success(cfg: TrainConfig, agent, *, episodes: int = PERTURBED_EPISODES,
                      noise: float = OBSERVATION_NOISE, seed: int = 0) -> np.ndarray:
    """Per-task success of ``agent`` over ``episodes`` episodes at the goals a run of ``cfg`` is evaluated on, each
    with noise of standard deviation ``noise`` on the policy's view of the state; deterministic for a given ``seed``."""
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes={episodes!r}: give at least 1 episode per task")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise={noise!r}: a standard deviation must be finite and >= 0")
    rng = np.random.default_rng([seed, cfg.seed])
    with training_env(cfg) as train_env, evaluation_env(cfg, train_env) as env:
        perturbed = _Perturbed(agent, noise, env.obs_dim - env.num_tasks, rng)
        return evaluate(perturbed, env, episodes)["success"]


def goal_sweep_success(cfg: TrainConfig, agent, *, goals: int = SWEEP_GOALS) -> np.ndarray:
    """Per-task success of ``agent`` (deterministic, one episode per goal) over the first ``goals`` of each task's
    train goals for the run's seed, whatever goal the run trained on."""
    options = {**env_options(cfg), "goals": "random"}
    with MultiTaskEnv(cfg.benchmark, cfg.seed + EVAL_SEED_OFFSET, terminate_on_success=True, **options) as env:
        every = env.vec.get_attr("tasks")
        available = min(len(tasks) for tasks in every)
        if not (isinstance(goals, int) and 1 <= goals <= available):
            raise ValueError(f"goals={goals!r}: give 1 to {available} goals per task")
        solved = np.zeros(env.num_tasks)
        for g in range(goals):
            env.set_goals([tasks[g] for tasks in every])
            solved += evaluate(agent, env, 1)["success"]
    return solved / goals


def robust_scores(cfg: TrainConfig, agent, *, goals: int = 0, episodes: int = PERTURBED_EPISODES,
                  noise: float = OBSERVATION_NOISE) -> dict[str, np.ndarray]:
    """Per-task success by the run's own evaluation (``protocol``), :func:`perturbed_success` (``perturbed``) and,
    with ``goals`` > 0, :func:`goal_sweep_success` over that many goals (``goals``)."""
    scores = {"protocol": evaluate_policy(cfg, agent)["success"],
              "perturbed": perturbed_success(cfg, agent, episodes=episodes, noise=noise)}
    if goals:
        scores["goals"] = goal_sweep_success(cfg, agent, goals=goals)
    return scores


def save_scores(run_dir: str | Path, trained, cfg: TrainConfig, scores: dict[str, np.ndarray], *, episodes: int,
                noise: float) -> Path:
    """Write per-task ``scores`` of ``trained`` (a loaded run or policy) to ``run_dir/robust_score.json``, with the
    settings that made them and the machine, so a reader can tell which arithmetic gave the protocol's episode."""
    machine = provenance()
    record = {"step": trained.step, "episodes": episodes, "noise": noise, "success_test": cfg.success,
              "scores": {name: dict(zip(trained.task_names, map(float, values))) for name, values in scores.items()},
              "machine": machine["machine"], "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(),
              "commit": machine["commit"], "packages": machine["packages"]}
    path = Path(run_dir) / ROBUST_SCORE_FILE
    save_json(path, record)
    return path


def score_and_save(run_dir: str | Path, policy) -> dict[str, np.ndarray]:
    """:func:`robust_scores` of an exported final policy (:func:`tsac_lite.run.policy.load_policy` of ``run_dir``)
    at the default settings, written beside it (:func:`save_scores`); returns the scores."""
    scores = robust_scores(policy.config, policy.agent)
    save_scores(run_dir, policy, policy.config, scores, episodes=PERTURBED_EPISODES, noise=OBSERVATION_NOISE)
    return scores
