"""The algorithms' own settings: one typed dataclass per algorithm section of a run's config, one docstring per field.

Defaults follow mtrl (the reference code of CARE, MT-SAC, Soft Modularization and PCGrad, on which TSAC builds)
unless a field's docstring says otherwise. Each section's ``validate`` raises a :class:`ConfigError` that names the
bad value and the valid ones; nothing is silently corrected. The run's own settings (benchmark, horizon, data) are
``tsac_lite.run.config.TrainConfig``, which holds one of each of these.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from tsac_lite.algos.editing import DISTANCES, EDITING_FUNCTIONS
from tsac_lite.algos.networks import INITIALISATIONS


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
        check_one_of("sac.init", self.init, list(INITIALISATIONS))
        return self


LAMBDA_DATA = ("rollout", "batch")
ENTROPY_TERMS = {"both": (True, True), "sp": (True, False), "acp": (False, True), "none": (False, False)}
"""``tsac.entropy_in_targets``: whether the dense TD target subtracts the SP's and the ACP's entropy terms."""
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
    """Initial temperature alpha_acp of every task's ACP (our choice, ``docs/decisions.md``: the paper tunes both
    temperatures towards their entropy targets and gives no initial value). None means sac.init_temperature."""
    acp_temperature_fixed: bool = False
    """Keep alpha_acp at acp_init_temperature instead of tuning it towards acp_target_entropy."""
    hinge_reference: str = "a_hat"
    """What the hinge of Eq. 11 compares Q(s, a) with: 'a_hat' Q(s, a_hat) (the equation as printed) or 'uncorrected'
    Q(s, h(a_hat, 0)), the action the SP would execute without correction (clip(2 a_hat) under SP-dominated editing)."""
    eval_sp_alone: bool = True
    """Also evaluate the SP alone (delta = 0, executed action h(a_hat, 0)) on the same episodes: eval_success_sp."""

    def validate(self) -> TSACConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        check_one_of("tsac.editing", self.editing, list(EDITING_FUNCTIONS))
        check_one_of("tsac.distance", self.distance, list(DISTANCES))
        check_one_of("tsac.lambda_data", self.lambda_data, list(LAMBDA_DATA))
        check_one_of("tsac.entropy_in_targets", self.entropy_in_targets, list(ENTROPY_TERMS))
        check_one_of("tsac.hinge_reference", self.hinge_reference, list(HINGE_REFERENCES))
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
            check_positive_int(f"care.{name}", getattr(self, name))
        for name in ("encoder_hidden", "context_hidden", "attention_hidden"):
            _widths(f"care.{name}", getattr(self, name))
        check_bool("care.metadata_relu", self.metadata_relu)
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
            check_positive_int(f"softmod.{name}", getattr(self, name))
        check_int("softmod.layers", self.layers)
        if self.layers < 2:
            raise ConfigError(f"softmod.layers: {self.layers} must be at least 2 (routing runs between two layers)")
        for name in ("learned_output_weights", "temperature_reweight"):
            check_bool(f"softmod.{name}", getattr(self, name))
        return self


def _widths(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is a (possibly empty) sequence of positive ints."""
    if not isinstance(value, (tuple, list)) or not all(isinstance(w, int) and not isinstance(w, bool) and w > 0
                                                        for w in value):
        raise ConfigError(f"{name}: {value!r} must be a sequence of positive ints (hidden widths; may be empty)")


def check_bool(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is True or False."""
    if not isinstance(value, bool):
        raise ConfigError(f"{name}: {value!r} must be true or false")



GRADIENT_METHODS = ("one-pass", "loop", "batched")
"""How PCGrad computes per-task gradients (``tsac_lite.algos.pcgrad``'s docstring): the same numbers each way, up to
rounding."""


@dataclass
class PCGradConfig:
    """PCGrad's options (Yu et al., 2020); its networks are MT-SAC's (``sac.*``)."""

    gradient_method: str = "one-pass"
    """Per-task gradients from one backward pass, summed by task in each linear layer ('one-pass'), one backward pass
    per task ('loop') or one vmapped pass ('batched'); the same update up to rounding (tests/test_pcgrad.py), at
    speeds benchmarks/throughput.py prints."""

    def validate(self) -> PCGradConfig:
        """Raise :class:`ConfigError` on the first invalid field; return self."""
        check_one_of("pcgrad.gradient_method", self.gradient_method, list(GRADIENT_METHODS))
        return self



def check_one_of(name: str, value: Any, valid: list[str]) -> None:
    """A ConfigError unless ``value`` is one of ``valid``."""
    if value not in valid:
        raise ConfigError(f"{name}: {value!r} is not one of {valid}")


def check_int(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is an int (a bool is not one)."""
    if not isinstance(value, int) or isinstance(value, bool):
        raise ConfigError(f"{name}: {value!r} must be an int")


def check_positive_int(name: str, value: Any) -> None:
    """A ConfigError unless ``value`` is an int above 0."""
    check_int(name, value)
    if value <= 0:
        raise ConfigError(f"{name}: {value} must be positive")


def _positive_float(name: str, value: Any) -> None:
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name}: {value!r} must be a positive number")


