"""A run directory and the files in it, and the one rule for when a config may continue the run it holds.

A run directory holds

* ``config.json``: the run's :class:`~tsac_lite.run.config.TrainConfig`;
* ``metrics.csv``: one row per evaluation (:class:`~tsac_lite.run.metrics.MetricsLog`);
* ``checkpoint.pt`` and ``checkpoint.prev.pt``: the last two checkpoints (``tsac_lite.run.checkpoint``);
* ``failure.json``: written when the run diverged (``tsac_lite.run.faults``), with the resumes made since;
* ``robust_score.json``: a final policy's robust scores, when asked for (``tsac_lite.run.evaluation``);
* ``tensorboard/``: the metrics as TensorBoard scalars, when asked for;
* in a study's runs, ``provenance.json``: every session that trained it (``tsac_lite.experiments.sessions``).

A :class:`RunDir` reads ``config.json`` once, at its first use, and derives what it says from that reading.
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from tsac_lite.run import config as config_lib
from tsac_lite.run.checkpoint import CHECKPOINT_FILE, CheckpointError, find_checkpoint, save_checkpoint
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.faults import FAILURE_FILE, RECOVERY_FIELDS, utc_now
from tsac_lite.run.files import load_json, quoted, save_json
from tsac_lite.run.metrics import METRICS_FILE, MetricsLog

CONFIG_FILE = "config.json"
ROBUST_SCORE_FILE = "robust_score.json"
"""A final policy's robust scores (``evaluate --robust --save``, :mod:`tsac_lite.run.evaluation`), beside it."""
TENSORBOARD_DIR = "tensorboard"


class RunDir:
    """One run's folder (see the module docstring for its files)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._saved: TrainConfig | None = None  # config.json as read at the first config(); None until then

    def __repr__(self) -> str:
        return f"RunDir({str(self.path)!r})"

    def __truediv__(self, name: str) -> Path:
        return self.path / name

    # -- the config --------------------------------------------------------------------------------------------------

    def holds_run(self) -> bool:
        """Whether a run was started here (its config.json exists)."""
        return (self.path / CONFIG_FILE).exists()

    def config(self) -> TrainConfig:
        """The config the run was saved with (a FileNotFoundError naming the file if there is none): config.json is
        read at the first call, and each call returns a copy of its own, which the caller may change."""
        if self._saved is None:
            path = self.path / CONFIG_FILE
            if not path.exists():
                raise FileNotFoundError(f"{path} does not exist: {self.path} holds no run")
            self._saved = config_lib.from_dict(TrainConfig, load_json(path))
        return copy.deepcopy(self._saved)

    def write_config(self, cfg: TrainConfig) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        save_json(self.path / CONFIG_FILE, config_lib.to_dict(cfg))
        self._saved = None  # the next config() reads the file just written

    def diverged(self) -> bool:
        """Whether the run stopped on a divergence (it has a failure.json)."""
        return (self.path / FAILURE_FILE).exists()

    def differences(self, cfg: TrainConfig) -> tuple[list[str], list[str]]:
        """The resume rule: ``(refused, recovery)``, the differences between the saved config and ``cfg`` that stop
        ``cfg`` from continuing the run, and those it may change because the run diverged.

        Every difference counts except ``steps``, those in config sections the run's algorithm does not read and
        ``success`` under v2 rewards (:func:`~tsac_lite.run.config.resume_differences`); after a divergence the
        optimisation settings of :data:`~tsac_lite.run.faults.RECOVERY_FIELDS` may change too."""
        diff = config_lib.resume_differences(self.config(), cfg)
        if not self.diverged():
            return diff, []
        recovery = [d for d in diff if d.startswith(tuple(f"{f}:" for f in RECOVERY_FIELDS))]
        return [d for d in diff if d not in recovery], recovery

    def check_resume(self, cfg: TrainConfig) -> list[str]:
        """A ConfigError naming every refused difference (:meth:`differences`); else the recovery changes."""
        refused, recovery = self.differences(cfg)
        if refused:
            allowed = (f"after its divergence only 'steps' and {', '.join(RECOVERY_FIELDS)} may change"
                       if self.diverged() else "only 'steps' may change")
            raise ConfigError(f"cannot resume {self.path} with a different config ({allowed}): " + "; ".join(refused))
        return recovery

    def start(self, cfg: TrainConfig | None, resume: bool, *, validated: bool = False
              ) -> tuple[TrainConfig, dict | None]:
        """Ready the folder for training: write config.json for a new run, or check ``cfg`` against the saved one and
        load the last checkpoint for a resume. Returns the config in force and the checkpoint (None if there is
        none). ``cfg=None`` resumes with the saved config. ``cfg`` is validated unless the caller says it has done so
        (``validated``)."""
        if not resume:
            if cfg is None:
                raise ValueError("a new run needs a config")
            if not validated:
                cfg.validate()
            if self.holds_run():
                raise FileExistsError(f"{self.path} already holds a run; resume it (--resume {self.path}) or choose "
                                      "another --out")
            self.write_config(cfg)
            return cfg, None
        if not self.holds_run():
            raise FileNotFoundError(f"cannot resume: {self.path / CONFIG_FILE} does not exist")
        saved = self.config()
        if cfg is not None:
            if not validated:  # an invalid value is named as such, before it is compared with the saved one
                cfg.validate()
            recovery = self.check_resume(cfg)
            if recovery:
                failure = load_json(self.path / FAILURE_FILE)
                failure.setdefault("resumed_with", []).append({"time": utc_now(), "changes": recovery})
                save_json(self.path / FAILURE_FILE, failure)
                saved = cfg
            saved.steps = cfg.steps
        if saved is not cfg:  # cfg itself is validated above
            saved.validate()
        ckpt, ckpt_path, notes = self.last_checkpoint()
        for note in notes:
            tqdm.write(f"{note}; resuming from {ckpt_path.name} (step {ckpt['step']:,}) instead", file=sys.stderr)
        if ckpt is not None and saved.steps < ckpt["step"]:
            raise ConfigError(f"steps: {saved.steps} is below the {ckpt['step']} steps {self.path} has already "
                              "trained")
        self._check_rows_after(0 if ckpt is None else ckpt["step"], ckpt_path, saved)
        self.write_config(saved)  # a longer horizon is recorded before training on
        return saved, ckpt

    # -- metrics and checkpoints -------------------------------------------------------------------------------------

    def _check_rows_after(self, step: int, ckpt_path: Path | None, cfg: TrainConfig) -> None:
        """A CheckpointError, with nothing changed, if a resume from ``step`` would drop metrics rows more than two
        checkpoint intervals later: a kill, or a damaged last checkpoint passed over, leaves fewer rows after the
        checkpoint resumed from, and those the resume writes again."""
        rows, _ = self.metrics()._read()  # a last row cut short is left out here without a warning: the resume says so
        last = int(rows[-1]["env_steps"]) if rows else 0
        if last - step > 2 * cfg.checkpoint_every:
            source = f"{ckpt_path} is at step {step:,}" if ckpt_path is not None else "the run has no checkpoint"
            raise CheckpointError(f"{source}, but {self / METRICS_FILE} records evaluations up to step {last:,}, "
                                  "more than two checkpoint intervals later: a resume would drop those rows, so none "
                                  "is made and nothing was changed. Restore the checkpoints from a copy")

    def metrics(self) -> MetricsLog:
        return MetricsLog(self.path / METRICS_FILE)

    def trained_steps(self) -> int:
        """Steps per task of the last evaluation in metrics.csv (0 if none)."""
        rows = self.metrics().rows()
        return int(rows[-1]["env_steps"]) if rows else 0

    def last_checkpoint(self) -> tuple[dict | None, Path | None, list[str]]:
        """The newest whole checkpoint that fits the run's config (:func:`check_checkpoint`): ``(state, path, notes)``
        (:func:`~tsac_lite.run.checkpoint.find_checkpoint`)."""
        cfg = self.config() if self.holds_run() else None
        return find_checkpoint(self.path, None if cfg is None else lambda state, path: check_checkpoint(state, cfg,
                                                                                                         path))

    def save_checkpoint(self, state: dict) -> None:
        save_checkpoint(self.path / CHECKPOINT_FILE, state)


_BUFFER_ARRAYS = {"obs": ("obs_dim",), "action": ("act_dim",), "reward": (), "sparse_reward": (),
                  "next_obs": ("obs_dim",), "terminal": ()}
"""The replay buffer's arrays in a checkpoint: each (tasks, transitions stored, *these dims), float32."""


def check_checkpoint(state: dict, cfg: TrainConfig, path: Path) -> None:
    """A CheckpointError naming ``path`` unless the values of a checkpoint that loaded fit the run's config ``cfg``:
    the step, the dims, the task names, every tensor of the agent (by name, shape and dtype, against the networks
    the config describes, laid out on torch's meta device) and its optimisers' moments, the replay buffer's sizes and
    arrays, and the reward normaliser's. Checked before any of it is used, so a misshapen checkpoint is passed over as
    a damaged one is."""
    import dataclasses

    import numpy as np
    import torch

    from tsac_lite.run import envs
    from tsac_lite.run.agents import make_agent

    def refuse(problem: str) -> CheckpointError:
        return CheckpointError(f"{path} does not fit the run's {CONFIG_FILE}: {problem}")

    def plain_int(value: Any) -> bool:
        return type(value) is int

    step = state.get("step")
    if not (plain_int(step) and step >= 0):
        raise refuse(f"its step is {quoted(step)}, not a count of steps >= 0")
    names = envs.task_names(cfg.benchmark)
    if state.get("task_names") != names:
        raise refuse(f"its task names are {quoted(state.get('task_names'))}, {cfg.benchmark}'s are {quoted(names)}")
    dims = state.get("dims")
    if not (isinstance(dims, dict) and set(dims) == {"obs_dim", "act_dim", "num_tasks"}
            and all(plain_int(v) and 0 < v <= 100_000 for v in dims.values()) and dims["num_tasks"] == len(names)):
        raise refuse(f"its dims are {quoted(dims, 200)}, not positive obs_dim, act_dim and num_tasks = {len(names)}")
    wall_time = state.get("wall_time")
    if not (type(wall_time) in (int, float) and np.isfinite(wall_time) and wall_time >= 0):
        raise refuse(f"its wall_time is {quoted(wall_time)}, not a number of seconds")
    agent_state = state.get("agent")
    if not (isinstance(agent_state, dict) and isinstance(agent_state.get("modules"), dict)
            and isinstance(agent_state.get("optimizers"), dict)):
        raise refuse("its agent is not a dict of modules and optimizers")
    with torch.random.fork_rng(devices=[]), torch.device("meta"):  # shapes only: no memory, no random draws
        agent = make_agent(dataclasses.replace(cfg, device="meta"), **dims)
    expected, modules = agent.state_dict(), agent_state["modules"]
    problems = [f"tensor {name!r} is missing" for name in sorted(set(expected) - set(modules))]
    problems += [f"tensor {quoted(name)} belongs to no network of the config"
                 for name in sorted(set(modules) - set(expected))]
    for name in sorted(set(expected) & set(modules)):
        want, got = expected[name], modules[name]
        if not isinstance(got, torch.Tensor):
            problems.append(f"{name!r} is a {type(got).__name__}, not a tensor")
        elif got.shape != want.shape or got.dtype != want.dtype:
            problems.append(f"tensor {name!r} is {got.dtype} of shape {list(got.shape)}, the config's network holds "
                            f"{want.dtype} of shape {list(want.shape)}")
    optimizers = agent_state["optimizers"]
    if set(optimizers) != set(agent.optimizers):
        problems.append(f"its optimizers are {quoted(sorted(map(str, optimizers)))}, the agent's are "
                        f"{sorted(agent.optimizers)}")
    else:
        for key, optimizer in agent.optimizers.items():
            problems += _optimizer_problems(key, optimizers[key], optimizer)
    if problems:
        raise refuse("; ".join(problems[:5]) + (f"; and {len(problems) - 5} more" if len(problems) > 5 else ""))
    buffer = state.get("buffer")
    capacity = cfg.buffer_capacity // len(names)
    if not (isinstance(buffer, dict) and set(buffer) == {*_BUFFER_ARRAYS, "pos", "size", "capacity_per_task"}):
        raise refuse("its replay buffer does not hold the buffer's arrays, pos, size and capacity_per_task")
    size, pos = buffer["size"], buffer["pos"]
    if buffer["capacity_per_task"] != capacity:
        raise refuse(f"its replay buffer holds {quoted(buffer['capacity_per_task'])} slots per task, the config's "
                     f"{capacity} (buffer_capacity {cfg.buffer_capacity} over {len(names)} tasks)")
    if not (plain_int(size) and plain_int(pos) and 0 <= size <= capacity and 0 <= pos < capacity
            and (size == capacity or pos == size)):
        raise refuse(f"its replay buffer's size {quoted(size)} and position {quoted(pos)} do not fit its "
                     f"{capacity} slots per task")
    for name, trailing in _BUFFER_ARRAYS.items():
        array, shape = buffer[name], (len(names), size, *(dims[d] for d in trailing))
        if not (isinstance(array, np.ndarray) and array.dtype == np.float32 and array.shape == shape):
            what = f"{array.dtype} of shape {array.shape}" if isinstance(array, np.ndarray) else type(array).__name__
            raise refuse(f"its replay buffer's {name} is {what}, not float32 of shape {shape}")
    normalizer = state.get("reward_normalizer")
    if cfg.reward_normalization == "none":
        if normalizer is not None:
            raise refuse("it holds a reward normaliser, which the config does not use")
    elif not (isinstance(normalizer, dict) and set(normalizer) == {"rate", "mean", "var"}
              and all(isinstance(normalizer[k], np.ndarray) and normalizer[k].dtype == np.float64
                      and normalizer[k].shape == (len(names),) for k in ("mean", "var"))):
        raise refuse(f"its reward normaliser is not a rate and float64 mean and var of {len(names)} tasks")
    for key in ("env_rng", "eval_env_rng"):
        if key in state and len(state[key]) != len(names):
            raise refuse(f"its {key} holds {len(state[key])} env states for {len(names)} tasks")


def _optimizer_problems(key: str, saved: Any, optimizer) -> list[str]:
    """What in a checkpoint's state of optimiser ``key`` does not fit ``optimizer`` (of the config's agent): its
    parameter groups and, for each parameter, the shape of every moment it keeps."""
    import torch

    groups = [list(group["params"]) for group in optimizer.param_groups]
    if not (isinstance(saved, dict) and isinstance(saved.get("param_groups"), list) and isinstance(saved.get("state"),
                                                                                                   dict)):
        return [f"optimizer {key!r} is not an optimiser's state"]
    saved_groups = saved["param_groups"]
    if [len(g.get("params", ())) if isinstance(g, dict) else None for g in saved_groups] != [len(g) for g in groups]:
        return [f"optimizer {key!r} holds other parameter groups than the config's agent"]
    params = {index: param for group, saved_group in zip(groups, saved_groups)
              for param, index in zip(group, saved_group["params"])}
    problems = []
    for index, moments in saved["state"].items():
        if index not in params or not isinstance(moments, dict):
            problems.append(f"optimizer {key!r} keeps a state for {quoted(index)}, a parameter it does not have")
            continue
        for name, value in moments.items():
            if isinstance(value, torch.Tensor) and value.dim() > 0 and value.shape != params[index].shape:
                problems.append(f"optimizer {key!r}'s {quoted(name, raw=True)} of parameter {index} has shape "
                                f"{list(value.shape)}, the parameter {list(params[index].shape)}")
    return problems
