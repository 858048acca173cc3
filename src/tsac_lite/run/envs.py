"""Meta-World v3 benchmarks (MT1, MT10, MT50) as one vector env with one sub-env per task.

The paper's CMDP: N tasks share state and action spaces, the state carries a one-hot task id (appended last), and
every step yields the guiding dense reward R_i and the goal-oriented sparse reward R_i^s of Eq. (2) of the paper
(its epsilon-region test with delta = 1 is exactly Meta-World's per-step ``success`` flag).

Environments never reset themselves (gymnasium's ``AutoresetMode.DISABLED``): the caller resets the finished ones,
so the observation returned with a time-limit truncation is the true last observation of the episode, and the
RNG state of every task can be saved just before a reset and restored for an exact resume.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import metaworld
import numpy as np
from gymnasium.vector import AutoresetMode

from tsac_lite.algos.settings import ConfigError
from tsac_lite.run import rendering
from tsac_lite.run.rendering import CAMERAS

STATE_DIM = 39
"""Meta-World v3's observation per task, before this package appends the one-hot task id."""
VECTOR_STRATEGIES = ("sync", "async")
"""gymnasium's vector envs: every task in this process, or each in a process of its own."""
MAX_EPISODE_STEPS = 500
"""Meta-World v3's episode length; its environments refuse to step past it."""
REWARD_VERSIONS = ("v2", "v1")
SUCCESS_CRITERIA = ("standard", "reward_version")
"""'standard': Meta-World v3's own success test (the distances of its v2 reward) whatever the reward version, for
evaluation, termination on success and the sparse reward R^s; 'reward_version': the test Meta-World 3.1.1 computes from
the chosen reward version's distances (under v1 that is a test that exists nowhere else: the 2019 distances with v3's
thresholds, e.g. drawer-open's |y difference| instead of its 3-D handle error)."""
GOALS = ("random", "fixed")
"""'random': Meta-World v3's default, a new goal (one of the task's 50) at every reset; 'fixed': one goal per task for
the whole run, as mtrl's Meta-World set-up (one train task per env, set once at construction)."""
BENCHMARKS = ("MT10", "MT50")
OBSERVATIONS = ("v3", "v1")
"""What each task's observation holds before the one-hot id. 'v3': Meta-World v3's 39 entries (hand position, gripper
opening, up to two object positions with their quaternions, the same 18 of the frame before, the goal). 'v1': the 12
entries of Meta-World's V1 environments as mtrl ran them (:data:`V1_LAYOUT`), read from the v3 observation, so v3's
models, dynamics, rewards and success test are unchanged."""
V1_STATE_DIM = 12
V1_LAYOUT = ((0, 3), (4, 7), (11, 14), (36, 39))
"""Where the V1 observation's parts lie in v3's 39 entries, in V1's order: the hand position (body 'hand'), the first
object's position, the second object's position (zeros in v3 where a task has one object, as V1 padded its objects to
6 entries), the goal position. Gripper opening, quaternions and the previous frame are left out."""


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

    It reads the first STATE_DIM (39) numbers of each row and ignores the one-hot id; it shows what success looks like.
    """

    def __init__(self, benchmark: str):
        import metaworld.policies

        self.policies = [metaworld.policies.ENV_POLICY_MAP[name]() for name in task_names(benchmark)]

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Constant\\(s\\) may be too high.*")
            actions = [p.get_action(o[:STATE_DIM]) for p, o in zip(self.policies, obs)]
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


def v1_observation(obs: np.ndarray) -> np.ndarray:
    """The V1 observation (:data:`V1_LAYOUT`) of rows of v3 observations, shape (N, 39 + k) -> (N, 12 + k): whatever
    follows the 39 entries (the one-hot task id) stays after the 12."""
    return np.concatenate([obs[:, a:b] for a, b in V1_LAYOUT] + [obs[:, STATE_DIM:]], axis=1)


def check_options(max_episode_steps: int, reward_version: str, success: str, goals: str, vector_strategy: str,
                  reward_normalization: str = "none", observation: str = "v3") -> None:
    """A :class:`~tsac_lite.algos.settings.ConfigError` naming the first option outside its valid values: what both
    :class:`MultiTaskEnv` and ``TrainConfig.validate`` check the benchmark's options with."""
    if max_episode_steps > MAX_EPISODE_STEPS:
        raise ConfigError(f"max_episode_steps: {max_episode_steps} exceeds Meta-World's limit of {MAX_EPISODE_STEPS}")
    if max_episode_steps < 1:
        raise ConfigError(f"max_episode_steps: {max_episode_steps} must be positive")
    for name, value, valid in (("reward_version", reward_version, REWARD_VERSIONS),
                               ("success", success, SUCCESS_CRITERIA), ("goals", goals, GOALS),
                               ("vector_strategy", vector_strategy, VECTOR_STRATEGIES),
                               ("reward_normalization", reward_normalization, REWARD_NORMALIZATIONS),
                               ("observation", observation, OBSERVATIONS)):
        if value not in valid:
            raise ConfigError(f"{name}: {value!r} is not one of {list(valid)}")
    if success == "standard" and reward_version != "v2" and vector_strategy != "sync":
        raise ConfigError(f"success: 'standard' with reward_version {reward_version!r} needs vector_strategy 'sync' "
                          "(the success test is replaced inside each task's env, which an async worker holds)")


class MultiTaskEnv:
    """A Meta-World benchmark as a gymnasium vector env, one sub-env per task, in benchmark order.

    ``render`` options create each env with ``render_mode='rgb_array'`` and the fast software-rendering settings
    (no shadows, no multisampling); ``frames()`` renders every task through its own offscreen renderer (its own GL
    context, :mod:`tsac_lite.run.rendering`) and gives frames back the right way up.

    ``observation='v1'`` gives back V1's 12 entries per task (:func:`v1_observation`) in place of v3's 39, the one-hot
    id after them; the envs themselves, their rewards and success are v3's.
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
        goals: str = "random",
        goal_seed: int | None = None,
        success: str = "standard",
        observation: str = "v3",
        render: bool = False,
        camera: str = "corner",
        width: int = 480,
        height: int = 480,
    ):
        self.task_names = task_names(benchmark)
        check_options(max_episode_steps, reward_version, success, goals, vector_strategy, observation=observation)
        standard_success = success == "standard" and reward_version != "v2"
        if render and camera not in CAMERAS:
            raise ValueError(f"camera={camera!r} is not one of {list(CAMERAS)}")
        if render and vector_strategy != "sync":
            raise ValueError("rendering needs vector_strategy='sync' (frames are read in this process)")
        if render and not all(isinstance(v, (int, np.integer)) and v >= 1 for v in (width, height)):
            raise ValueError(f"width={width!r} and height={height!r} must be positive integers")
        self.benchmark = benchmark
        self.max_episode_steps = max_episode_steps
        self.camera = camera
        self.width, self.height = width, height
        self.rendering = render
        kwargs: dict[str, Any] = dict(
            seed=seed, use_one_hot=True, max_episode_steps=max_episode_steps,
            reward_function_version=reward_version, terminate_on_success=terminate_on_success,
        )
        if render:
            rendering.gl_backend()  # MUJOCO_GL=egl unless set, before MuJoCo renders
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
        if standard_success:
            for env in self.vec.envs:  # type: ignore[attr-defined]
                _use_standard_success(env.unwrapped)
        self.success = success
        if render:
            for env in self.vec.envs:  # type: ignore[attr-defined]
                rendering.use_fast_software_rendering(env.unwrapped.model)
            # Freed when this env is garbage collected; at interpreter exit the env is closed (renderers and envs).
            num_envs = len(self.vec.envs)  # type: ignore[attr-defined]
            self._renderers = rendering.TaskRenderers(num_envs, width, height, camera)
            rendering.close_at_exit(self)
        self.goals = goals
        self.terminate_on_success = terminate_on_success
        if goals == "fixed":
            self._fix_goals(seed if goal_seed is None else goal_seed)
        space = self.vec.single_action_space
        if not (np.all(space.low == -1.0) and np.all(space.high == 1.0)):
            raise ValueError(f"expected actions in [-1, 1], got {space}")
        self.num_tasks = len(self.task_names)
        self.observation = observation
        self.obs_dim = int(self.vec.single_observation_space.shape[0])
        if observation == "v1":
            self.obs_dim -= STATE_DIM - V1_STATE_DIM
        self.act_dim = int(space.shape[0])

    def _fix_goals(self, goal_seed: int) -> None:
        """Leave each task one of its goals, drawn from ``goal_seed``: every reset then draws that goal."""
        rng = np.random.default_rng([goal_seed, 0x601])
        self.set_goals([tasks[int(rng.integers(len(tasks)))] for tasks in self.vec.get_attr("tasks")])

    def fixed_goals(self) -> list:
        """Each task's one goal (a Meta-World ``Task``) under goals='fixed'."""
        if self.goals != "fixed":
            raise ValueError(f"goals={self.goals!r}: only goals='fixed' has one goal per task")
        return [tasks[0] for tasks in self.vec.get_attr("tasks")]

    def set_goals(self, goals: list) -> None:
        """Give each task exactly the goal in ``goals`` (one Meta-World ``Task`` per task, in benchmark order), e.g.
        an evaluation env the goals of its training env."""
        if len(goals) != len(self.task_names):
            raise ValueError(f"{len(goals)} goals for {len(self.task_names)} tasks")
        names = [g.env_name for g in goals]
        if names != self.task_names:
            raise ValueError(f"goals are for tasks {names}, this env's tasks are {self.task_names}")
        self.vec.set_attr("tasks", [[g] for g in goals])

    def reset(self, mask: np.ndarray | None = None) -> np.ndarray:
        """Reset every task's env (or those where ``mask`` is True); return all current observations."""
        options = None if mask is None else {"reset_mask": np.asarray(mask, dtype=bool)}
        obs, _ = self.vec.reset(options=options)
        return self._observe(obs)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        """The agent's observations of the vector env's, float32: v3's as they are, or V1's layout of them."""
        obs = obs.astype(np.float32, copy=False)
        return v1_observation(obs) if self.observation == "v1" else obs

    def step(self, actions: np.ndarray) -> Step:
        """Step every task's env once with ``actions`` of shape (N, act_dim)."""
        obs, reward, terminated, truncated, info = self.vec.step(np.asarray(actions, dtype=np.float32))
        return Step(
            obs=self._observe(obs),
            reward=np.asarray(reward, dtype=np.float32),
            sparse_reward=np.asarray(info["success"], dtype=np.float32),
            terminated=np.asarray(terminated, dtype=bool),
            truncated=np.asarray(truncated, dtype=bool),
        )

    def frames(self) -> np.ndarray:
        """The current RGB frame of every task, shape (N, H, W, 3), the right way up.

        Each task renders its own model and data through its own renderer, so a frame never depends on what was
        rendered before it. Raises a RuntimeError if the env was built without ``render`` or is closed.
        """
        if not self.rendering:
            raise RuntimeError("frames() needs an env built with render=True")
        if self.vec.closed:
            raise RuntimeError("frames() of a closed MultiTaskEnv")
        envs = [env.unwrapped for env in self.vec.envs]  # type: ignore[attr-defined]
        return self._renderers.frames([(env.model, env.data) for env in envs])

    def rng_state(self) -> list:
        """The RNG state of every task (task sampling, goals, spaces); restore it before a reset to replay it."""
        return list(self.vec.call("get_checkpoint"))

    def set_rng_state(self, state: list) -> None:
        self.vec.call("load_checkpoint", list(state))

    def close(self) -> None:
        """Free the renderers (if any) and close every task's env; closing twice does nothing more."""
        if self.rendering:
            self._renderers.close()
            rendering.discard_at_exit(self)
        self.vec.close()

    def __enter__(self) -> MultiTaskEnv:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _use_standard_success(task_env) -> None:
    """Make one Meta-World task env report v3's standard success whatever its reward version.

    Meta-World's ``evaluate_state`` computes reward and ``success`` from the same branch of ``compute_reward``. The
    replacement evaluates the state twice: once as configured (reward and every other info entry), once with the v2
    branch, whose ``success`` it keeps; the env's attributes are put back as they were after the second evaluation, so
    the configured reward's own bookkeeping (the v1 branches set flags such as ``pickCompleted``) is untouched. Set on
    the instance, so Meta-World's classes and the env's checkpoint identity stay as they are.
    """
    evaluate = type(task_env).evaluate_state

    def evaluate_state(obs, action):
        reward, info = evaluate(task_env, obs, action)
        attributes = dict(vars(task_env))
        task_env.reward_function_version = "v2"
        try:
            _, standard = evaluate(task_env, obs, action)
        finally:
            vars(task_env).clear()
            vars(task_env).update(attributes)
        return reward, {**info, "success": standard["success"]}

    task_env.evaluate_state = evaluate_state


def record_episode(agent, env: MultiTaskEnv, deterministic: bool = True) -> dict[str, np.ndarray]:
    """Run one episode of every task with ``agent`` and return its dense and sparse rewards, each (T, N).

    Every task runs the whole episode, so ``env`` must not end episodes on success when it holds several tasks (a task
    that ended early could not be stepped on)."""
    if env.terminate_on_success and env.num_tasks > 1:
        raise ValueError(f"record_episode needs an env that runs every task to the time limit; this one has "
                         f"{env.num_tasks} tasks and terminate_on_success=True: build it with "
                         "terminate_on_success=False")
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


REWARD_NORMALIZATIONS = ("none", "running_std")


class RunningRewardNormalizer:
    """mtrl's reward scaling (garage's NormalizedEnv with normalize_reward): each task's dense reward divided by a
    running standard deviation, without subtracting the mean.

    Per task and per step, first the estimates move: m <- (1 - rate) m + rate r, then v <- (1 - rate) v +
    rate (r - m)^2 with the new m (start m = 0, v = 1); then the reward becomes r / (sqrt(v) + 1e-8). One update per
    environment step, so a checkpointed state resumes exactly.
    """

    def __init__(self, num_tasks: int, rate: float = 0.001):
        if not 0.0 < rate <= 1.0:
            raise ValueError(f"rate={rate} must lie in (0, 1]")
        self.rate = rate
        self.mean = np.zeros(num_tasks)
        self.var = np.ones(num_tasks)

    def __call__(self, reward: np.ndarray) -> np.ndarray:
        """Update the estimates with one step's rewards (one per task) and return them normalised, float32."""
        r = np.asarray(reward, dtype=np.float64)
        self.mean = (1.0 - self.rate) * self.mean + self.rate * r
        self.var = (1.0 - self.rate) * self.var + self.rate * np.square(r - self.mean)
        return (r / (np.sqrt(self.var) + 1e-8)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"rate": self.rate, "mean": self.mean.copy(), "var": self.var.copy()}

    def load_state_dict(self, state: dict) -> None:
        if len(state["mean"]) != len(self.mean):
            raise ValueError(f"normaliser state for {len(state['mean'])} tasks, this run has {len(self.mean)}")
        self.rate, self.mean, self.var = float(state["rate"]), np.array(state["mean"]), np.array(state["var"])


class RandomPolicy:
    """Uniform random actions in [-1, 1], behind the ``act`` of an agent (the warm-up's behaviour)."""

    def __init__(self, act_dim: int = 4, seed: int = 0):
        self.act_dim, self.rng = act_dim, np.random.default_rng(seed)

    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, size=(len(obs), self.act_dim)).astype(np.float32)
