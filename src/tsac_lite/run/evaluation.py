"""How a policy is evaluated: Meta-World's protocol, the envs a run trains and is evaluated in, and robust scores.

The protocol (:func:`evaluate`, mtrl's, by which the paper's cells are read): the deterministic policy,
``eval_episodes`` episodes per task in envs that end an episode on success, a task solved in an episode if success
happened at any step. :func:`training_env` and :func:`evaluation_env` build a run's two envs from its config, so a
published policy is evaluated again exactly as its run evaluated it (:func:`evaluate_policy`).

Under fixed goals with a deterministic policy the protocol evaluates one episode per task, and it is the same episode
every time. A policy that ends near the edge of a task's goal region flips between solved and not solved with the
last digits of float32 arithmetic, which differ between processors, so a cell moves in steps of 1/N for N tasks. Two
robust scores say how much of a protocol success is the policy's (``docs/decisions.md``, "Robust scores"):

- :func:`perturbed_success`: success at the run's own goals over K episodes per task, each episode with its own
  small Gaussian noise added to the policy's view of the state at every step (the env itself is untouched);
- :func:`goal_sweep_success`: success over the first G of each task's train goals (Meta-World's 50 of the run's
  seed), one deterministic episode per goal: how far the policy carries beyond the one goal it trained on.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from tsac_lite.run.config import EVAL_SEED_OFFSET, TrainConfig
from tsac_lite.run.envs import MultiTaskEnv
from tsac_lite.run.files import save_json
from tsac_lite.run.origin import provenance
from tsac_lite.run.rundir import ROBUST_SCORE_FILE


def evaluate(agent, env: MultiTaskEnv, episodes: int) -> dict[str, np.ndarray]:
    """Meta-World's protocol: ``episodes`` episodes per task with the deterministic policy.

    Returns per-task arrays: ``success`` (fraction of episodes with success at any step) and ``return`` (mean
    undiscounted dense return). ``env`` should terminate on success, as Meta-World's evaluation does.
    """
    n = env.num_tasks
    finished = np.zeros(n, dtype=int)
    solved = np.zeros(n)
    returns = np.zeros(n)
    ep_success = np.zeros(n, dtype=bool)
    ep_return = np.zeros(n)
    obs = env.reset()
    while (finished < episodes).any():
        step = env.step(agent.act(obs, deterministic=True))
        ep_success |= step.sparse_reward > 0
        ep_return += step.reward
        count = step.done & (finished < episodes)
        solved += count * ep_success
        returns += count * ep_return
        finished += count
        obs = step.obs
        if step.done.any():
            ep_success[step.done] = False
            ep_return[step.done] = 0.0
            obs = env.reset(step.done)
    return {"success": solved / episodes, "return": returns / episodes}


class _Deterministic:
    """A deterministic policy behind the ``act`` that :func:`evaluate` calls."""

    def __init__(self, policy):
        self.policy = policy

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        return self.policy(obs)


def evaluate_run(cfg: TrainConfig, agent, env: MultiTaskEnv) -> dict[str, np.ndarray]:
    """:func:`evaluate` of the agent, and of each of its ``evaluation_policies`` on the same episodes (the envs'
    random state is replayed for each) as ``success_<name>``. The env's random state after the call is that of the
    agent's evaluation alone, so later evaluations do not depend on the extra ones."""
    extras = agent.evaluation_policies()
    before = env.rng_state() if extras else None
    evaluation = evaluate(agent, env, cfg.eval_episodes)
    if extras:
        after = env.rng_state()
        for name, policy in extras.items():
            env.set_rng_state(before)
            evaluation[f"success_{name}"] = evaluate(_Deterministic(policy), env, cfg.eval_episodes)["success"]
        env.set_rng_state(after)
    return evaluation


def env_options(cfg: TrainConfig) -> dict:
    """The MultiTaskEnv options of the benchmark setting of ``cfg`` (episode length, rewards, goals, success test)."""
    return dict(max_episode_steps=cfg.max_episode_steps, reward_version=cfg.reward_version,
                vector_strategy=cfg.vector_strategy, goals=cfg.goals, success=cfg.success, observation=cfg.observation)


def training_env(cfg: TrainConfig) -> MultiTaskEnv:
    """The env a run of ``cfg`` trains in (seeded with its seed: under fixed goals, its goals)."""
    return MultiTaskEnv(cfg.benchmark, cfg.seed, **env_options(cfg))


def evaluation_env(cfg: TrainConfig, train_env: MultiTaskEnv) -> MultiTaskEnv:
    """The env a run of ``cfg`` is evaluated in: its own seed, ending episodes on success, and under fixed goals the
    goals of ``train_env``, the ones it trains on."""
    env = MultiTaskEnv(cfg.benchmark, cfg.seed + EVAL_SEED_OFFSET, terminate_on_success=True, **env_options(cfg))
    if cfg.goals == "fixed":
        try:
            env.set_goals(train_env.fixed_goals())
        except BaseException:
            env.close()
            raise
    return env


def evaluate_policy(cfg: TrainConfig, agent) -> dict[str, np.ndarray]:
    """:func:`evaluate` ``agent`` (e.g. a published policy, :func:`tsac_lite.run.policy.load_policy`) as a run of
    ``cfg`` evaluates it, in fresh envs: under fixed goals an evaluation is deterministic, so a run's final policy
    gives the per-task success and return of its last evaluation again."""
    with training_env(cfg) as train_env, evaluation_env(cfg, train_env) as env:
        return evaluate(agent, env, cfg.eval_episodes)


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
                  noise: float = OBSERVATION_NOISE, protocol: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Per-task success by the run's own evaluation (``protocol``), :func:`perturbed_success` (``perturbed``) and,
    with ``goals`` > 0, :func:`goal_sweep_success` over that many goals (``goals``). Each further policy the agent
    evaluates (``evaluation_policies``: TSAC's SP alone, ``sp``) is scored the same two ways, as ``protocol_<name>``
    and ``perturbed_<name>``, its perturbed episodes drawing from the same seeded noise stream as the agent's (step by
    step: where the two end episodes at different steps, their later episodes see different draws). ``protocol``, the
    agent's per-task success by :func:`evaluate_policy` where the caller has it already, is not evaluated again."""
    scores = {"protocol": evaluate_policy(cfg, agent)["success"] if protocol is None else np.asarray(protocol),
              "perturbed": perturbed_success(cfg, agent, episodes=episodes, noise=noise)}
    if goals:
        scores["goals"] = goal_sweep_success(cfg, agent, goals=goals)
    for name, policy in getattr(agent, "evaluation_policies", dict)().items():
        scores[f"protocol_{name}"] = evaluate_policy(cfg, _Deterministic(policy))["success"]
        scores[f"perturbed_{name}"] = perturbed_success(cfg, _Deterministic(policy), episodes=episodes, noise=noise)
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
