"""Meta-World v3 benchmarks (MT1, MT10, MT50) as one vector env with one sub-env per task.

The paper's CMDP: N tasks share state and action spaces, the state carries a one-hot task id (appended last), and
every step yields the guiding dense reward R_i and the goal-oriented sparse reward R_i^s of Eq. (2) of the paper
(its epsilon-region test with delta = 1 is exactly Meta-World's per-step ``success`` flag).

Environments never reset themselves (gymnasium's ``AutoresetMode.DISABLED``): the caller resets the finished ones,
so the observation returned with a time-limit truncation is the true last observation of the episode, and the
RNG state of every task can be saved just before a reset and restored for an exact resume.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import metaworld
import numpy as np
from gymnasium.vector import AutoresetMode

MAX_EPISODE_STEPS = 500
"""Meta-World v3's episode length; its environments refuse to step past it."""
REWARD_VERSIONS = ("v2", "v1")
BENCHMARKS = ("MT10", "MT50")
CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
_UPSIDE_DOWN_CAMERAS = ("corner", "corner2", "corner3", "corner4")


def all_task_names() -> list[str]:
    """The 50 Meta-World v3 task names in MT50 order (Meta-World's ALL_V3_ENVIRONMENTS; not alphabetical)."""
    return list(metaworld.env_dict.ALL_V3_ENVIRONMENTS)


def task_names(benchmark: str) -> list[str]:
    """Task names of a benchmark in its own order (the order of the one-hot ids).

    ``benchmark`` is 'MT10', 'MT50' or a single v3 task name (MT1). Anything else raises a ValueError naming the
    valid benchmarks and tasks.
    """
    if benchmark == "MT10":
        return list(metaworld.env_dict.MT10_V3)
    if benchmark == "MT50":
        return all_task_names()
    if benchmark in metaworld.env_dict.ALL_V3_ENVIRONMENTS:
        return [benchmark]
    raise ValueError(f"unknown benchmark {benchmark!r}; valid: {list(BENCHMARKS)} or one v3 task: {all_task_names()}")


class ScriptedPolicy:
    """Meta-World's hand-written expert for each task, behind the ``act(obs, deterministic)`` of an agent.

    It reads the 39 state dims of each row and ignores the one-hot id; useful to see what success looks like.
    """

    def __init__(self, benchmark: str):
        import metaworld.policies

        self.policies = [metaworld.policies.ENV_POLICY_MAP[name]() for name in task_names(benchmark)]

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Constant\\(s\\) may be too high.*")
            actions = [p.get_action(o[:39]) for p, o in zip(self.policies, obs)]
        return np.clip(np.stack(actions), -1.0, 1.0).astype(np.float32)


@dataclass
class Step:
    """What one step of every task's env gives back (arrays with one row per task)."""

    obs: np.ndarray
    """Next observations, float32, shape (N, obs_dim); the true last observation when an episode ended."""
    reward: np.ndarray
    """Guiding dense reward R_i, float32, shape (N,)."""
    sparse_reward: np.ndarray
    """Goal-oriented sparse reward R_i^s (Eq. 2, delta = 1): Meta-World's ``success``, float32, shape (N,)."""
    terminated: np.ndarray
    """True where an episode ended in a terminal state (only with terminate_on_success); not bootstrapped."""
    truncated: np.ndarray
    """True where the time limit ended an episode; such a transition is bootstrapped, not terminal."""

    @property
    def done(self) -> np.ndarray:
        return self.terminated | self.truncated


class MultiTaskEnv:
    """A Meta-World benchmark as a gymnasium vector env, one sub-env per task, in benchmark order.

    ``render`` options create each env with ``render_mode='rgb_array'`` and the fast software-rendering settings
    (no shadows, no multisampling); frames come back the right way up.
    """

    def __init__(
        self,
        benchmark: str,
        seed: int,
        *,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        reward_version: str = "v2",
        vector_strategy: str = "sync",
        terminate_on_success: bool = False,
        render: bool = False,
        camera: str = "corner",
        width: int = 480,
        height: int = 480,
    ):
        self.task_names = task_names(benchmark)
        if not 1 <= max_episode_steps <= MAX_EPISODE_STEPS:
            raise ValueError(f"max_episode_steps={max_episode_steps} must lie in [1, {MAX_EPISODE_STEPS}]")
        if reward_version not in REWARD_VERSIONS:
            raise ValueError(f"reward_version={reward_version!r} is not one of {list(REWARD_VERSIONS)}")
        if vector_strategy not in ("sync", "async"):
            raise ValueError(f"vector_strategy={vector_strategy!r} is not one of ['sync', 'async']")
        if render and camera not in CAMERAS:
            raise ValueError(f"camera={camera!r} is not one of {list(CAMERAS)}")
        if render and vector_strategy != "sync":
            raise ValueError("rendering needs vector_strategy='sync' (frames are read in this process)")
        self.benchmark = benchmark
        self.max_episode_steps = max_episode_steps
        self.camera = camera
        kwargs: dict[str, Any] = dict(
            seed=seed, use_one_hot=True, max_episode_steps=max_episode_steps,
            reward_function_version=reward_version, terminate_on_success=terminate_on_success,
        )
        if render:
            os.environ.setdefault("MUJOCO_GL", "egl")
            kwargs.update(render_mode="rgb_array", camera_name=camera, width=width, height=height)
        with warnings.catch_warnings():
            # Meta-World's spaces trip gymnasium's float64-to-float32 cast notice; it changes nothing here.
            warnings.filterwarnings("ignore", message=".*precision lowered by casting to float32.*")
            if benchmark in BENCHMARKS:
                self.vec = metaworld.make_mt_envs(benchmark, vector_strategy=vector_strategy,
                                                  autoreset_mode=AutoresetMode.DISABLED, **kwargs)
            else:
                make_one = partial(metaworld.make_mt_envs, benchmark, env_id=0, num_tasks=1, **kwargs)
                vector_cls = gym.vector.SyncVectorEnv if vector_strategy == "sync" else gym.vector.AsyncVectorEnv
                self.vec = vector_cls([make_one], autoreset_mode=AutoresetMode.DISABLED)
        if render:
            for env in self.vec.envs:  # type: ignore[attr-defined]
                quality = env.unwrapped.model.vis.quality
                quality.shadowsize = 0
                quality.offsamples = 0
        space = self.vec.single_action_space
        if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
            raise ValueError(f"expected actions in [-1, 1], got {space}")
        self.num_tasks = len(self.task_names)
        self.obs_dim = int(self.vec.single_observation_space.shape[0])
        self.act_dim = int(space.shape[0])

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset every task's env (or those where ``mask`` is True); return all current observations."""
        options = None if mask is None else {"reset_mask": np.asarray(mask, dtype=bool)}
        obs, _ = self.vec.reset(options=options)
        return obs.astype(np.float32, copy=False)

    def step(self, actions: np.ndarray) -> Step:
        """Step every task's env once with ``actions`` of shape (N, act_dim)."""
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(actions, dtype=np.float32))
        return Step(
            obs=obs.astype(np.float32, copy=False),
            reward=np.asarray(reward, dtype=np.float32),
            sparse_reward=np.asarray(info["success"], dtype=np.float32),
            terminated=np.asarray(terminated, dtype=bool),
            truncated=np.asarray(truncated, dtype=bool),
        )

    def frames(self) -> np.ndarray:
        """The current RGB frame of every task, shape (N, H, W, 3), the right way up."""
        frames = np.stack(self.vec.call("render"))
        if self.camera in _UPSIDE_DOWN_CAMERAS:
            frames = frames[:, ::-1, ::-1]  # these cameras come out rotated by 180 degrees
        return np.ascontiguousarray(frames)

    def rng_state(self) -> list:
        """The RNG state of every task (task sampling, goals, spaces); restore it before a reset to replay it."""
        return list(self.vec.call("get_checkpoint"))

    def set_rng_state(self, state: list) -> None:
        self.vec.call("load_checkpoint", list(state))

    def close(self) -> None:
        self.vec.close()

    def __enter__(self) -> MultiTaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def record_episode(agent, env: MultiTaskEnv, deterministic: bool = True) -> dict[str, np.ndarray]:
    """Run one episode of every task with ``agent`` and return its dense and sparse rewards, each (T, N)."""
    obs = env.reset()
    dense, sparse = [], []
    for _ in range(env.max_episode_steps):
        step = env.step(agent.act(obs, deterministic=deterministic))
        dense.append(step.reward)
        sparse.append(step.sparse_reward)
        obs = step.obs
        if step.done.all():
            break
    return {"reward": np.stack(dense), "sparse_reward": np.stack(sparse)}


class RandomPolicy:
    """Uniform random actions in [-1, 1], behind the ``act`` of an agent (the warm-up's behaviour)."""

    def __init__(self, act_dim: int = 4, seed: int = 0):
        self.act_dim, self.rng = act_dim, np.random.default_rng(seed)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(len(obs), self.act_dim)).astype(np.float32)
