"""What the training loop may ask of an algorithm: the :class:`Agent` contract, and the :class:`Batch` it learns from.

The loop (``tsac_lite.run.training``) names no algorithm. It calls, on any agent:

* ``act(obs, deterministic)`` to collect data and to evaluate; ``evaluation_policies()`` for further deterministic
  policies to evaluate on the same episodes (TSAC: its shared policy alone);
* ``observe(sparse_reward)`` after each rollout step the policy took;
* ``update(batch)`` for one gradient step, returning its metrics (``metric_names`` are the keys, read off the
  agent's ``Metrics`` class; ``watched_metrics`` those a divergence check reads);
* ``temperatures()`` for the per-task temperatures that metrics.csv records;
* ``full_state()`` / ``load_full_state(state)`` for a checkpoint, ``state_dict()`` for the divergence check of every
  parameter.

An algorithm subclasses :class:`Agent`, sets ``critic`` and ``critic_target`` (the ensemble its critic loss trains and
that ensemble's Polyak copy), registers its optimisers with :meth:`Agent.add_optimizer`, and implements ``policy``,
``update`` and ``temperatures``.
"""

from __future__ import annotations

import copy
import keyword
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from typing import ClassVar, NamedTuple

import numpy as np
import torch
from torch import nn

from tsac_lite.algos import precision as precision_lib
from tsac_lite.algos.networks import IdentityEncoder, soft_update, xavier_initialise
from tsac_lite.algos.settings import SACConfig


@dataclass
class Batch:
    """A mini-batch of transitions as tensors; every field has the batch size B as its first dimension."""

    obs: torch.Tensor
    """(B, obs_dim) observations, the one-hot task id last."""
    action: torch.Tensor
    """(B, act_dim) executed actions (TSAC: the edited action a = h(a_hat, delta))."""
    reward: torch.Tensor
    """(B,) guiding dense rewards R_i."""
    sparse_reward: torch.Tensor
    """(B,) goal-oriented sparse rewards R_i^s in {0, 1}."""
    next_obs: torch.Tensor
    """(B, obs_dim) next observations."""
    terminal: torch.Tensor
    """(B,) 1.0 where the next state is terminal (no bootstrap), else 0.0."""
    task: torch.Tensor
    """(B,) int64 task ids."""

    def to(self, device: torch.device | str) -> Batch:
        return Batch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})

    def __len__(self) -> int:
        return int(self.task.shape[0])


Policy = Callable[[np.ndarray], np.ndarray]
"""A deterministic policy on a (N, obs_dim) array of observations (the loop evaluates it as it evaluates ``act``)."""


class Agent(nn.Module):
    """The base of every algorithm (see the module docstring for what the loop calls)."""

    Metrics: ClassVar[type[tuple]] = NamedTuple("Metrics", [])
    """The NamedTuple ``update`` builds its metrics with: its fields are the metrics' names, in metrics.csv's order."""
    watched: ClassVar[tuple[str, ...]] = ()
    """The metrics that must stay finite (losses and Q): a NaN or inf in any of them stops the run as diverged.
    Diagnostics not listed may be NaN by design."""

    acting_modules: ClassVar[tuple[str, ...]] = ("encoder", "actor")
    """The modules ``act`` reads: what a published policy holds (``tsac_lite.run.policy``)."""

    critic: nn.Module
    """The critic ensemble the critic loss trains; set by the subclass."""
    critic_target: nn.Module
    """Its Polyak-averaged copy for the TD targets; set by the subclass."""

    def __init__(self, cfg: SACConfig, device: torch.device | str, obs_dim: int, encoder: nn.Module | None = None,
                 precision: str = "fp32"):
        super().__init__()
        self.cfg, self.device = cfg, torch.device(device)
        self.precision = precision
        """'fp32', or 'bf16': the updates' matmuls in bfloat16 with fp32 weights (``tsac_lite.algos.precision``)."""
        self.optimizers: dict[str, torch.optim.Optimizer] = {}
        self._grad_clips: dict[str, float | None] = {}
        self.encoder = IdentityEncoder(obs_dim) if encoder is None else encoder
        """State/task encoder: its features feed actor(s) and critics. It is trained by the critic loss only; the
        policies read its output detached (as mtrl's CARE and SAC-AE do). The identity for plain MT-SAC/TSAC."""
        self.encoder_target = copy.deepcopy(self.encoder).requires_grad_(False)

    metric_names: ClassVar[tuple[str, ...]] = ()
    """The keys of ``update``'s metrics, in order: ``Metrics``'s fields, where a field named after a Python keyword
    drops the trailing underscore it carries (``lambda_`` is the column ``lambda``)."""

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.metric_names = tuple(_column(name) for name in cls.Metrics._fields)
        unknown = sorted(set(cls.watched) - set(cls.metric_names))
        if unknown:
            raise TypeError(f"{cls.__name__}.watched names {unknown}, which are not fields of its Metrics")

    # -- what subclasses implement ----------------------------------------------------------------------------------

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        """The executed action for a batch of observations."""
        raise NotImplementedError

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on ``batch``; its metrics as ``self.report(self.Metrics(...))`` (0-d tensors)."""
        raise NotImplementedError

    def report(self, metrics: tuple) -> dict[str, torch.Tensor]:
        """An update's ``Metrics`` as the dict ``update`` returns, keyed by :attr:`metric_names`."""
        return dict(zip(self.metric_names, metrics))

    def temperatures(self) -> dict[str, np.ndarray]:
        """Each set of per-task temperatures by name (metrics.csv gets a column per task and set)."""
        raise NotImplementedError

    # -- what the loop calls ----------------------------------------------------------------------------------------

    @torch.inference_mode()
    def act(self, obs: np.ndarray, deterministic: bool = False) -> np.ndarray:
        """Actions for a (N, obs_dim) array of observations: sampled, or the deterministic evaluation action.

        On the CPU this runs on one thread: a few rows per call gain nothing from more, and on a loaded machine
        torch's waiting worker threads slow such small calls down (``benchmarks/throughput.py``).
        """
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        threads = torch.get_num_threads()
        if self.device.type == "cpu" and threads > 1:
            torch.set_num_threads(1)
        try:
            return self.policy(x, deterministic).cpu().numpy()
        finally:
            if torch.get_num_threads() != threads:
                torch.set_num_threads(threads)

    def evaluation_policies(self) -> dict[str, Policy]:
        """Further deterministic policies to evaluate on the same episodes as ``act``, by name: each gets the columns
        ``eval_success_<name>`` and ``eval_success_<name>/<task>``. None by default."""
        return {}

    def observe(self, sparse_reward: np.ndarray) -> None:
        """Called with the sparse rewards of each rollout step taken by the policy; MT-SAC does not use them."""

    def full_state(self) -> dict:
        """Networks, temperatures, multipliers and optimiser states, for a checkpoint."""
        return {"modules": self.state_dict(), "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()}}

    def load_full_state(self, state: dict) -> None:
        """Restore a checkpoint's state. The optimisers keep this agent's learning rates and epsilon (its config's):
        the same values on an ordinary resume, changed ones when a diverged run resumes with new settings."""
        self.load_state_dict(state["modules"])
        for k, o in self.optimizers.items():
            configured = [{"lr": g["lr"], "eps": g["eps"]} for g in o.param_groups]
            # Optimisers adopt the given tensors (Adam's step counters included): copy, so that two agents never
            # share state.
            o.load_state_dict(copy.deepcopy(state["optimizers"][k]))
            for group, values in zip(o.param_groups, configured):
                group.update(values)

    # -- shared machinery -------------------------------------------------------------------------------------------

    def add_optimizer(self, name: str, params: Iterable[torch.Tensor], lr: float, *, clipped: bool = True) -> None:
        """Register Adam on ``params`` as ``self.optimizers[name]``. A ``clipped`` optimiser's steps clip the global
        gradient norm at ``sac.grad_clip`` (networks); temperatures register with ``clipped=False``.

        Adam runs torch's fused kernel: one pass over all parameters of a group, where the per-tensor loop makes one
        per tensor (the two are timed in ``docs/benchmarks.md``)."""
        self.optimizers[name] = torch.optim.Adam(params, lr=lr, eps=self.cfg.adam_eps,
                                                 fused=self.device.type in ("cpu", "cuda"))
        self._grad_clips[name] = self.cfg.grad_clip if clipped else None

    def grad_clip_of(self, optimizer: str) -> float | None:
        """The gradient-norm clip of an optimiser's steps (None: no clipping)."""
        return self._grad_clips[optimizer]

    def encode(self, b: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Features of s (with gradient, for the critic loss), of s' (for the policy's next action) and of s' under
        the target encoder (for the target critic)."""
        f = self.encoder(b.obs)
        with torch.no_grad():
            return f, self.encoder(b.next_obs), self.encoder_target(b.next_obs)

    def critic_parameters(self) -> list[torch.Tensor]:
        """What the critic loss trains: the critic ensemble and the encoder."""
        return list(self.critic.parameters()) + list(self.encoder.parameters())

    def initialise(self, scheme: str) -> None:
        """Re-initialise every network's linear layers by ``scheme`` (``sac.init``) and copy the result into the
        target critic and encoder, which start equal to their sources. 'torch' leaves the agent as its constructor
        made it (PyTorch's default draws) and draws no random numbers."""
        if scheme == "torch":
            return
        targets = (self.critic_target, self.encoder_target)
        for child in self.children():
            if all(child is not t for t in targets):
                xavier_initialise(child)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.encoder_target.load_state_dict(self.encoder.state_dict())

    def update_targets(self) -> None:
        soft_update(self.critic_target, self.critic, self.cfg.tau)
        if any(True for _ in self.encoder.parameters()):
            soft_update(self.encoder_target, self.encoder, self.cfg.encoder_tau)

    def autocast(self):
        """The context of one loss's forward pass at the agent's precision (close it before taking gradients)."""
        return precision_lib.autocast(self.device, self.precision)


def _column(field: str) -> str:
    """A ``Metrics`` field's name in metrics.csv: ``lambda_`` -> ``lambda``."""
    return field[:-1] if field.endswith("_") and keyword.iskeyword(field[:-1]) else field
