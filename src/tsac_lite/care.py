"""CARE (Sodhani et al., 2021): contextual attention over a mixture of state encoders, driven by task metadata.

Each task's metadata is a sentence embedding of its Meta-World description (``data/task_embeddings.npz``, made by
``data/make_task_embeddings.py``). A context encoder maps it to a task context z; k state encoders each map the state
(without the one-hot id) to a representation; softmax attention weights, computed from z, mix them. The features fed
to actor and critic are [mixture, z].

Which losses train which parts (our decision, tested in ``tests/test_care.py``): the whole encoder (context encoder,
attention and state encoders) is trained by the critic loss only; the policies read its features detached, and its
target copy follows it with ``SACConfig.encoder_tau``. mtrl meant the same split but, through a misspelt config key,
left the actor's own attention untrained; here there is one encoder and no such key.

Sizes as mtrl: metadata -> 100 -> 50-d context, k = 4 state encoders state -> 50 -> 50.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from tsac_lite.networks import mlp

EMBEDDINGS = Path(__file__).resolve().parents[2] / "data" / "task_embeddings.npz"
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

    def __init__(self, obs_dim: int, metadata: torch.Tensor, num_encoders: int = 4, hidden: int = 50,
                 context_dim: int = 50, representation_dim: int = 50):
        super().__init__()
        self.num_tasks = metadata.shape[0]
        self.state_dim = obs_dim - self.num_tasks
        if self.state_dim <= 0:
            raise ValueError(f"obs_dim={obs_dim} leaves no state beside a one-hot of {self.num_tasks} tasks")
        self.register_buffer("metadata", metadata.clone())
        self.context = mlp(metadata.shape[1], (100,), context_dim)
        self.attention_logits = nn.Linear(context_dim, num_encoders)
        self.state_encoders = nn.ModuleList(mlp(self.state_dim, (hidden,), representation_dim)
                                            for _ in range(num_encoders))
        self.out_dim = representation_dim + context_dim

    def task_ids(self, obs: torch.Tensor) -> torch.Tensor:
        return obs[:, self.state_dim:].argmax(-1)

    def task_context(self, obs: torch.Tensor) -> torch.Tensor:
        """z for each row's task, (B, context_dim)."""
        return self.context(self.metadata)[self.task_ids(obs)]

    def attention(self, obs: torch.Tensor) -> torch.Tensor:
        """Softmax weights over the state encoders for each row's task, (B, k); each row sums to 1."""
        return self._weights(self.task_context(obs))

    def _weights(self, z: torch.Tensor) -> torch.Tensor:
        return F.softmax(self.attention_logits(z), dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = self.task_context(obs)  # the context network runs once per call, on the N tasks' metadata
        weights = self._weights(z)  # (B, k)
        state = obs[:, : self.state_dim]
        representations = torch.stack([enc(state) for enc in self.state_encoders], dim=1)  # (B, k, d)
        mixture = (weights.unsqueeze(-1) * representations).sum(1)
        return torch.cat([mixture, z], dim=-1)
