"""Soft Modularization (Yang et al., 2020): per-task soft routing between modules of a shared base network.

The base network embeds the state, then passes it through ``layers`` layers of ``modules`` modules each. Between
consecutive layers a routing network decides, for every sample, how much each module of the next layer takes from
each module of the previous one: softmax weights over source modules, computed from the elementwise product of a
state embedding and a learned task embedding (the one-hot id through a linear map). As in the authors' code, a
module's input is the ReLU of the weighted sum of the previous modules' outputs (the outputs are mixed before their
activation).

The routing steps follow the authors' code (:meth:`SoftModularNet.route`). One routing embedding is made of the
state and the task, e = H ReLU(ReLU(W_s s) * (W_z z)); the first step's weights are p_1 = softmax(W_1 ReLU(e)), and
every later step feeds back the softmax weights of all the steps before it, p_k = softmax(W_k ReLU(U_k [p_1 ...
p_{k-1}] * e)), always multiplying the same e; the last layer's weights are one more such step. mtrl's
re-implementation feeds back the previous step's logits alone.

Two details follow the authors' code rather than mtrl's re-implementation (``SoftModConfig``, both on by default):

* the last layer's modules are combined by learned weights: one more routing step yields, per sample, a softmax over
  the last layer's modules, and the head reads the ReLU of their weighted sum (mtrl averages them instead);
* each task's actor and critic loss terms are weighted by T softmax(-log alpha)_task, the temperatures detached: the
  weights average 1 over the tasks and are larger for tasks with a lower temperature. The temperature loss is not
  reweighted. Ours reads the temperatures of the update's start, like the rest of MT-SAC's update; the authors' code
  steps the temperatures first and reads the stepped values.

Sizes (``SoftModConfig``): 4 modules per layer and 2 module layers of width 400, as mtrl; 50-d state and task
embeddings and routing layers (our choice: mtrl's routing network is 400 wide, the authors' 256). The authors' own
Meta-World configs use 2 layers of 2 modules of 256 or 4 layers of 4 modules of 128, on a 400-400 base. Actor and both
critics are soft-modular networks; the rest of MT-SAC's losses and loop is unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tsac_lite.algos.networks import EnsembleLinear, SquashedGaussianActor
from tsac_lite.algos.precision import OutputLinear
from tsac_lite.algos.sac import MTSAC
from tsac_lite.algos.settings import SoftModConfig


class SoftModularNet(nn.Module):
    """x -> y, where x holds a one-hot task id in columns [task_start, task_start + num_tasks)."""

    def __init__(self, in_dim: int, out_dim: int, num_tasks: int, task_start: int, modules: int = 4,
                 layers: int = 2, width: int = 400, embed: int = 50, learned_output_weights: bool = True):
        super().__init__()
        self.num_tasks, self.task_start, self.modules_per_layer = num_tasks, task_start, modules
        self.learned_output_weights = learned_output_weights
        """Whether the last layer's modules are combined by routed weights (True) or averaged."""
        base_in = in_dim - num_tasks
        steps = layers - 1 + int(learned_output_weights)  # routing steps: between layers, then onto the head
        self.state_embedding = nn.Linear(base_in, embed)
        self.task_embedding = nn.Linear(num_tasks, embed, bias=False)
        self.base = nn.Linear(base_in, width)
        self.module_layers = nn.ModuleList(EnsembleLinear(modules, width, width) for _ in range(layers))
        self.routing_embedding = nn.Linear(embed, embed)
        """H: the routing embedding e = H ReLU(state embedding * task embedding), shared by every step."""
        self.routing_logits = nn.ModuleList(nn.Linear(embed, modules * modules) for _ in range(layers - 1))
        self.routing_feedback = nn.ModuleList(nn.Linear(k * modules * modules, embed) for k in range(1, steps))
        """U_k, k = 2, 3, ...: the softmax weights of every earlier step, concatenated, onto the embedding's width."""
        self.output_logits = nn.Linear(embed, modules) if learned_output_weights else None
        """The last routing step's logits: one per module of the last layer (None when they are averaged)."""
        self.head = OutputLinear(width, out_dim)

    def split(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(input without the one-hot, the one-hot)."""
        a, b = self.task_start, self.task_start + self.num_tasks
        return torch.cat([x[:, :a], x[:, b:]], dim=-1), x[:, a:b]

    def route(self, x: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor | None]:
        """Per sample, the routing between layers and the weights of the last layer's modules.

        The first is one (modules x modules) matrix per step, row j = weights of the next layer's module j over the
        previous layer's modules; the second is (B, modules), or None when the last layer is averaged. Every row of
        weights sums to 1.
        """
        base_in, onehot = self.split(x)
        m = self.modules_per_layer
        e = self.routing_embedding(F.relu(F.relu(self.state_embedding(base_in)) * self.task_embedding(onehot)))
        weights: list[torch.Tensor] = []
        last = None
        for step in range(len(self.routing_logits) + int(self.output_logits is not None)):
            if step == 0:
                u = F.relu(e)
            else:
                u = F.relu(self.routing_feedback[step - 1](torch.cat([w.flatten(1) for w in weights], -1)) * e)
            if step < len(self.routing_logits):
                weights.append(F.softmax(self.routing_logits[step](u).view(-1, m, m), dim=-1))
            else:
                last = F.softmax(self.output_logits(u), dim=-1)
        return weights, last

    def routing(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The (B, modules, modules) routing matrices between consecutive layers (see :meth:`route`)."""
        return self.route(x)[0]

    def output_weights(self, x: torch.Tensor) -> torch.Tensor:
        """The (B, modules) weights of the last layer's modules: routed, or uniform when they are averaged."""
        last = self.route(x)[1]
        if last is None:
            return torch.full((x.shape[0], self.modules_per_layer), 1.0 / self.modules_per_layer, device=x.device)
        return last

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        base_in, _ = self.split(x)
        weights, last = self.route(x)
        outs = self.module_layers[0](F.relu(self.base(base_in)))  # (modules, B, width), before activation
        for layer, w in zip(self.module_layers[1:], weights):
            # module t of the next layer reads the ReLU of its weighted sum of the previous modules' outputs
            outs = layer(F.relu(torch.einsum("bts,sbw->tbw", w, outs)))
        combined = outs.mean(0) if last is None else (last.t().unsqueeze(-1) * outs).sum(0)
        return self.head(F.relu(combined))


class SoftModularCritic(nn.Module):
    """Twin soft-modular Q-networks behind the ``Critic`` interface: (obs, action, members) -> (members, B)."""

    def __init__(self, obs_dim: int, act_dim: int, num_tasks: int, members: int = 2, **kwargs):
        super().__init__()
        self.members = members
        self.nets = nn.ModuleList(SoftModularNet(obs_dim + act_dim, 1, num_tasks, obs_dim - num_tasks, **kwargs)
                                  for _ in range(members))

    def forward(self, obs: torch.Tensor, action: torch.Tensor, members: slice = slice(None)) -> torch.Tensor:
        x = torch.cat([obs, action], dim=-1)
        return torch.stack([net(x) for net in self.nets[members]]).squeeze(-1)


def loss_weights(log_alpha: torch.Tensor) -> torch.Tensor:
    """T softmax(-log alpha) over the T tasks, detached: the per-task weights of the authors' temp_reweight.

    They average 1 over the tasks; a task with a lower temperature gets a larger weight.
    """
    return log_alpha.shape[0] * F.softmax(-log_alpha.detach(), dim=0)


class SoftModMTSAC(MTSAC):
    """MT-SAC whose actor and twin critics are soft-modular networks routed by the task."""

    def __init__(self, *args, softmod: SoftModConfig | None = None, **kwargs):
        self.softmod = SoftModConfig() if softmod is None else softmod
        """Sizes, the last layer's combination and the loss reweighting (MT-SAC's constructor builds the networks,
        so this is set first)."""
        super().__init__(*args, **kwargs)

    def _net_kwargs(self) -> dict:
        s = self.softmod
        return dict(modules=s.modules, layers=s.layers, width=s.width, embed=s.embed,
                    learned_output_weights=s.learned_output_weights)

    def make_actor(self, in_dim: int, act_dim: int) -> SquashedGaussianActor:
        cfg = self.cfg
        net = SoftModularNet(in_dim, 2 * act_dim, self.num_tasks, in_dim - self.num_tasks, **self._net_kwargs())
        return SquashedGaussianActor(in_dim, act_dim, cfg.hidden_sizes, cfg.log_std_min, cfg.log_std_max, net=net)

    def make_critic(self, in_dim: int, act_dim: int) -> nn.Module:
        return SoftModularCritic(in_dim, act_dim, self.num_tasks, **self._net_kwargs())

    def apply_loss(self, name: str, per_sample: torch.Tensor, task: torch.Tensor,
                   params: list[torch.Tensor]) -> torch.Tensor:
        """MT-SAC's step, on actor and critic terms weighted by :func:`loss_weights` of their task (when
        ``temperature_reweight``); the returned loss is the weighted one, as the authors' code logs it."""
        if self.softmod.temperature_reweight and name in ("actor", "critic"):
            per_sample = loss_weights(self.log_alpha)[task] * per_sample
        return super().apply_loss(name, per_sample, task, params)
