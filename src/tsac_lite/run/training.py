"""The training loop shared by every algorithm, with evaluation and exact resume.

One *step* is one step of every task's env (the paper's "steps per task"), followed by ``utd_ratio`` gradient
updates on a mini-batch from the replay buffer. Evaluation follows Meta-World's protocol: the deterministic policy,
``eval_episodes`` episodes per task that end on success, a task solved in an episode if success happened at any step.

Checkpoints are written at episode boundaries, just before the environments reset, with every RNG state (torch,
numpy, each task's env); a resumed run therefore replays the same data and writes the same metrics as one that was
never stopped (on the CPU, with the same config).

Faults: SIGINT or SIGTERM (or a stop file) stops a run at the next episode boundary with a checkpoint
(:class:`TrainingStopped`); a loss, Q or parameter that is no longer finite stops it with the last good checkpoint kept
and ``failure.json`` written (:class:`TrainingDiverged`); a damaged or unwritable file raises the errors of
``tsac_lite.run.files``, ``metrics`` and ``checkpoint``.
"""

from __future__ import annotations

import dataclasses
import math
import random
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm

from tsac_lite.run import threads
from tsac_lite.run.agents import make_agent
from tsac_lite.run.checkpoint import CHECKPOINT_FILE
from tsac_lite.run.config import ConfigError, TrainConfig, check_device
from tsac_lite.run.envs import RunningRewardNormalizer
from tsac_lite.run.evaluation import evaluate_run, evaluation_env, training_env
from tsac_lite.run.faults import DivergenceCheck, StopRequest, TrainingStopped
from tsac_lite.run.replay import ReplayBuffer
from tsac_lite.run.rundir import TENSORBOARD_DIR, RunDir


class RunningMeans:
    """Sums of scalar metrics since the last evaluation row (kept as tensors: no device sync in the update loop)."""

    def __init__(self) -> None:
        self.sums: dict[str, torch.Tensor | float] = {}
        self.counts: dict[str, int] = {}

    def add(self, metrics: dict) -> None:
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
            self.counts[k] = self.counts.get(k, 0) + 1

    def means(self) -> dict[str, float]:
        return {k: float(self.sums[k]) / self.counts[k] for k in self.sums}

    def state_dict(self) -> dict:
        return {"sums": {k: float(v) for k, v in self.sums.items()}, "counts": dict(self.counts)}

    def load_state_dict(self, state: dict) -> None:
        self.sums, self.counts = dict(state["sums"]), dict(state["counts"])


def seed_everything(seed: int) -> np.random.Generator:
    """Seed torch and Python; return the numpy Generator the loop uses (warm-up actions, mini-batch draws)."""
    random.seed(seed)
    torch.manual_seed(seed)
    return np.random.default_rng(seed)


def train(cfg: TrainConfig | None, out: str | Path, *, resume: bool = False, progress: bool = True,
          stop_file: str | Path | None = None, tensorboard: bool = False, torch_threads: int | None = None) -> Path:
    """Train ``cfg.algo`` on ``cfg.benchmark`` into run directory ``out``; return ``out``.

    ``resume=True`` continues the run in ``out`` from its last checkpoint (``cfg`` may be None, or must equal the
    saved config except for a longer ``steps``, and after a divergence :data:`RECOVERY_FIELDS`). A run directory
    holds ``config.json``, ``metrics.csv`` (one row per evaluation) and ``checkpoint.pt`` (and the one before it).

    SIGINT, SIGTERM or the existence of ``stop_file`` stop the run at the next episode boundary, after a checkpoint,
    with :class:`TrainingStopped`. A loss, Q or parameter that is not finite stops it with :class:`TrainingDiverged`.
    ``tensorboard=True`` also writes every metrics row as TensorBoard scalars to ``out/tensorboard``.
    ``torch_threads`` pins this session's thread count where the config leaves it free (``cfg.torch_threads = 0``),
    as a study's worker does with its share of the cores; it is not part of the run's config.
    """
    return _train(RunDir(out), cfg, resume=resume, progress=progress, stop_file=stop_file, tensorboard=tensorboard,
                  torch_threads=torch_threads)


def _train(run_dir: RunDir, cfg: TrainConfig | None, *, resume: bool = False, validated: bool = False,
           progress: bool = True, stop_file: str | Path | None = None, tensorboard: bool = False,
           torch_threads: int | None = None) -> Path:
    """:func:`train` into ``run_dir``; ``validated`` says that the caller has validated ``cfg`` already."""
    out = run_dir.path
    if tensorboard:
        _tensorboard_writer_class()  # a missing package fails here, before anything is written
    cfg, ckpt = run_dir.start(cfg, resume, validated=validated)
    with threads.training_slot(cfg.torch_threads or torch_threads or 0) as slot, Run(cfg, out) as run:
        run.threads = slot
        if ckpt is not None:
            run.load_state_dict(ckpt)
            if run.log.truncate(run.step):
                tqdm.write(f"{run.log.path}: dropped its last row, which was cut short", file=sys.stderr)
        elif resume:
            run.log.truncate(0)
        if tensorboard:
            run.writer = _tensorboard_writer_class()(str(out / TENSORBOARD_DIR), purge_step=run.step + 1)
        with StopRequest(stop_file) as stop:
            _loop(run, stop, progress)
    return out


def train_or_resume(cfg: TrainConfig, out: str | Path, *, fresh: bool = True, **kwargs) -> Path:
    """Train ``cfg`` into ``out``, going on from what ``out`` already holds where that is the same run.

    A folder with the same config (a longer ``steps`` allowed) is resumed; one with another config is deleted and
    trained anew when ``fresh`` (what a notebook re-run with changed parameters wants), and a ConfigError naming the
    differences otherwise. The same run trained further than ``cfg.steps`` is never deleted: that is a ConfigError
    too (a shorter re-run belongs in another folder). ``kwargs`` go to :func:`train`.
    """
    out = Path(out)
    cfg.validate()  # an invalid config is an error, never a reason to delete a run
    run_dir = RunDir(out)
    if not run_dir.holds_run():
        return _train(run_dir, cfg, validated=True, **kwargs)
    refused, _ = run_dir.differences(cfg)
    saved_steps = run_dir.config().steps
    if not refused and cfg.steps >= saved_steps:
        return _train(run_dir, cfg, resume=True, validated=True, **kwargs)
    if not refused:
        raise ConfigError(f"{out} holds this run set to train for steps={saved_steps:,}, more than "
                          f"steps={cfg.steps:,}; it is kept: choose another folder for the shorter run, or delete this "
                          "one yourself")
    if not fresh:
        raise ConfigError(f"{out} holds a run with another config ({'; '.join(refused)}); "
                          "pass fresh=True to train it anew, or choose another folder")
    shutil.rmtree(out)
    return _train(RunDir(out), cfg, validated=True, **kwargs)


def tensorboard_tag(column: str) -> str:
    """A metrics.csv column's TensorBoard tag: evaluation columns under ``eval/``, the rest under ``train/``, with
    the column's own name ('eval_success/reach-v3' -> 'eval/eval_success/reach-v3')."""
    return f"{'eval' if column.startswith('eval_') else 'train'}/{column}"


def _tensorboard_writer_class():
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ImportError("tensorboard=True (--tensorboard) needs the tensorboard package: pip install tensorboard, "
                          "or pip install 'tsac_lite[tensorboard]'") from None
    return SummaryWriter


def _loop(run: Run, stop: StopRequest, progress: bool) -> None:
    """Algorithm 1's outer loop: act in every task's env, store, update, and at the set intervals evaluate and
    checkpoint (at episode boundaries, where a checkpoint is exact)."""
    cfg, env = run.cfg, run.env
    bar = tqdm(total=cfg.steps, initial=run.step, disable=not progress, unit="step", dynamic_ncols=True,
               desc=f"{cfg.algo} {cfg.benchmark}")
    rows = run.log.rows()
    run.last_success = float(rows[-1]["eval_success"]) if rows else math.nan
    obs = env.reset()
    run.restart_clock()
    while run.step < cfg.steps:
        action = run.act(obs)
        result = env.step(action)
        reset_obs = run.reset_early(result)
        run.store(obs, action, result, None if reset_obs is None else run.stored_next_obs(result, reset_obs))
        obs = result.obs
        run.learn()
        if run.step % cfg.eval_every == 0 or run.step == cfg.steps:
            run.evaluate_and_log()
        if result.done.any():
            run.end_episodes(result.done)
            if result.done.all():  # every env at an episode boundary: an exact checkpoint can be written here
                if run.threads is not None:
                    run.threads.apply()  # one thread while another training shares the machine
                run.health.check(run.step, run.train_stats, run.agent, run.last_checkpoint, parameters=True)
                stopping = stop.requested() is not None and run.step < cfg.steps
                if run.step % cfg.checkpoint_every == 0 or run.step == cfg.steps or stopping:
                    run.checkpoint()
                if stopping:
                    bar.close()
                    raise TrainingStopped(run.out, run.step, stop.requested())
            obs = env.reset(result.done) if reset_obs is None else reset_obs
            run.env_rng_before_reset = None
        bar.update(1)
        if run.step % 50 == 0 or run.step == cfg.steps:
            bar.set_postfix(sps=f"{run.steps_per_second():.0f}", success=f"{run.last_success:.2f}", refresh=False)
    bar.close()
    if run.last_checkpoint is None or run.last_checkpoint < run.step:
        # The run ended inside an episode: keep the final state too (a longer resume restarts the episodes).
        run.health.check(run.step, run.train_stats, run.agent, run.last_checkpoint, parameters=True)
        run.checkpoint()


class Run:
    """One training run: its config and folder, training and evaluation envs, agent, replay buffer, random streams,
    running means, step and wall time. ``state_dict`` / ``load_state_dict`` are a checkpoint's content; both read
    the one table of parts in :meth:`_parts`, so what is saved and what is restored cannot drift apart."""

    def __init__(self, cfg: TrainConfig, out: Path):
        self.cfg, self.out = cfg, Path(out)
        self.rng = seed_everything(cfg.seed)
        """Warm-up actions and mini-batch draws."""
        self.env = training_env(cfg)
        try:
            self.eval_env = evaluation_env(cfg, self.env)
            self.agent = make_agent(cfg, self.env.obs_dim, self.env.act_dim, self.env.num_tasks)
            self.buffer = ReplayBuffer(self.env.num_tasks, self.env.obs_dim, self.env.act_dim, cfg.buffer_capacity)
        except BaseException:
            self.close()
            raise
        self.normalizer = (RunningRewardNormalizer(self.env.num_tasks) if cfg.reward_normalization == "running_std"
                           else None)
        self.log = RunDir(self.out).metrics()
        self.writer = None
        """A TensorBoard SummaryWriter that gets every metrics row too, if asked for."""
        self.threads: threads.TrainingSlot | None = None
        """Sets torch's thread count from the machine's other trainings at episode boundaries
        (``tsac_lite.run.threads``);
        None leaves it alone."""
        self.last_success = math.nan
        """The last evaluation's success, for the progress bar."""
        self.train_stats, self.episode_stats = RunningMeans(), RunningMeans()
        self.step, self.wall_time = 0, 0.0
        self.last_checkpoint: int | None = None
        n = self.env.num_tasks
        self.ep_return, self.ep_success = np.zeros(n), np.zeros(n, dtype=bool)
        self._clock, self._clock_step = time.perf_counter(), 0
        self.health = DivergenceCheck(self.out, 0)
        self.env_rng_before_reset: list | None = None
        """The training env's RNG state just before a reset that came before the end of its step's loop iteration
        (:meth:`reset_early`): what a checkpoint at that boundary saves, so a resume replays that reset."""

    # --- state ----------------------------------------------------------------------------------------------------

    def _parts(self) -> dict[str, tuple]:
        """Every part of the run's state, by its key in a checkpoint: (save, restore)."""
        rng, normalizer = self.rng.bit_generator, self.normalizer
        return {
            "step": (lambda: self.step, lambda v: setattr(self, "step", v)),
            "wall_time": (self.elapsed, lambda v: setattr(self, "wall_time", v)),
            "agent": (self.agent.full_state, self.agent.load_full_state),
            "buffer": (self.buffer.state_dict, self.buffer.load_state_dict),
            "numpy_rng": (lambda: rng.state, lambda v: setattr(rng, "state", v)),
            "torch_rng": (torch.get_rng_state, torch.set_rng_state),
            "device_rng": (self._device_rng_state, self._set_device_rng_state),
            "env_rng": (self._env_rng_state, self.env.set_rng_state),
            "eval_env_rng": (self.eval_env.rng_state, self.eval_env.set_rng_state),
            "train_stats": (lambda: self.train_stats.state_dict(), lambda v: self.train_stats.load_state_dict(v)),
            "episode_stats": (lambda: self.episode_stats.state_dict(),
                              lambda v: self.episode_stats.load_state_dict(v)),
            "reward_normalizer": (lambda: None if normalizer is None else normalizer.state_dict(),
                                  lambda v: None if normalizer is None else normalizer.load_state_dict(v)),
        }

    def state_dict(self) -> dict:
        """Everything a resume needs (and the dimensions and task names :func:`load_run` reads); taken while every
        env sits at an episode boundary, before its reset."""
        env = self.env
        return {"dims": {"obs_dim": env.obs_dim, "act_dim": env.act_dim, "num_tasks": env.num_tasks},
                "task_names": env.task_names, **{k: save() for k, (save, _) in self._parts().items()}}

    def _env_rng_state(self) -> list:
        """The training env's RNG state as of the episode boundary: before a reset already made at it, if any."""
        return self.env.rng_state() if self.env_rng_before_reset is None else self.env_rng_before_reset

    _ADDED_PARTS = ("device_rng",)
    """Parts a checkpoint of an earlier tsac_lite may lack; restored as None (nothing to restore) when missing."""

    def _device_rng_state(self) -> torch.Tensor | None:
        """The random generator of the run's accelerator (noise drawn on the device comes from it); None on the CPU.
        Only the run's own device: a resume may see other devices, or fewer."""
        device = torch.device(self.cfg.device)
        if device.type == "cuda":
            return torch.cuda.get_rng_state(device)
        if device.type == "mps":
            return torch.mps.get_rng_state()
        return None

    def _set_device_rng_state(self, state: torch.Tensor | None) -> None:
        device = torch.device(self.cfg.device)
        if state is None or device.type not in ("cuda", "mps"):
            return  # a run saved on the CPU, or resumed on the CPU: the CPU generator is restored on its own
        if device.type == "cuda":
            torch.cuda.set_rng_state(state, device)
        else:
            torch.mps.set_rng_state(state)

    def load_state_dict(self, state: dict) -> None:
        for key, (_, restore) in self._parts().items():
            restore(state.get(key) if key in self._ADDED_PARTS else state[key])
        self.last_checkpoint = self.step
        self.health = DivergenceCheck(self.out, self.step)

    def checkpoint(self) -> None:
        RunDir(self.out).save_checkpoint(self.state_dict())
        self.last_checkpoint = self.step

    def elapsed(self) -> float:
        """Wall time so far, over every session of the run."""
        return self.wall_time + time.perf_counter() - self._clock

    def steps_per_second(self) -> float:
        """Training steps per second since the last evaluation (or the start of this session): the loop's own speed,
        evaluations not counted, as the metrics' ``steps_per_second``."""
        return (self.step - self._clock_step) / max(time.perf_counter() - self._clock, 1e-9)

    def restart_clock(self) -> None:
        """Time from now: steps/s and wall time count training, not what came before the loop."""
        self._clock, self._clock_step = time.perf_counter(), self.step

    # --- one step -------------------------------------------------------------------------------------------------

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Uniform random actions during the warm-up, the policy's samples after it."""
        if self.step < self.cfg.warmup_steps:
            return self.rng.uniform(-1.0, 1.0, size=(self.env.num_tasks, self.env.act_dim)).astype(np.float32)
        return self.agent.act(obs)

    def reset_early(self, result) -> np.ndarray | None:
        """Under ``time_limit_next_obs='reset'``, where the time limit ended an episode: reset the finished envs now,
        before the transition is stored, and return every task's current observation (None otherwise, when the reset
        comes at the end of the loop iteration). The RNG state before this reset is kept for a checkpoint at this
        boundary (:attr:`env_rng_before_reset`)."""
        if self.cfg.time_limit_next_obs != "reset" or not (result.truncated & ~result.terminated).any():
            return None
        self.env_rng_before_reset = self.env.rng_state()
        return self.env.reset(result.done)

    @staticmethod
    def stored_next_obs(result, reset_obs: np.ndarray) -> np.ndarray:
        """The next observations to store: the reset's where the time limit ended an episode, the step's elsewhere."""
        by_time_limit = result.truncated & ~result.terminated
        return np.where(by_time_limit[:, None], reset_obs, result.obs)

    def store(self, obs: np.ndarray, action: np.ndarray, result, next_obs: np.ndarray | None = None) -> None:
        """Record one step of every env: the replay buffer (rewards normalised if set; ``next_obs`` in place of the
        step's observations if given), episode sums, the step."""
        if self.step >= self.cfg.warmup_steps:
            self.agent.observe(result.sparse_reward)
        reward = result.reward if self.normalizer is None else self.normalizer(result.reward)
        self.buffer.add(obs, action, reward, result.sparse_reward, result.obs if next_obs is None else next_obs,
                        result.terminated)
        self.ep_return += result.reward
        self.ep_success |= result.sparse_reward > 0
        self.step += 1

    def learn(self) -> None:
        """The updates due after this step: ``utd_ratio`` per step once the warm-up is over, and on the first of
        those steps ``warmup_updates`` instead where that is set (mtrl's burst at the end of its warm-up)."""
        cfg, step = self.cfg, self.step
        if step <= cfg.warmup_steps:
            return
        due = math.floor((step - cfg.warmup_steps) * cfg.utd_ratio) - math.floor((step - 1 - cfg.warmup_steps)
                                                                                 * cfg.utd_ratio)
        if cfg.warmup_updates and step == cfg.warmup_steps + 1:
            due = cfg.warmup_updates
        for _ in range(due):
            batch = self.buffer.sample(cfg.batch_size_per_task, self.rng, cfg.sampling)
            self.train_stats.add(self.agent.update(batch))

    def end_episodes(self, done: np.ndarray) -> None:
        self.episode_stats.add({"train_return": self.ep_return[done].mean(),
                                "train_success": self.ep_success[done].mean()})
        self.ep_return[done], self.ep_success[done] = 0.0, False

    def evaluate_and_log(self) -> None:
        """Evaluate, write a metrics row and start new running means."""
        self.health.check(self.step, self.train_stats, self.agent, self.last_checkpoint)
        speed = self.steps_per_second()
        evaluation = evaluate_run(self.cfg, self.agent, self.eval_env)
        self.wall_time = self.elapsed()
        row = self._metrics_row(evaluation, speed)
        self.log.append(row)
        if self.writer is not None:
            for key, value in row.items():
                if key != "env_steps" and isinstance(value, float) and math.isfinite(value):
                    self.writer.add_scalar(tensorboard_tag(key), value, global_step=self.step)
            self.writer.flush()
        self.train_stats, self.episode_stats = RunningMeans(), RunningMeans()
        self.last_success = row["eval_success"]
        self.restart_clock()

    def _metrics_row(self, evaluation: dict[str, np.ndarray], speed: float) -> dict:
        task_names, step = self.env.task_names, self.step
        row: dict = {"env_steps": step, "total_env_steps": step * len(task_names), "wall_time": self.wall_time,
                     "steps_per_second": speed, "eval_success": float(evaluation["success"].mean()),
                     "eval_return": float(evaluation["return"].mean())}
        row.update({f"eval_success/{t}": float(s) for t, s in zip(task_names, evaluation["success"])})
        for key in [k for k in evaluation if k.startswith("success_")]:
            row[f"eval_{key}"] = float(evaluation[key].mean())
            row.update({f"eval_{key}/{t}": float(s) for t, s in zip(task_names, evaluation[key])})
        episode = self.episode_stats.means()
        row["train_return"] = episode.get("train_return", math.nan)
        row["train_success"] = episode.get("train_success", math.nan)
        means = self.train_stats.means()
        row.update({k: means.get(k, math.nan) for k in self.agent.metric_names})
        for name, values in self.agent.temperatures().items():
            row.update({f"{name}/{t}": float(v) for t, v in zip(task_names, values)})
        return row

    def close(self) -> None:
        """Close the envs (and the TensorBoard writer); safe on a run whose construction failed half-way."""
        for part in ("env", "eval_env", "writer"):
            if getattr(self, part, None) is not None:
                getattr(self, part).close()

    def __enter__(self) -> Run:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class LoadedRun:
    """A run directory's last checkpoint, ready to use: the agent, its config, task names and replay buffer."""

    agent: object
    config: TrainConfig
    task_names: list[str]
    buffer: ReplayBuffer
    step: int


def load_run(run_dir: str | Path, device: str | None = None) -> LoadedRun:
    """Rebuild the agent and replay buffer of a run's last checkpoint (to film, evaluate or dissect it), on
    ``device``, or on the device the run trained on when None (a run trained on a GPU loads on a CPU-only machine
    with ``device="cpu"``)."""
    run_dir = RunDir(run_dir)
    cfg = run_dir.config()
    if device is not None:
        cfg = dataclasses.replace(cfg, device=device).validate()
    else:
        try:
            check_device(cfg.device)
        except ConfigError as err:
            raise ConfigError(f"{run_dir.path} trained on {cfg.device!r}, which is not here ({err}); load it on "
                              "another device: device='cpu' (--device cpu)") from None
    ckpt, _, _ = run_dir.last_checkpoint()
    if ckpt is None:
        raise FileNotFoundError(f"{run_dir / CHECKPOINT_FILE} does not exist: the run has not reached its first "
                                "checkpoint")
    dims = ckpt["dims"]
    agent = make_agent(cfg, **dims)
    agent.load_full_state(ckpt["agent"])
    buffer = ReplayBuffer(dims["num_tasks"], dims["obs_dim"], dims["act_dim"], cfg.buffer_capacity)
    buffer.load_state_dict(ckpt["buffer"])
    return LoadedRun(agent, cfg, ckpt["task_names"], buffer, ckpt["step"])
