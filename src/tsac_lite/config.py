"""Every hyperparameter of a run, as typed dataclasses with one docstring per field.

Defaults follow mtrl (the reference code of CARE, MT-SAC, Soft Modularization and PCGrad, on which TSAC
builds) unless a field's docstring says otherwise. ``validate`` raises a :class:`ConfigError` that names the
bad value and the valid ones; nothing is silently corrected.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import torch

from tsac_lite.editing import DISTANCES, EDITING_FUNCTIONS
from tsac_lite.networks import INITIALISATIONS
from tsac_lite.precision import PRECISIONS
from tsac_lite.registry import ALGORITHMS
from tsac_lite.replay import SAMPLING_MODES


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field, the value and what is allowed."""


@dataclass
class SACConfig:
    """Soft Actor-Critic with one temperature per task ("disentangled alphas"), shared by every algorithm."""

    hidden_sizes: tuple[int, ...] = (400, 400, 400)
    """Widths of the hidden layers of actor and critic MLPs (mtrl: 3 x 400, ReLU)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor(s)."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of the per-task log-temperatures."""
    adam_eps: float = 1e-8
    """Adam epsilon for every optimiser (metaworld-algorithms uses 1e-5)."""
    gamma: float = 0.99
    """Discount factor."""
    tau: float = 0.005
    """Polyak rate of the target critics, applied after every update."""
    encoder_tau: float = 0.05
    """Polyak rate of the target encoder (CARE's state and task encoders; mtrl: 0.05)."""
    init_temperature: float = 1.0
    """Initial entropy temperature alpha of every task."""
    target_entropy: float | None = None
    """Entropy target of each task's temperature; None means -|A| (-4 on Meta-World)."""
    log_std_min: float = -20.0
    """Lower bound of the actor's log standard deviation."""
    log_std_max: float = 2.0
    """Upper bound of the actor's log standard deviation."""
    grad_clip: float | None = None
    """Global-norm gradient clipping for actor and critic; None disables it (mtrl)."""
    reward_scale: float = 1.0
    """Dense rewards are multiplied by this before the TD target (Meta-World v2 rewards lie in [0, 10])."""
    init: str = "torch"
    """Initialisation of every linear layer of the agent's networks: 'torch' (PyTorch's default, U(+-1/sqrt(fan_in))
    on weights and biases) or 'xavier' (Xavier-uniform weights and zero biases, per ensemble member: mtrl's)."""

    def validate(self) -> SACConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        if (not isinstance(self.hidden_sizes, (tuple, list)) or not self.hidden_sizes
                or not all(isinstance(h, int) and h > 0 for h in self.hidden_sizes)):
            raise ConfigError(f"sac.hidden_sizes: {self.hidden_sizes!r} must be a non-empty sequence of positive ints")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "adam_eps", "init_temperature", "reward_scale"):
            _positive_float(f"sac.{name}", getattr(self, name))
        if not 0.0 <= self.gamma < 1.0:
            raise ConfigError(f"sac.gamma: {self.gamma} must lie in [0, 1)")
        for name in ("tau", "encoder_tau"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ConfigError(f"sac.{name}: {getattr(self, name)} must lie in (0, 1]")
        if not self.log_std_min < self.log_std_max:
            raise ConfigError(f"sac.log_std_min ({self.log_std_min}) must be below "
                              f"sac.log_std_max ({self.log_std_max})")
        if self.grad_clip is not None:
            _positive_float("sac.grad_clip", self.grad_clip)
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            raise ConfigError(f"sac.target_entropy: {self.target_entropy} must be finite or None")
        _one_of("sac.init", self.init, list(INITIALISATIONS))
        return self


LAMBDA_DATA = ("rollout", "batch")
ENTROPY_TERMS = ("both", "sp", "acp", "none")
HINGE_REFERENCES = ("a_hat", "uncorrected")


@dataclass
class TSACConfig:
    """Task-Specific Action Correction: the action correction policy, the sparse critic and the Lagrange multiplier.

    Where the paper is silent the default is our choice, and the docstring says so.
    """

    editing: str = "sp_dominated"
    """Editing function h (Eq. 10 and the ablation): 'sp_dominated' clip(2 a_hat + delta) (the paper's), 'acp_dominated'
    clip(a_hat + 2 delta), 'equal' clip(a_hat + delta), 'softclip' A tanh((2 a_hat + delta) / A)."""
    distance: str = "hinge"
    """Distance d(a, a_hat) in the ACP loss: 'hinge' max(0, Q(s, a_hat) - Q(s, a)) (Eq. 11) or 'l2' ||a - a_hat||^2."""
    budget: float = -0.5
    """Per-step virtual expected budget c of Eq. 5 (our choice; the paper gives none). With R_s in {0, 1} the constraint
    mean(R_s) + c >= 0 binds only for c < 0: -c is the target mean sparse reward per step, so it must lie in [-1, 0]."""
    lambda_init: float = 1.0
    """Initial Lagrange multiplier lambda (>= 0; our choice)."""
    lambda_lr: float = 1e-4
    """Step size of lambda <- max(0, lambda - lr (mean(R_s) + c)) (Eq. 8b, Eq. 12; our choice); 0 keeps lambda at
    lambda_init (with lambda_init = 0: no sparse critic in the ACP loss, a diagnostic)."""
    lambda_data: str = "rollout"
    """Data for Eq. 12: 'rollout' (the sparse rewards of the latest rollout step, as the text says) or 'batch' (the
    training mini-batch, as Algorithm 1 says)."""
    entropy_in_targets: str = "both"
    """Entropy terms in the dense critic's TD target of the composed policy: 'both' alpha_sp log pi_sp + alpha_acp
    log pi_acp (our choice, SAC's soft value), 'sp', 'acp' or 'none' (SEditor). The sparse critic never has one."""
    sp_target_entropy: float | None = None
    """Entropy target of the SP temperatures; None means -|A|."""
    acp_target_entropy: float | None = None
    """Entropy target of the ACP temperatures; None means -|A|."""
    acp_init_temperature: float | None = 0.05
    """Initial temperature alpha_acp of every task's ACP (our choice, from the tsac-diagnosis study: from the SP's 1.0
    the ACP stays near maximum entropy for about its first 10k steps; the paper tunes both temperatures towards their
    entropy targets (Section III-E) and gives no initial value). None means sac.init_temperature (the SP's)."""
    acp_temperature_fixed: bool = False
    """Keep alpha_acp at acp_init_temperature instead of tuning it towards acp_target_entropy."""
    hinge_reference: str = "a_hat"
    """What the hinge of Eq. 11 compares Q(s, a) with: 'a_hat' Q(s, a_hat) (the equation as printed) or 'uncorrected'
    Q(s, h(a_hat, 0)), the action the SP would execute without correction (clip(2 a_hat) under SP-dominated editing)."""
    eval_sp_alone: bool = True
    """Also evaluate the SP alone (delta = 0, executed action h(a_hat, 0)) on the same episodes: eval_success_sp."""

    def validate(self) -> TSACConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        _one_of("tsac.editing", self.editing, list(EDITING_FUNCTIONS))
        _one_of("tsac.distance", self.distance, list(DISTANCES))
        _one_of("tsac.lambda_data", self.lambda_data, list(LAMBDA_DATA))
        _one_of("tsac.entropy_in_targets", self.entropy_in_targets, list(ENTROPY_TERMS))
        _one_of("tsac.hinge_reference", self.hinge_reference, list(HINGE_REFERENCES))
        if self.acp_init_temperature is not None:
            _positive_float("tsac.acp_init_temperature", self.acp_init_temperature)
        for name in ("acp_temperature_fixed", "eval_sp_alone"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"tsac.{name}: {getattr(self, name)!r} must be true or false")
        if not isinstance(self.budget, (int, float)) or not -1.0 <= self.budget <= 0.0:
            raise ConfigError(f"tsac.budget: {self.budget!r} must lie in [-1, 0] (-c is the target mean sparse reward "
                              "per step, and sparse rewards lie in {0, 1})")
        lam = self.lambda_init
        if not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam < 0:
            raise ConfigError(f"tsac.lambda_init: {self.lambda_init!r} must be a finite number >= 0")
        lr = self.lambda_lr
        if not isinstance(lr, (int, float)) or isinstance(lr, bool) or not math.isfinite(lr) or lr < 0:
            raise ConfigError(f"tsac.lambda_lr: {lr!r} must be a number >= 0 (0 keeps lambda fixed)")
        for name in ("sp_target_entropy", "acp_target_entropy"):
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ConfigError(f"tsac.{name}: {value} must be finite or None")
        return self


@dataclass
class CAREConfig:
    """CARE's encoder (Sodhani et al., 2021), sized as its reference code mtrl ran it on Meta-World.

    mtrl counts layers differently in different places; every size here is a list of hidden widths, each followed by
    a ReLU, so that the depth reads directly off the config.
    """

    num_encoders: int = 4
    """k, the number of state encoders the attention mixes (mtrl's CARE runs: 4)."""
    encoder_hidden: tuple[int, ...] = (50,)
    """Hidden widths of each state encoder, state -> ... -> representation_dim (mtrl: one layer of 50)."""
    representation_dim: int = 50
    """Output width of each state encoder, so of the mixture (mtrl's encoder_feature_dim: 50)."""
    metadata_relu: bool = True
    """Pass the frozen metadata embedding through a ReLU before the context encoder, as mtrl does."""
    context_hidden: tuple[int, ...] = (100, 50, 50, 50)
    """Hidden widths of the context encoder, metadata -> ... -> context_dim (mtrl: a projection to 100 and 50, then
    its task-encoder trunk of two 50-wide hidden layers)."""
    context_dim: int = 50
    """Width of the task context z, fed to the attention and concatenated to the mixture (mtrl: 50)."""
    attention_hidden: tuple[int, ...] = (50, 50)
    """Hidden widths of the attention network, z -> ... -> k logits (mtrl: two layers of 50)."""
    attention_temperature: float = 1.0
    """Softmax temperature of the attention weights, softmax(logits / temperature) (mtrl: 1)."""

    def validate(self) -> CAREConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        for name in ("num_encoders", "representation_dim", "context_dim"):
            _positive_int(f"care.{name}", getattr(self, name))
        for name in ("encoder_hidden", "context_hidden", "attention_hidden"):
            _widths(f"care.{name}", getattr(self, name))
        _bool("care.metadata_relu", self.metadata_relu)
        _positive_float("care.attention_temperature", self.attention_temperature)
        return self


@dataclass
class SoftModConfig:
    """Soft Modularization (Yang et al., 2020): network sizes, the learned combination of the last layer's modules and
    the per-task loss reweighting of the authors' code."""

    modules: int = 4
    """Modules per layer (mtrl: 4; the authors' Meta-World configs use 2 or 4)."""
    layers: int = 2
    """Module layers, at least 2: routing runs between consecutive layers (mtrl: 2; the authors' configs: 2 or 4)."""
    width: int = 400
    """Width of the base layer and of every module (mtrl: 400)."""
    embed: int = 50
    """Width of the state and task embeddings and of the routing network's hidden layers (our choice; mtrl's routing
    is 400 wide, the authors' 256)."""
    learned_output_weights: bool = True
    """Combine the last layer's modules with per-sample softmax weights from one more routing step, as the authors'
    code does; False averages them (mtrl)."""
    temperature_reweight: bool = True
    """Weight each task's actor and critic loss terms by T softmax(-log alpha)_task, detached, so tasks with a low
    temperature count more: the authors' temp_reweight, on in every one of their Meta-World configs."""

    def validate(self) -> SoftModConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        for name in ("modules", "width", "embed"):
            _positive_int(f"softmod.{name}", getattr(self, name))
        _int("softmod.layers", self.layers)
        if self.layers < 2:
            raise ConfigError(f"softmod.layers: {self.layers} must be at least 2 (routing runs between two layers)")
        for name in ("learned_output_weights", "temperature_reweight"):
            _bool(f"softmod.{name}", getattr(self, name))
        return self


def _widths(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is a (possibly empty) sequence of positive ints."""
    if not isinstance(value, (tuple, list)) or not all(isinstance(w, int) and not isinstance(w, bool) and w > 0
                                                        for w in value):
        raise ConfigError(f"{name}: {value!r} must be a sequence of positive ints (hidden widths; may be empty)")


def _bool(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is True or False."""
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: {value!r} must be true or false")


TASK_ID_OPTIONAL = ("mtsac", "pcgrad")
"""The algorithms that can train without the one-hot task id in their input (``one_hot_input=False``)."""

GRADIENT_METHODS = ("loop", "batched")
"""How PCGrad computes per-task gradients (``tsac_lite.pcgrad.per_task_gradients``): the same numbers either way."""


@dataclass
class PCGradConfig:
    """PCGrad's options (Yu et al., 2020); its networks are MT-SAC's (``sac.*``)."""

    gradient_method: str = "loop"
    """Per-task gradients by one backward pass per task ('loop') or one vmapped pass ('batched'); the same update
    (tests/test_pcgrad.py), at speeds benchmarks/throughput.py prints."""

    def validate(self) -> PCGradConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        _one_of("pcgrad.gradient_method", self.gradient_method, list(GRADIENT_METHODS))
        return self


@dataclass
class TrainConfig:
    """One training run: benchmark, horizon, data collection, evaluation and checkpoints."""

    algo: str = "mtsac"
    """Algorithm: mtsac, care, softmod, pcgrad, tsac (TSAC on the MT-SAC trunk) or tsac-care (TSAC on CARE, the
    paper's); ``tsac_lite.registry`` describes each."""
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
    """'random' (Meta-World v3: a new goal, one of the task's 50, at every reset) or 'fixed' (one goal per task for the
    whole run, drawn from the seed, as mtrl; evaluation then uses the training goals)."""
    reward_normalization: str = "none"
    """'none', or 'running_std': dense rewards divided by a running standard deviation per task (mtrl's, rate 0.001)
    before they enter the replay buffer. Sparse rewards, returns in metrics.csv and evaluation are never normalised."""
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
        from tsac_lite import envs  # here, not at the top: reading a config must not load Meta-World

        _one_of("algo", self.algo, sorted(ALGORITHMS))
        try:
            envs.task_names(self.benchmark)
        except ValueError as err:
            raise ConfigError(f"benchmark: {err}") from None
        for name in ("steps", "batch_size_per_task", "buffer_capacity", "max_episode_steps", "eval_every",
                     "eval_episodes", "checkpoint_every"):
            _positive_int(name, getattr(self, name))
        _int("seed", self.seed)
        _int("torch_threads", self.torch_threads)
        if self.torch_threads < 0:
            raise ConfigError(f"torch_threads: {self.torch_threads} is negative; use 0 for torch's default or a count")
        _int("warmup_steps", self.warmup_steps)
        _int("warmup_updates", self.warmup_updates)
        if self.warmup_updates < 0:
            raise ConfigError(f"warmup_updates: {self.warmup_updates} is negative; use 0 for no burst of updates")
        _bool("one_hot_input", self.one_hot_input)
        if not self.one_hot_input and self.algo not in TASK_ID_OPTIONAL:
            raise ConfigError(f"one_hot_input: False is only for {list(TASK_ID_OPTIONAL)}; algo {self.algo!r} needs "
                              "the task id")
        if not 0 <= self.warmup_steps < self.steps:
            raise ConfigError(f"warmup_steps: {self.warmup_steps} must be >= 0 and shorter than the run "
                              f"(steps = {self.steps}), or no update would ever happen")
        if not (isinstance(self.utd_ratio, (int, float)) and math.isfinite(self.utd_ratio) and self.utd_ratio > 0):
            raise ConfigError(f"utd_ratio: {self.utd_ratio!r} must be a positive number")
        n_tasks = len(envs.task_names(self.benchmark))
        if self.buffer_capacity < n_tasks:
            raise ConfigError(f"buffer_capacity: {self.buffer_capacity} is below one transition per task "
                              f"({n_tasks} tasks)")
        batch = self.batch_size_per_task * n_tasks
        if batch > self.buffer_capacity:
            raise ConfigError(f"batch_size_per_task: a batch of {self.batch_size_per_task} x {n_tasks} tasks = {batch} "
                              f"is larger than the buffer (buffer_capacity = {self.buffer_capacity})")
        _one_of("sampling", self.sampling, list(SAMPLING_MODES))
        if self.max_episode_steps > envs.MAX_EPISODE_STEPS:
            raise ConfigError(f"max_episode_steps: {self.max_episode_steps} exceeds Meta-World's limit of "
                              f"{envs.MAX_EPISODE_STEPS}")
        _one_of("reward_version", self.reward_version, list(envs.REWARD_VERSIONS))
        _one_of("success", self.success, list(envs.SUCCESS_CRITERIA))
        if self.success == "standard" and self.reward_version != "v2" and self.vector_strategy != "sync":
            raise ConfigError(f"success: 'standard' with reward_version {self.reward_version!r} needs vector_strategy "
                              "'sync' (the success test is replaced inside each task's env)")
        _one_of("goals", self.goals, list(envs.GOALS))
        _one_of("reward_normalization", self.reward_normalization, list(envs.REWARD_NORMALIZATIONS))
        _one_of("vector_strategy", self.vector_strategy, list(envs.VECTOR_STRATEGIES))
        if self.checkpoint_every % self.max_episode_steps:
            raise ConfigError(f"checkpoint_every: {self.checkpoint_every} is not a multiple of max_episode_steps "
                              f"({self.max_episode_steps}); checkpoints are taken at episode boundaries")
        check_device(self.device)
        _one_of("precision", self.precision, list(PRECISIONS))
        self.sac.validate()
        self.tsac.validate()
        self.care.validate()
        self.softmod.validate()
        self.pcgrad.validate()
        return self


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


def _one_of(name: str, value: Any, valid: list[str]) -> None:
    if value not in valid:
        raise ConfigError(f"{name}: {value!r} is not one of {valid}")


def _int(name: str, value: Any) -> None:
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{name}: {value!r} must be an int")


def _positive_int(name: str, value: Any) -> None:
    _int(name, value)
    if value <= 0:
        raise ConfigError(f"{name}: {value} must be positive")


def _positive_float(name: str, value: Any) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name}: {value!r} must be a positive number")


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
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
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


@cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass, read from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def checkpoint_interval(eval_every: int, max_episode_steps: int) -> int:
    """A ``checkpoint_every`` to go with ``eval_every``: the largest multiple of the episode length not above it (at
    least one episode). Checkpoints are written at episode boundaries only, where a resume is exact."""
    return max_episode_steps * max(1, eval_every // max_episode_steps)


def resume_differences(saved: Any, cfg: Any) -> list[str]:
    """What stops ``cfg`` from continuing a run made with ``saved``: every difference but ``steps``, ``success`` under
    v2 rewards (where both success tests are the same) and, for the same algorithm, those in config sections it does
    not read (an MT-SAC run ignores ``tsac``)."""
    unread: tuple[str, ...] = ()
    if isinstance(cfg, TrainConfig) and saved.algo == cfg.algo and cfg.algo in ALGORITHMS:
        read = ALGORITHMS[cfg.algo].sections_read
        unread = tuple(f"{f.name}." for f in dataclasses.fields(cfg)
                       if dataclasses.is_dataclass(getattr(cfg, f.name)) and f.name not in read)
    if saved.reward_version == cfg.reward_version == "v2":  # both success tests are v2's own: the same
        unread += ("success:",)
    return [d for d in differences(saved, cfg) if not d.startswith(("steps:", *unread))]


def differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Field paths where two configs of the same class differ, as 'name: a -> b'."""
    out = []
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(va):
            out += differences(va, vb, prefix + f.name + ".")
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
