"""PCGrad (Yu et al., 2020): gradient surgery between tasks, on MT-SAC's actor, critic and temperature losses.

Each task's gradient g_i is projected onto the normal plane of every other task's gradient g_j it conflicts with
(g_i . g_j < 0), visiting the other tasks in random order: g_i <- g_i - (g_i . g_j) / |g_j|^2 g_j, always against the
original g_j. The update uses the mean of the projected gradients over tasks.

Per-task gradients come from one of three computations of the same numbers, as ``pcgrad.gradient_method`` says:

- ``one-pass`` (the default): one ordinary backward pass to the outputs of the linear layers, whose rows belong to
  one task each; a layer's gradient for task t is then the product of its input and output-gradient rows of task t,
  so the T gradients cost about what one gradient costs. This holds because MT-SAC's networks treat each row of the
  batch on its own (no layer mixes rows) and a task's loss is the mean over its own rows. Parameters outside
  ``nn.Linear`` and :class:`~tsac_lite.algos.networks.EnsembleLinear` layers (the temperatures) take the loop.
- ``loop``: one backward pass per task through the whole batch's graph, T times the work.
- ``batched``: one vector-Jacobian product vmapped over the tasks' one-hot rows (``torch.autograd.grad`` with
  ``is_grads_batched=True``), T times the work in one call.

``benchmarks/throughput.py`` times them.
"""

from __future__ import annotations

import torch
from torch import nn

from tsac_lite.algos.networks import EnsembleLinear
from tsac_lite.algos.sac import MTSAC, step_optimizer
from tsac_lite.algos.settings import GRADIENT_METHODS, PCGradConfig


def per_task_mean(values: torch.Tensor, task: torch.Tensor, num_tasks: int) -> torch.Tensor:
    """Mean of ``values`` over each task's rows, shape (num_tasks,); a task absent from the batch gets 0."""
    sums = torch.zeros(num_tasks, dtype=values.dtype, device=values.device).index_add(0, task, values)
    counts = torch.bincount(task, minlength=num_tasks).clamp(min=1)
    return sums / counts


def per_task_gradients(task_losses: torch.Tensor, params: list[torch.Tensor], method: str = "batched") -> torch.Tensor:
    """The (T, P) matrix of flattened gradients of each task's loss w.r.t. ``params``, by ``loop`` or ``batched``."""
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
    raise ValueError(f"method={method!r} is not one of {sorted(set(GRADIENT_METHODS) - {'one-pass'})}")


class LayerCalls:
    """The calls of a network's linear layers that build a graph, recorded while :attr:`recording` is on: for each,
    the layer, its input and its output. What the ``one-pass`` per-task gradients read."""

    def __init__(self, *networks: nn.Module):
        self.recording = False
        self.calls: list[tuple[nn.Module, torch.Tensor, torch.Tensor]] = []
        self.layers = [layer for net in networks for layer in net.modules()
                       if isinstance(layer, (nn.Linear, EnsembleLinear))]
        """The watched layers. A deep copy of the agent copies them together with this object, so the copy's
        :meth:`owners` names the copy's own parameters."""
        for layer in self.layers:
            layer.register_forward_hook(self._record, with_kwargs=True)

    def owners(self) -> dict[int, nn.Module]:
        """id of each parameter of a watched layer -> that layer."""
        return {id(p): layer for layer in self.layers for p in layer.parameters(recurse=False)}

    def _record(self, layer: nn.Module, args: tuple, kwargs: dict, output: torch.Tensor) -> None:
        if self.recording and output.requires_grad:
            members = args[1] if len(args) > 1 else kwargs.get("members", slice(None))
            if isinstance(layer, EnsembleLinear) and members != slice(None):
                raise ValueError("one-pass per-task gradients need every member of an EnsembleLinear in one call, "
                                 f"got members={members}")
            self.calls.append((layer, args[0], output))


def _by_task(x: torch.Tensor, order: torch.Tensor | None, counts: list[int]) -> torch.Tensor | list[torch.Tensor]:
    """``x``'s rows (its second-to-last dimension), detached, in fp32, grouped by task: a (T, ..., n, d) view when
    every task has n rows, else a list of each task's rows."""
    x = x.detach().float()
    x = x if order is None else x.index_select(-2, order)
    if len(set(counts)) == 1:
        lead, (rows, d) = x.shape[:-2], x.shape[-2:]
        return x.reshape(*lead, len(counts), rows // len(counts), d).movedim(-3, 0)
    return list(x.split(counts, dim=-2))


def _layer_task_gradients(layer: nn.Module, x: torch.Tensor, grad_out: torch.Tensor, order: torch.Tensor | None,
                          counts: list[int]) -> dict[int, torch.Tensor]:
    """Each task's gradient of one call of ``layer``, by parameter id, shape (T, *parameter shape)."""
    if isinstance(layer, EnsembleLinear) and x.dim() == 2:
        x = x.expand(layer.weight.shape[0], -1, -1)
    rows = sum(counts)
    if x.shape[-2] != rows or grad_out.shape[-2] != rows or (isinstance(layer, nn.Linear) and x.dim() != 2):
        raise ValueError(f"one-pass per-task gradients need one row per transition ({rows}), got input "
                         f"{tuple(x.shape)} into {type(layer).__name__}")
    xs, gs = _by_task(x, order, counts), _by_task(grad_out, order, counts)
    ensemble = isinstance(layer, EnsembleLinear)

    def products(a: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # EnsembleLinear's weight is (members, in, out): x^T g per member; nn.Linear's is (out, in): g^T x.
        weight = a.transpose(-1, -2) @ g if ensemble else g.transpose(-1, -2) @ a
        return weight, g.sum(-2, keepdim=ensemble)

    if isinstance(xs, list):
        weight, bias = (torch.stack(parts) for parts in zip(*(products(a, g) for a, g in zip(xs, gs))))
    else:
        weight, bias = products(xs, gs)
    grads = {id(layer.weight): weight}
    if layer.bias is not None:
        grads[id(layer.bias)] = bias
    return grads


def one_pass_task_gradients(per_sample: torch.Tensor, task: torch.Tensor, num_tasks: int,
                            params: list[torch.Tensor], calls: LayerCalls) -> list[torch.Tensor]:
    """Each parameter's per-task gradients of :func:`per_task_mean` of ``per_sample``, shape (T, numel) each, from
    one backward pass to the outputs of the recorded layer calls (module docstring); parameters outside them take
    the loop."""
    counts_t = torch.bincount(task, minlength=num_tasks)
    weights = (1.0 / counts_t.clamp(min=1).to(per_sample.dtype))[task]
    owner = calls.owners()
    layered = [p for p in params if id(p) in owner]
    others = [p for p in params if id(p) not in owner]
    mine = {id(owner[id(p)]) for p in layered}
    used = [(layer, x, out) for layer, x, out in calls.calls if id(layer) in mine]
    if layered and not used:
        raise ValueError("one-pass per-task gradients found no recorded forward pass of these parameters' layers: "
                         "record the loss's forward pass with LayerCalls.recording on (PCGradMTSAC.update does)")
    by_param: dict[int, torch.Tensor] = {}
    if used:
        grad_outs = torch.autograd.grad((per_sample * weights).sum(), [out for _, _, out in used],
                                        retain_graph=bool(others), allow_unused=True)
        order = torch.argsort(task, stable=True)
        order = None if torch.equal(order, torch.arange(len(task), device=task.device)) else order
        counts = counts_t.tolist()
        for (layer, x, _), g in zip(used, grad_outs):
            if g is None:
                continue
            for key, value in _layer_task_gradients(layer, x, g, order, counts).items():
                by_param[key] = by_param[key] + value if key in by_param else value
    if others:
        rest = per_task_gradients(per_task_mean(per_sample, task, num_tasks), others, "loop")
        by_param.update(zip((id(p) for p in others), rest.split([p.numel() for p in others], dim=1)))
    return [by_param[id(p)].reshape(num_tasks, -1).to(p.dtype) if id(p) in by_param
            else torch.zeros(num_tasks, p.numel(), dtype=p.dtype, device=p.device) for p in params]


def projection_weights(gram: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """PCGrad's update as weights on the original task gradients: w such that the mean over tasks of the projected
    gradients is sum_k w_k g_k, from the (T, T) Gram matrix g_i . g_j alone.

    Every projected g_i' stays a combination sum_k c_ik g_k of the originals, so the projection runs on the
    coefficients c (in float64): g_i' . g_j = sum_k c_ik (g_k . g_j)."""
    n = gram.shape[0]
    dots = gram.double().tolist()
    coeff = [[float(i == k) for k in range(n)] for i in range(n)]
    for i in range(n):
        others = [j for j in torch.randperm(n, generator=generator).tolist() if j != i]
        for j in others:
            dot = sum(coeff[i][k] * dots[k][j] for k in range(n))  # g_i' . g_j
            if dot < 0 and dots[j][j] > 0:
                coeff[i][j] -= dot / dots[j][j]
    return torch.tensor([sum(coeff[i][k] for i in range(n)) / n for k in range(n)], dtype=gram.dtype,
                        device=gram.device)


def project_conflicting(grads: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """PCGrad on a (T, P) matrix of task gradients: the mean over tasks of the projected gradients, shape (P,)."""
    return projection_weights(grads @ grads.T, generator) @ grads


class PCGradMTSAC(MTSAC):
    """MT-SAC whose three losses each step with the PCGrad combination of the per-task gradients."""

    def __init__(self, *args, pcgrad: PCGradConfig | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.pcgrad = PCGradConfig() if pcgrad is None else pcgrad
        """How per-task gradients are computed (``pcgrad.gradient_method``)."""
        self.layer_calls = LayerCalls(self.actor, self.critic)
        """The actor's and critic's linear layers' calls within an update, for ``one-pass`` gradients."""

    def update(self, batch):
        self.layer_calls.recording = self.pcgrad.gradient_method == "one-pass"
        try:
            return super().update(batch)
        finally:
            self.layer_calls.recording = False
            self.layer_calls.calls.clear()

    def apply_loss(self, name: str, per_sample: torch.Tensor, task: torch.Tensor,
                   params: list[torch.Tensor]) -> torch.Tensor:
        if self.pcgrad.gradient_method == "one-pass":
            blocks = one_pass_task_gradients(per_sample, task, self.num_tasks, params, self.layer_calls)
            self.layer_calls.calls.clear()  # the next loss records its own forward pass
        else:
            grads = per_task_gradients(per_task_mean(per_sample, task, self.num_tasks), params,
                                       self.pcgrad.gradient_method)
            blocks = list(grads.split([p.numel() for p in params], dim=1))
        # The (T, P) matrix of task gradients is never assembled: its Gram matrix and the weighted mean are sums
        # over the parameters' blocks.
        weights = projection_weights(sum(b @ b.T for b in blocks))
        step_optimizer(self.optimizers[name], params, [(weights @ b).view_as(p) for b, p in zip(blocks, params)],
                       self.grad_clip_of(name))
        return per_sample.mean().detach()
