"""PCGrad (Yu et al., 2020): gradient surgery between tasks, on MT-SAC's actor, critic and temperature losses.

Each task's gradient g_i is projected onto the normal plane of every other task's gradient g_j it conflicts with
(g_i . g_j < 0), visiting the other tasks in random order: g_i <- g_i - (g_i . g_j) / |g_j|^2 g_j, always against the
original g_j. The update uses the mean of the projected gradients over tasks.

Per-task gradients come from one backward pass per task (the default) or one batched vector-Jacobian product
(``torch.autograd.grad`` with ``is_grads_batched=True``, which vmaps the backward pass over the tasks' one-hot
rows), as ``pcgrad.gradient_method`` says; ``benchmarks/throughput.py`` times both.
"""

from __future__ import annotations

import torch

from tsac_lite.algos.sac import MTSAC, step_optimizer
from tsac_lite.algos.settings import GRADIENT_METHODS, PCGradConfig


def per_task_mean(values: torch.Tensor, task: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """Mean of ``values`` over each task's rows, shape (num_tasks,); a task absent from the batch gets 0."""
    sums = torch.zeros(num_tasks, dtype=values.dtype, device=values.device).index_add(0, task, values)
    counts = torch.bincount(task, minlength=num_tasks).clamp(min=1)
    return sums / counts


def per_task_gradients(task_losses: torch.Tensor, params: list[torch.Tensor], method: str = "batched") -> torch.Tensor:
    """The (T, P) matrix of flattened gradients of each task's loss w.r.t. ``params``."""
    n = task_losses.shape[0]
    if method == "batched":
        eye = torch.eye(n, dtype=task_losses.dtype, device=task_losses.device)
        grads = torch.autograd.grad(task_losses, params, grad_outputs=eye, is_grads_batched=True,
                                    allow_unused=True)
        rows = [g.reshape(n, -1) if g is not None else torch.zeros(n, p.numel(), device=p.device)
                for g, p in zip(grads, params)]
        return torch.cat(rows, dim=1)
    if method == "loop":
        out = []
        for i in range(n):
            grads = torch.autograd.grad(task_losses[i], params, retain_graph=i < n - 1, allow_unused=True)
            out.append(torch.cat([(g if g is not None else torch.zeros_like(p)).reshape(-1)
                                  for g, p in zip(grads, params)]))
        return torch.stack(out)
    raise ValueError(f"method={method!r} is not one of {sorted(GRADIENT_METHODS)}")


def project_conflicting(grads: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """PCGrad on a (T, P) matrix of task gradients: the mean over tasks of the projected gradients, shape (P,)."""
    n = grads.shape[0]
    projected = grads.clone()
    squared_norms = (grads * grads).sum(1)
    for i in range(n):
        others = [j for j in torch.randperm(n, generator=generator).tolist() if j != i]
        for j in others:
            dot = projected[i] @ grads[j]
            if dot < 0 and squared_norms[j] > 0:
                projected[i] -= dot / squared_norms[j] * grads[j]
    return projected.mean(0)


class PCGradMTSAC(MTSAC):
    """MT-SAC whose three losses each step with the PCGrad combination of the per-task gradients."""

    def __init__(self, *args, pcgrad: PCGradConfig | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.pcgrad = PCGradConfig() if pcgrad is None else pcgrad
        """How per-task gradients are computed (``pcgrad.gradient_method``)."""

    def apply_loss(self, name: str, per_sample: torch.Tensor, task: torch.Tensor,
                   params: list[torch.Tensor]) -> torch.Tensor:
        task_losses = per_task_mean(per_sample, task, self.num_tasks)
        grads = per_task_gradients(task_losses, params, self.pcgrad.gradient_method)
        pieces = project_conflicting(grads).split([p.numel() for p in params])
        step_optimizer(self.optimizers[name], params, [g.view_as(p) for g, p in zip(pieces, params)],
                       self.grad_clip_of(name))
        return per_sample.mean().detach()
