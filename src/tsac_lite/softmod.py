"""Soft Modularization (Yang et al., 2020): per-task soft routing between modules of a shared base network.

The base network embeds the state, then passes it through ``layers`` layers of ``modules`` modules each. Between
consecutive layers a routing network decides, for every sample, how much each module of the next layer takes from
each module of the previous one: softmax weights over source modules, computed from the elementwise product of a
state embedding and a learned task embedding (the one-hot id through a linear map); from the second routing step on,
the previous step's weights are fed back in. The last layer's modules are averaged into the output head.

Sizes as mtrl: 4 modules per layer, 2 module layers of width 400, 50-d state and task embeddings. Actor and both
critics are soft-modular networks; MT-SAC's losses, temperatures and training loop are unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from tsac_lite.networks import EnsembleLinear, SquashedGaussianActor
from tsac_lite.sac import MTSAC


class SoftModularNet(nn.Module):
    """x -> y, where x holds a one-hot task id in columns [task_start, task_start + num_tasks)."""

    def __init__(self, in_dim: int, out_dim: int, num_tasks: int, task_start: int, modules: int = 4,
                 layers: int = 2, width: int = 400, embed: int = 50):
        super().__init__()
        if layers < 2:
            raise ValueError(f"layers={layers}: routing needs at least two module layers")
        self.num_tasks, self.task_start, self.modules_per_layer = num_tasks, task_start, modules
        base_in = in_dim - num_tasks
        self.state_embedding = nn.Linear(base_in, embed)
        self.task_embedding = nn.Linear(num_tasks, embed, bias=False)
        self.base = nn.Linear(base_in, width)
        self.module_layers = nn.ModuleList(EnsembleLinear(modules, width, width) for _ in range(layers))
        self.routing_hidden = nn.ModuleList(nn.Linear(embed, embed) for _ in range(layers - 1))
        self.routing_logits = nn.ModuleList(nn.Linear(embed, modules * modules) for _ in range(layers - 1))
        self.routing_feedback = nn.ModuleList(nn.Linear(modules * modules, embed) for _ in range(layers - 2))
        self.head = nn.Linear(width, out_dim)

    def split(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(input without the one-hot, the one-hot)."""
        a, b = self.task_start, self.task_start + self.num_tasks
        return torch.cat([x[:, :a], x[:, b:]], dim=-1), x[:, a:b]

    def routing(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Per sample, one (modules x modules) matrix per routing step: row j = weights of the next layer's module j
        over the previous layer's modules (each row sums to 1)."""
        base_in, onehot = self.split(x)
        m = self.modules_per_layer
        u = F.relu(self.state_embedding(base_in)) * self.task_embedding(onehot)
        weights, g = [], u
        for step, (hidden, logits) in enumerate(zip(self.routing_hidden, self.routing_logits)):
            if step > 0:
                g = g * self.routing_feedback[step - 1](weights[-1].flatten(1))
            g = F.relu(hidden(g))
            weights.append(F.softmax(logits(g).view(-1, m, m), dim=-1))
        return weights

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        base_in, _ = self.split(x)
        outs = F.relu(self.module_layers[0](F.relu(self.base(base_in))))  # (modules, B, width)
        for layer, w in zip(self.module_layers[1:], self.routing(x)):
            mixed = torch.einsum("bts,sbw->tbw", w, outs)  # module t of the next layer mixes the previous modules
            outs = F.relu(layer(mixed))
        return self.head(outs.mean(0))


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


class SoftModMTSAC(MTSAC):
    """MT-SAC whose actor and twin critics are soft-modular networks routed by the task."""

    def make_actor(self, in_dim: int, act_dim: int) -> SquashedGaussianActor:
        cfg = self.cfg
        net = SoftModularNet(in_dim, 2 * act_dim, self.num_tasks, in_dim - self.num_tasks)
        return SquashedGaussianActor(in_dim, act_dim, cfg.hidden_sizes, cfg.log_std_min, cfg.log_std_max, net=net)

    def make_critic(self, in_dim: int, act_dim: int) -> nn.Module:
        return SoftModularCritic(in_dim, act_dim, self.num_tasks)
