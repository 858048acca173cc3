"""Soft Actor-Critic with one temperature per task (MT-SAC, the paper's baseline and TSAC's base learner).

The losses are plain functions of tensors so that tests can check them against hand computations; ``MTSAC.update``
is one call over a :class:`~tsac_lite.algos.contract.Batch`. Equation numbers are the paper's (Feng et al. 2024,
arXiv:2404.05950): Eq. (1) is the maximum-entropy objective, Eq. (7) the TD backup of the critic.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from tsac_lite.algos.contract import Agent, Batch
from tsac_lite.algos.networks import Critic, SquashedGaussianActor
from tsac_lite.algos.settings import SACConfig


def td_target(reward: torch.Tensor, terminal: torch.Tensor, next_value: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. (7), the TD backup: y = r + gamma (1 - terminal) V(s'). A time-limit truncation has terminal = 0."""
    return reward + gamma * (1.0 - terminal) * next_value


def soft_td_target(reward: torch.Tensor, terminal: torch.Tensor, next_q: torch.Tensor, next_log_prob: torch.Tensor,
                   alpha: torch.Tensor, gamma: float) -> torch.Tensor:
    """Eq. (7) with SAC's soft value: y = r + gamma (1 - terminal) (Q'(s', a') - alpha log pi(a' | s')).

    ``next_q`` is the target critic at a' ~ pi(. | s') (the min over the twins), ``alpha`` the temperature of each
    transition's task. A time-limit truncation has terminal = 0 and is bootstrapped.
    """
    return td_target(reward, terminal, next_q - alpha * next_log_prob, gamma)


def _reduce(values: torch.Tensor, per_sample: bool) -> torch.Tensor:
    return values if per_sample else values.mean()


def critic_loss(q: torch.Tensor, target: torch.Tensor, per_sample: bool = False) -> torch.Tensor:
    """Squared TD error summed over ensemble members, averaged over the batch: sum_k mean_b (Q_k - y)^2.

    ``q`` has shape (members, B) and ``target`` (B,) or (members, B); the target carries no gradient.
    ``per_sample=True`` returns the (B,) terms sum_k (Q_k - y)^2 instead of their mean (for per-task losses).
    """
    return _reduce((q - target.detach()).pow(2).sum(0), per_sample)


def actor_loss(q: torch.Tensor, log_prob: torch.Tensor, alpha: torch.Tensor, per_sample: bool = False) -> torch.Tensor:
    """Eq. (1) as SAC's policy loss: mean(alpha log pi(a | s) - Q(s, a)), a reparameterised, alpha held fixed."""
    return _reduce(alpha.detach() * log_prob - q, per_sample)


def temperature_loss(log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float,
                     per_sample: bool = False) -> torch.Tensor:
    """SAC's automatic temperature: mean(alpha (-log pi - H_target)), the log-density held fixed.

    ``log_alpha`` holds each transition's task temperature (indexed by task), so every task gets its own alpha.
    Its gradient lowers alpha when the policy's entropy exceeds the target and raises it when below.
    """
    return _reduce(log_alpha.exp() * (-log_prob.detach() - target_entropy), per_sample)


def step_optimizer(optimizer: torch.optim.Optimizer, params: list[torch.Tensor], grads: Iterable[torch.Tensor],
                   grad_clip: float | None = None) -> None:
    """Set ``params``' gradients to ``grads``, clip their global norm if asked, and take one optimiser step."""
    for p, g in zip(params, grads):
        p.grad = g
    if grad_clip is not None:
        torch.nn.utils.clip_grad_norm_(params, grad_clip)
    optimizer.step()


def apply_gradients(optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: list[torch.Tensor],
                    grad_clip: float | None = None) -> None:
    """One optimiser step on ``loss`` w.r.t. ``params`` only.

    ``torch.autograd.grad`` computes gradients for these parameters alone: a loss never writes ``.grad`` of another
    module (so an actor loss that passes through a critic leaves the critic untouched) and no work is spent on
    gradients that nobody applies.
    """
    step_optimizer(optimizer, params, torch.autograd.grad(loss, params), grad_clip)


def target_entropy(cfg: SACConfig, act_dim: int) -> float:
    """The temperatures' entropy target: ``sac.target_entropy``, or -|A| (SAC's heuristic) when it is None."""
    return float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)


def make_temperatures(num_tasks: int, init_temperature: float) -> nn.Parameter:
    """One log-temperature per task ("disentangled alphas"), all starting at ``init_temperature``."""
    return nn.Parameter(torch.full((num_tasks,), math.log(init_temperature)))


class MTSAC(Agent):
    """Multi-task SAC: one actor and twin critics shared by all tasks (they read the one-hot id in the state) and a
    temperature per task (the "disentangled alphas" of the paper's baselines)."""

    class Metrics(NamedTuple):
        critic_loss: torch.Tensor
        actor_loss: torch.Tensor
        temperature_loss: torch.Tensor
        q: torch.Tensor
        """Mean Q of the twin critics on the batch."""
        entropy: torch.Tensor
        """-log pi of the batch's new actions, averaged."""
        alpha: torch.Tensor
        """Mean temperature over the batch's transitions."""

    watched = ("critic_loss", "actor_loss", "temperature_loss", "q")

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, cfg: SACConfig,
                 device: torch.device | str = "cpu", encoder: nn.Module | None = None, precision: str = "fp32"):
        super().__init__(cfg, device, obs_dim, encoder, precision)
        self.num_tasks, self.act_dim = num_tasks, act_dim
        self.target_entropy = target_entropy(cfg, act_dim)
        feat = self.encoder.out_dim
        self.actor = self.make_actor(feat, act_dim)
        self.critic = self.make_critic(feat, act_dim)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = make_temperatures(num_tasks, cfg.init_temperature)
        self.to(self.device)
        self.add_optimizer("actor", self.actor.parameters(), cfg.actor_lr)
        self.add_optimizer("critic", self.critic_parameters(), cfg.critic_lr)
        self.add_optimizer("alpha", [self.log_alpha], cfg.alpha_lr, clipped=False)

    def make_actor(self, in_dim: int, act_dim: int) -> SquashedGaussianActor:
        cfg = self.cfg
        return SquashedGaussianActor(in_dim, act_dim, cfg.hidden_sizes, cfg.log_std_min, cfg.log_std_max)

    def make_critic(self, in_dim: int, act_dim: int) -> nn.Module:
        return Critic(in_dim, act_dim, self.cfg.hidden_sizes, members=2)

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        f = self.encoder(obs)
        return self.actor.deterministic(f) if deterministic else self.actor.sample(f)[0]

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One gradient step on critic, actor and temperatures, then the target critic; returns 0-d metrics."""
        cfg, b = self.cfg, batch.to(self.device)
        alpha = self.log_alpha.detach().exp()[b.task]
        with self.autocast():
            f, f_next, f_next_target = self.encode(b)
            with torch.no_grad():
                next_action, next_log_prob = self.actor.sample(f_next)
                next_q = self.critic_target(f_next_target, next_action).min(0).values
                target = soft_td_target(b.reward * cfg.reward_scale, b.terminal, next_q, next_log_prob, alpha,
                                        cfg.gamma)
            q = self.critic(f, b.action)
            per_sample_q = critic_loss(q, target, per_sample=True)
        loss_q = self.apply_loss("critic", per_sample_q, b.task, self.critic_parameters())

        with self.autocast():
            f = f.detach()  # the actor loss trains neither the critic nor the encoder
            action, log_prob = self.actor.sample(f)
            q_pi = self.critic(f, action).min(0).values
            per_sample_pi = actor_loss(q_pi, log_prob, alpha, per_sample=True)
        loss_pi = self.apply_loss("actor", per_sample_pi, b.task, list(self.actor.parameters()))

        loss_alpha = self.apply_loss("alpha", temperature_loss(self.log_alpha[b.task], log_prob, self.target_entropy,
                                                               per_sample=True), b.task, [self.log_alpha])

        self.update_targets()
        return self.report(self.Metrics(critic_loss=loss_q, actor_loss=loss_pi, temperature_loss=loss_alpha,
                                        q=q.detach().mean(), entropy=-log_prob.detach().mean(), alpha=alpha.mean()))

    def apply_loss(self, name: str, per_sample: torch.Tensor, task: torch.Tensor,
                   params: list[torch.Tensor]) -> torch.Tensor:
        """One step of optimiser ``name`` on the batch mean of ``per_sample``; returns that mean (detached).

        PCGrad overrides this to combine per-task gradients instead."""
        loss = per_sample.mean()
        apply_gradients(self.optimizers[name], loss, params, self.grad_clip_of(name))
        return loss.detach()

    def temperatures(self) -> dict[str, np.ndarray]:
        return {"alpha": self.log_alpha.detach().exp().cpu().numpy()}
