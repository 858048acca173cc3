"""A run's settings: :class:`TrainConfig` (benchmark, horizon, data collection, evaluation, checkpoints) holding one
section per algorithm (``tsac_lite.algos.settings``), and the round trip through config.json.

Defaults follow mtrl unless a field's docstring says otherwise. ``validate`` raises a :class:`ConfigError` that
names the bad value and the valid ones; nothing is silently corrected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import torch

from tsac_lite.algos import registry
from tsac_lite.algos.precision import PRECISIONS
from tsac_lite.algos.registry import ALGORITHMS
from tsac_lite.algos.settings import (
    CAREConfig,
    ConfigError,
    PCGradConfig,
    SACConfig,
    SoftModConfig,
    TSACConfig,
    check_bool,
    check_int,
    check_one_of,
    check_positive_int,
)
from tsac_lite.run.files import quoted
from tsac_lite.run.replay import SAMPLING_MODES, TIME_LIMIT_NEXT_OBS

__all__ = ["CAREConfig", "ConfigError", "PCGradConfig", "SACConfig", "SoftModConfig", "TSACConfig", "TrainConfig"]


@dataclass
class TrainConfig:
    """One training run: benchmark, horizon, data collection, evaluation and checkpoints."""

    algo: str = "mtsac"
    """Algorithm: mtsac, care, softmod, pcgrad, tsac (TSAC on the MT-SAC trunk) or tsac-care (TSAC on CARE, the
    paper's); ``tsac_lite.algos.registry`` describes each."""
    benchmark: str = "MT10"
    """'MT10', 'MT50', or one Meta-World v3 task name such as 'reach-v3' (MT1)."""
    steps: int = 20_000
    """Training length in steps per task: one step is one step of every task's env (the paper's unit)."""
    seed: int = 1
    """Seeds torch, numpy, the random warm-up actions and the environments."""
    device: str = "cpu"
    """Torch device for the networks: 'cpu', 'cuda', 'cuda:N' or 'mps'."""
    torch_threads: int = 0
    """Threads torch may use on the CPU; 0 leaves torch's default."""
    precision: str = "fp32"
    """Precision of the gradient updates: 'fp32', or 'bf16' (matmuls in bfloat16 with fp32 master weights, optimiser
    state, outputs, targets and losses; for CPUs with AMX/AVX512-bf16 and CUDA). Acting and evaluation run in fp32."""
    warmup_steps: int = 1_500
    """Steps per task with uniformly random actions before the policy acts and updates start (mtrl: 1,500)."""
    warmup_updates: int = 0
    """Gradient updates run at once on the first update step, in place of that step's utd_ratio updates: mtrl runs
    1,500 when its 1,500 warm-up steps end. 0 starts at utd_ratio updates per step."""
    utd_ratio: float = 1.0
    """Gradient updates per step (update-to-data ratio); 0.5 updates every other step."""
    batch_size_per_task: int = 128
    """Transitions per task in one mini-batch (mtrl: 128, so 1,280 on MT10)."""
    buffer_capacity: int = 1_000_000
    """Replay capacity in transitions over all tasks (split evenly between tasks)."""
    sampling: str = "equal"
    """Mini-batch composition: 'equal' (the same share per task) or 'uniform' (over all stored transitions)."""
    max_episode_steps: int = 500
    """Episode length; Meta-World v3 uses 500, mtrl (Meta-World v1) used 150."""
    reward_version: str = "v2"
    """Meta-World dense reward: 'v2' (default of v3) or 'v1' (the 2019 rewards, as mtrl's Meta-World v1 envs)."""
    success: str = "standard"
    """Success test of evaluation and of the sparse reward R^s: 'standard' (Meta-World v3's, in every reward version)
    or 'reward_version' (Meta-World 3.1.1's test on the chosen reward's distances, which under v1 changes meaning on
    most MT10 tasks; what runs saved without this field used)."""
    one_hot_input: bool = True
    """Whether the networks read the one-hot task id appended to the state. False feeds MT-SAC and PCGrad the state
    alone, as mtrl's MT-SAC: only the per-task temperatures tell tasks apart. CARE, Soft Modularization and TSAC need
    the task id and refuse False."""
    goals: str = "random"
    """'random' (Meta-World v3: a new goal, one of the task's 50, at every reset; evaluation draws from another 50,
    held out) or 'fixed' (one goal per task for the whole run, drawn from the seed, as mtrl; evaluation then uses the
    training goals)."""
    reward_normalization: str = "none"
    """'none', or 'running_std': dense rewards divided by a running standard deviation per task (mtrl's, rate 0.001)
    before they enter the replay buffer. Sparse rewards, returns in metrics.csv and evaluation are never normalised."""
    observation: str = "v3"
    """What every agent observes of each task before the one-hot id: 'v3' (Meta-World v3's 39 entries) or 'v1' (the
    12 of Meta-World's V1 environments that mtrl ran: hand, object and goal positions, read from the v3 state; v3's
    models, dynamics, rewards and success test unchanged). ``tsac_lite.run.envs.V1_LAYOUT`` gives the layout."""
    time_limit_next_obs: str = "final"
    """The next observation stored for a transition that the time limit ended: 'final' (the episode's true last
    observation) or 'reset' (the first observation of the next episode, as mtrl stored it). Either is bootstrapped;
    transitions ended any other way are stored as they are."""
    vector_strategy: str = "sync"
    """'sync' steps every task in this process; 'async' gives each task a worker process."""
    eval_every: int = 5_000
    """Steps per task between evaluations; the last step is always evaluated."""
    eval_episodes: int = 5
    """Evaluation episodes per task (deterministic policy, success at any step; Meta-World's protocol uses 50)."""
    checkpoint_every: int = 5_000
    """Steps per task between checkpoints; must be a multiple of max_episode_steps (episode boundaries)."""
    sac: SACConfig = field(default_factory=SACConfig)
    """Soft Actor-Critic settings shared by every algorithm."""
    tsac: TSACConfig = field(default_factory=TSACConfig)
    """TSAC's own settings (used by the 'tsac' algorithms only)."""
    care: CAREConfig = field(default_factory=CAREConfig)
    """CARE's encoder sizes (used by 'care' and 'tsac-care' only)."""
    softmod: SoftModConfig = field(default_factory=SoftModConfig)
    """Soft Modularization's network and loss reweighting (used by 'softmod' only)."""
    pcgrad: PCGradConfig = field(default_factory=PCGradConfig)
    """PCGrad's options (used by 'pcgrad' only)."""

    def validate(self) -> TrainConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self when all are valid."""
        from tsac_lite.run import envs  # here, not at the top: reading a config must not load Meta-World

        check_types(self)
        check_one_of("algo", self.algo, sorted(ALGORITHMS))
        try:
            n_tasks = len(envs.task_names(self.benchmark))
        except ValueError as err:
            raise ConfigError(f"benchmark: {err}") from None
        for name in ("steps", "batch_size_per_task", "buffer_capacity", "max_episode_steps", "eval_every",
                     "eval_episodes", "checkpoint_every"):
            check_positive_int(name, getattr(self, name))
        check_int("seed", self.seed)
        if not 0 <= self.seed <= SEED_MAX - EVAL_SEED_OFFSET:
            raise ConfigError(f"seed: {self.seed} must lie in [0, {SEED_MAX - EVAL_SEED_OFFSET}]: numpy's legacy "
                              f"seeding, which Meta-World uses, takes seeds below 2**32, and the evaluation envs use "
                              f"seed + {EVAL_SEED_OFFSET}")
        check_int("torch_threads", self.torch_threads)
        if self.torch_threads < 0:
            raise ConfigError(f"torch_threads: {self.torch_threads} is negative; use 0 for torch's default or a count")
        check_int("warmup_steps", self.warmup_steps)
        check_int("warmup_updates", self.warmup_updates)
        if self.warmup_updates < 0:
            raise ConfigError(f"warmup_updates: {self.warmup_updates} is negative; use 0 for no burst of updates")
        check_bool("one_hot_input", self.one_hot_input)
        if not self.one_hot_input and not ALGORITHMS[self.algo].task_id_optional:
            optional = [name for name, a in ALGORITHMS.items() if a.task_id_optional]
            raise ConfigError(f"one_hot_input: False is only for {optional}; algo {self.algo!r} needs "
                              "the task id")
        if not 0 <= self.warmup_steps < self.steps:
            raise ConfigError(f"warmup_steps: {self.warmup_steps} must be >= 0 and shorter than the run "
                              f"(steps = {self.steps}), or no update would ever happen")
        if not (isinstance(self.utd_ratio, (int, float)) and math.isfinite(self.utd_ratio) and self.utd_ratio > 0):
            raise ConfigError(f"utd_ratio: {self.utd_ratio!r} must be a positive number")
        if self.buffer_capacity < n_tasks:
            raise ConfigError(f"buffer_capacity: {self.buffer_capacity} is below one transition per task "
                              f"({n_tasks} tasks)")
        batch = self.batch_size_per_task * n_tasks
        if batch > self.buffer_capacity:
            raise ConfigError(f"batch_size_per_task: a batch of {self.batch_size_per_task} x {n_tasks} tasks = {batch} "
                              f"is larger than the buffer (buffer_capacity = {self.buffer_capacity})")
        check_one_of("sampling", self.sampling, list(SAMPLING_MODES))
        envs.check_options(self.max_episode_steps, self.reward_version, self.success, self.goals,
                           self.vector_strategy, self.reward_normalization, self.observation)
        check_one_of("time_limit_next_obs", self.time_limit_next_obs, list(TIME_LIMIT_NEXT_OBS))
        if self.checkpoint_every % self.max_episode_steps:
            raise ConfigError(f"checkpoint_every: {self.checkpoint_every} is not a multiple of max_episode_steps "
                              f"({self.max_episode_steps}); checkpoints are taken at episode boundaries")
        check_device(self.device)
        check_one_of("precision", self.precision, list(PRECISIONS))
        self.sac.validate()
        self.tsac.validate()
        self.care.validate()
        self.softmod.validate()
        self.pcgrad.validate()
        return self


SEED_MAX = 2**32 - 1
"""The largest seed numpy's legacy ``np.random.seed`` takes."""

EVAL_SEED_OFFSET = 10_000
"""Evaluation envs are seeded with seed + this, so they never share random streams with training envs. Under random
goals that also gives them other goals (Meta-World draws each task's 50 from the seed): success on held-out goals of
the same distribution. Under fixed goals they take the training goals
(:func:`~tsac_lite.run.evaluation.evaluation_env`)."""


def check_types(cfg: Any, prefix: str = "") -> None:
    """A ConfigError naming the first field of ``cfg`` (and of its sections) whose value is not of the field's type:
    an int is not a bool, a number is an int or a finite float (not a bool, not a string), a tuple is a list or tuple
    of its items, a section is a section. Read from the fields' annotations, so a field added later is checked too."""
    hints = _resolved_types(type(cfg))
    for f in dataclasses.fields(cfg):
        value, hint, name = getattr(cfg, f.name), hints[f.name], prefix + f.name
        if dataclasses.is_dataclass(hint):
            if not isinstance(value, hint):
                raise ConfigError(f"{name}: {quoted(value)} is not a section of settings (a mapping of its fields)")
            check_types(value, name + ".")
        elif not _fits(value, hint):
            raise ConfigError(f"{name}: {quoted(value)} must be {_kind(hint)}")


def _fits(value: Any, hint: Any) -> bool:
    """Whether ``value`` is of the annotated type ``hint`` (the types config fields have; any other passes)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        return any(_fits(value, arg) for arg in args)
    if origin is tuple:
        item = args[0] if args else Any
        return isinstance(value, (tuple, list)) and all(_fits(v, item) for v in value)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return type(value) is int
    if hint is float:
        return type(value) in (int, float) and math.isfinite(value)
    if hint is str:
        return isinstance(value, str)
    return True


def _kind(hint: Any) -> str:
    """How an error names the annotated type ``hint``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_kind(arg) for arg in args)
    if origin is tuple:
        return f"a list of {_kind(args[0]).removeprefix('a ').removeprefix('an ')}s" if args else "a list"
    return {type(None): "null", bool: "true or false", int: "an int", float: "a finite number",
            str: "a string"}.get(hint, str(hint))


def check_device(device: str) -> torch.device:
    """The torch device named by ``device``; a ConfigError if it is unknown or not present on this machine."""
    valid = "'cpu', 'cuda', 'cuda:N' or 'mps'"
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ConfigError(f"device: {device!r} is not a torch device; use {valid}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"device: {device!r} asked for CUDA but torch sees no CUDA device here; use 'cpu'")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise ConfigError(f"device: {device!r} but only {torch.cuda.device_count()} CUDA device(s) exist")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise ConfigError(f"device: {device!r} asked for MPS, which is not available here; use 'cpu'")
    elif dev.type != "cpu":
        raise ConfigError(f"device: {device!r} is not supported; use {valid}")
    return dev


# ----------------------------------------------------------------------------------------------------------------
# Plain-dict round trip (config.json) and field documentation (CLI help).


def to_dict(cfg: Any) -> dict[str, Any]:
    """The config as JSON-ready nested dicts (tuples become lists)."""
    return dataclasses.asdict(cfg)


ABSENT_FIELDS: dict[str, Any] = {"TSACConfig.acp_init_temperature": None, "TSACConfig.eval_sp_alone": False,
                                  "TrainConfig.success": "reward_version"}
"""What a config saved before a field existed meant by leaving it out, where that differs from the field's default
today ('Class.field': value): alpha_acp started at the SP's temperature, the SP alone was not evaluated, and success
was the reward version's test. A run saved then resumes as it trained."""


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Build ``cls`` from nested dicts, rejecting unknown keys by name (a misspelt key never does nothing).

    A field the dict leaves out takes its default, or its :data:`ABSENT_FIELDS` value where it has one (a config saved
    before the field existed), also inside a section left out whole.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{cls.__name__}: {quoted(data)} is not a mapping of its fields")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(map(str, set(data) - set(known)))
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown field(s) {unknown}; valid fields are {sorted(known)}")
    kwargs = {}
    hints = _resolved_types(cls)
    for name in known:
        sub = hints[name]
        if name not in data:
            if dataclasses.is_dataclass(sub):
                kwargs[name] = from_dict(sub, {})
            elif f"{cls.__name__}.{name}" in ABSENT_FIELDS:
                kwargs[name] = ABSENT_FIELDS[f"{cls.__name__}.{name}"]
            continue
        value = data[name]
        if dataclasses.is_dataclass(sub):
            if not isinstance(value, dict):
                raise ConfigError(f"{name}: {quoted(value)} is not a section of settings (a mapping of its fields)")
            kwargs[name] = from_dict(sub, value)
        elif isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


@cache
def _resolved_types(cls: type) -> dict[str, Any]:
    import typing

    return typing.get_type_hints(cls)


def checkpoint_interval(eval_every: int, max_episode_steps: int) -> int:
    """A ``checkpoint_every`` to go with ``eval_every``: the largest multiple of the episode length not above it (at
    least one episode). Checkpoints are written at episode boundaries only, where a resume is exact."""
    return max_episode_steps * max(1, eval_every // max_episode_steps)


def resume_differences(saved: Any, cfg: Any) -> list[str]:
    """What stops ``cfg`` from continuing a run made with ``saved`` (:func:`compare`): every difference but ``steps``,
    ``success`` under v2 rewards and, for the same algorithm, those in config sections it does not read (an MT-SAC run
    ignores ``tsac``)."""
    same_algo = isinstance(cfg, TrainConfig) and saved.algo == cfg.algo and cfg.algo in ALGORITHMS
    return compare(saved, cfg, may_differ=("steps",), read_by=(cfg.algo,) if same_algo else None,
                   success_alike=True)


def differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Field paths where two configs of the same class differ, as 'name: a -> b' (:func:`compare` with no field
    allowed to differ)."""
    return compare(a, b, prefix=prefix)


UNSET = "(unset)"
"""How :func:`compare` shows a field one of two sets of overrides leaves out."""


def compare(a: Any, b: Any, *, may_differ: tuple[str, ...] = (), read_by: tuple[str, ...] | None = None,
            success_alike: bool = False, prefix: str = "") -> list[str]:
    """The differences between two configs that count, each named 'field: a -> b' ('sac.tau: 0.005 -> 0.01'): the
    one rule for comparing configs, which resume, a study's growth, the results and the notebooks follow.

    ``a`` and ``b`` are configs of the same class, walked in field order, or two sets of overrides ({dotted path:
    value}), walked in sorted order, where a path one of them leaves out shows as :data:`UNSET`. Differences that do
    not count: the fields or sections named in ``may_differ`` ('steps', 'tsac'); with ``read_by`` (algorithm names),
    the algorithm sections none of them reads; with ``success_alike``, ``success`` when both configs use v2 rewards,
    under which both success tests are the same.
    """
    if isinstance(a, dict) and isinstance(b, dict):
        paths = sorted(set(a) | set(b))
        pairs = [(path, a.get(path, UNSET), b.get(path, UNSET)) for path in paths]
        return [f"{prefix}{path}: {va!r} -> {vb!r}" for path, va, vb in pairs
                if va != vb and path not in may_differ]
    skip = set(may_differ)
    if read_by is not None:
        read = {s for name in read_by for s in registry.get(name).sections_read}
        skip |= {f.name for f in dataclasses.fields(a)
                 if dataclasses.is_dataclass(getattr(a, f.name)) and f.name not in read}
    if success_alike and a.reward_version == b.reward_version == "v2":
        skip.add("success")
    out = []
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name in skip:
            continue
        if dataclasses.is_dataclass(va):
            out += compare(va, vb, prefix=prefix + f.name + ".")
        elif va != vb:
            out.append(f"{prefix}{f.name}: {va!r} -> {vb!r}")
    return out


def with_overrides(cfg: Any, overrides: dict[str, Any]) -> Any:
    """A copy of ``cfg`` with dotted-path fields replaced by JSON values (``{"sac.tau": 0.01, "steps": 500}``).

    An unknown path raises ConfigError naming the valid fields; the copy is not validated (call ``validate``).
    """
    data = to_dict(cfg)
    for path, value in overrides.items():
        node, cls = data, type(cfg)
        *parents, leaf = path.split(".")
        for name in parents:
            if not isinstance(node.get(name), dict):
                raise ConfigError(f"{path}: {name!r} is not a section of {cls.__name__}; sections are "
                                  f"{sorted(k for k, v in node.items() if isinstance(v, dict))}")
            node, cls = node[name], _resolved_types(cls)[name]
        if leaf not in node or isinstance(node[leaf], dict):
            raise ConfigError(f"{path}: {leaf!r} is not a field of {cls.__name__}; valid fields are "
                              f"{sorted(k for k, v in node.items() if not isinstance(v, dict))}")
        node[leaf] = value
    return from_dict(type(cfg), data)
