"""The algorithms a run can train, by the name that ``TrainConfig.algo`` and ``--algo`` take."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from tsac_lite.sac import MTSAC, Agent
from tsac_lite.tsac import TSAC

if TYPE_CHECKING:
    from tsac_lite.config import TrainConfig

ALGORITHMS = {
    "mtsac": MTSAC,
    "tsac": TSAC,
}
"""Name -> agent class. Every agent has ``act``, ``update(batch)``, ``temperatures``, ``full_state`` and
``load_full_state``, so the training loop never needs to know which one it drives."""


def make_agent(cfg: TrainConfig, obs_dim: int, act_dim: int, num_tasks: int) -> Agent:
    """The agent named by ``cfg.algo``, built for the benchmark's dimensions on ``cfg.device``."""
    if cfg.algo not in ALGORITHMS:
        raise ValueError(f"algo={cfg.algo!r} is not one of {sorted(ALGORITHMS)}")
    device = torch.device(cfg.device)
    if cfg.algo == "tsac":
        return TSAC(obs_dim, act_dim, num_tasks, cfg.sac, cfg.tsac, device=device)
    return ALGORITHMS[cfg.algo](obs_dim, act_dim, num_tasks, cfg.sac, device=device)
