"""CARE (Sodhani et al., 2021): contextual attention over a mixture of state encoders, driven by task metadata.

Each task's metadata is a sentence embedding of its Meta-World description (``tsac_lite/data/task_embeddings.npz``, made
by ``data/make_task_embeddings.py``). A context encoder maps it to a task context z; k state encoders each map the state
(without the one-hot id) to a representation; softmax attention weights, computed from z by an attention network, mix
them. The features fed to actor and critic are [mixture, z].

Depth and sizes follow mtrl, CARE's reference code, as its CARE runs configured it (``CAREConfig``, defaults):

* context encoder: ReLU(metadata) -> 100 -> 50 -> 50 -> 50 -> z (50), a ReLU after every hidden layer. mtrl builds
  this as its task encoder: the frozen pretrained embedding through a ReLU, a projection to 2 x 50 and 50 (each with a
  ReLU), then a trunk with two hidden layers of 50 and a 50-d output;
* attention: z -> 50 -> 50 -> k logits, softmax at temperature 1 (mtrl's attention-based expert selection, soft);
* k = 4 state encoders, each state -> 50 -> 50 (mtrl's mixture-of-experts feed-forward encoder, 2 layers).

The metadata differ: mtrl used 768-d RoBERTa embeddings of the task descriptions; ours are 384-d all-MiniLM-L6-v2
sentence embeddings, so only the context encoder's first layer is narrower. Initialisation follows ``SACConfig.init``
like every other network: PyTorch's default, or mtrl's Xavier-uniform weights with zero biases (the paper studies).

Which losses train which parts (our decision, tested in ``tests/test_care.py``): the whole encoder (context encoder,
attention and state encoders) is trained by the critic loss only; the policies read its features detached, and its
target copy follows it with ``SACConfig.encoder_tau``. mtrl meant the same split but, through a misspelt config key,
left the actor's own attention untrained; here there is one encoder and no such key.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tsac_lite.algos.networks import EnsembleMLP, mlp
from tsac_lite.algos.settings import CAREConfig

EMBEDDINGS = Path(str(resources.files("tsac_lite") / "data" / "task_embeddings.npz"))
"""Shipped with the package (``tsac_lite/data/``), so any install finds it."""
"""The shipped task metadata: one 384-d all-MiniLM-L6-v2 embedding per Meta-World v3 task."""


def task_metadata(task_names: list[str], path: str | Path = EMBEDDINGS) -> torch.Tensor:
    """The metadata embeddings of ``task_names``, in that order, shape (N, 384)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: regenerate it with data/make_task_embeddings.py")
    data = np.load(path)
    index = {str(t): i for i, t in enumerate(data["tasks"])}
    missing = [t for t in task_names if t not in index]
    if missing:
        raise ValueError(f"no metadata for tasks {missing} in {path}")
    return torch.as_tensor(data["embeddings"][[index[t] for t in task_names]], dtype=torch.float32)


class CAREEncoder(nn.Module):
    """obs = [state, one-hot task id] -> features [sum_j w_j(z) e_j(state), z], of size ``out_dim``."""

    def __init__(self, obs_dim: int, metadata: torch.Tensor, cfg: CAREConfig | None = None):
        super().__init__()
        self.cfg = CAREConfig() if cfg is None else cfg
        """The sizes; their defaults are mtrl's (see the module docstring)."""
        cfg = self.cfg
        self.num_tasks = metadata.shape[0]
        self.state_dim = obs_dim - self.num_tasks
        if self.state_dim <= 0:
            raise ValueError(f"obs_dim={obs_dim} leaves no state beside a one-hot of {self.num_tasks} tasks")
        self.register_buffer("metadata", metadata.clone())
        self.context = mlp(metadata.shape[1], tuple(cfg.context_hidden), cfg.context_dim)
        """metadata (after the optional ReLU) -> task context z."""
        self.attention_net = mlp(cfg.context_dim, tuple(cfg.attention_hidden), cfg.num_encoders)
        """z -> one logit per state encoder."""
        self.state_encoders = EnsembleMLP(cfg.num_encoders, (self.state_dim, *cfg.encoder_hidden,
                                                                  cfg.representation_dim))
        """k state encoders, state -> ... -> representation: (k, B, representation_dim)."""
        self.out_dim = cfg.representation_dim + cfg.context_dim

    def task_ids(self, obs: torch.Tensor) -> torch.Tensor:
        """Each row's task index, read from its one-hot."""
        return obs[:, self.state_dim:].argmax(-1)

    def contexts(self) -> torch.Tensor:
        """z of every task, (N, context_dim): the context encoder runs on the N metadata rows, not on the batch."""
        metadata = F.relu(self.metadata) if self.cfg.metadata_relu else self.metadata
        return self.context(metadata)

    def task_weights(self, z: torch.Tensor) -> torch.Tensor:
        """Softmax attention weights over the state encoders for contexts ``z`` (rows sum to 1)."""
        return F.softmax(self.attention_net(z) / self.cfg.attention_temperature, dim=-1)

    def task_context(self, obs: torch.Tensor) -> torch.Tensor:
        """z for each row's task, (B, context_dim)."""
        return self.contexts()[self.task_ids(obs)]

    def attention(self, obs: torch.Tensor) -> torch.Tensor:
        """Softmax weights over the state encoders for each row's task, (B, k); each row sums to 1."""
        return self.task_weights(self.contexts())[self.task_ids(obs)]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z_tasks = self.contexts()
        tasks = self.task_ids(obs)
        weights = self.task_weights(z_tasks)[tasks]  # (B, k), computed once per task and gathered
        representations = self.state_encoders(obs[:, : self.state_dim])  # (k, B, d)
        mixture = (weights.t().unsqueeze(-1) * representations).sum(0)  # elementwise: fp32 under bf16 autocast
        return torch.cat([mixture, z_tasks[tasks]], dim=-1)
