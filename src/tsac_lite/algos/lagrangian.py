"""The Lagrange multiplier lambda that weighs the sparse critic in the ACP loss (Eq. 6, 8b and 12 of the paper).

The constraint (Eq. 4, per step Eq. 5) asks E[sum_t gamma^t (R_s + c)] >= 0: the mean sparse reward per step should
reach -c. Hence the budget c is negative (sparse rewards lie in {0, 1}), and -c is the target mean sparse reward
per step: c = -0.5 asks the composed policy to sit in the goal region half of the time.

Eq. 8b minimises lambda * Lambda over lambda >= 0, with Lambda estimated on a batch of N transitions (Eq. 12):
Lambda ~ (1/N) sum_n R_s(s_n, a_n) + c. Its gradient in lambda is Lambda, so projected gradient descent gives
lambda <- max(0, lambda - lr * Lambda): lambda grows while the budget is missed (Lambda < 0) and shrinks, down to 0,
while it is met.
"""

from __future__ import annotations

import torch
from torch import nn


def lagrange_gradient(sparse_reward: torch.Tensor, budget: float) -> torch.Tensor:
    """Eq. (12): Lambda = mean(R_s) + c over a batch of sparse rewards."""
    return sparse_reward.float().mean() + budget


class LagrangeMultiplier(nn.Module):
    """lambda >= 0 with its projected gradient step; its value is a buffer, so it is saved with the agent. ``init``,
    ``lr`` and ``budget`` are ``TSACConfig``'s ``lambda_init``, ``lambda_lr`` and ``budget``, which it validates."""

    def __init__(self, init: float, lr: float, budget: float):
        super().__init__()
        self.lr, self.budget = lr, budget
        self.register_buffer("value", torch.tensor(float(init)))

    def step(self, sparse_reward: torch.Tensor) -> torch.Tensor:
        """lambda <- max(0, lambda - lr * Lambda); returns Lambda (Eq. 12) for logging."""
        grad = lagrange_gradient(sparse_reward, self.budget)
        self.value.copy_(torch.clamp(self.value - self.lr * grad, min=0.0))
        return grad

    def forward(self) -> torch.Tensor:
        return self.value
