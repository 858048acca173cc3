"""The algorithms a run can train, by the name that ``TrainConfig.algo`` and ``--algo`` take."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from tsac_lite import envs
from tsac_lite.care import CAREEncoder, task_metadata
from tsac_lite.pcgrad import PCGradMTSAC
from tsac_lite.sac import MTSAC, Agent
from tsac_lite.softmod import SoftModMTSAC
from tsac_lite.tsac import TSAC

if TYPE_CHECKING:
    from tsac_lite.config import TrainConfig

ALGORITHMS = {
    "mtsac": "MT-SAC: one actor and twin critics on [state, one-hot], a temperature per task",
    "care": "CARE: MT-SAC on CARE's metadata-driven mixture of state encoders",
    "pcgrad": "PCGrad: MT-SAC with conflicting per-task gradients projected away",
    "softmod": "Soft Modularization: MT-SAC whose networks route between modules per task",
    "tsac": "TSAC on the plain trunk: shared policy + action correction policy, sparse critic, lambda",
    "tsac-care": "TSAC on CARE's encoder (the paper's main configuration)",
}
"""Name -> one-line description. Every agent has ``act``, ``observe``, ``update(batch)``, ``temperatures``,
``full_state`` and ``load_full_state``, so the training loop never needs to know which one it drives."""


def make_agent(cfg: TrainConfig, obs_dim: int, act_dim: int, num_tasks: int) -> Agent:
    """The agent named by ``cfg.algo``, built for the benchmark's dimensions on ``cfg.device``."""
    if cfg.algo not in ALGORITHMS:
        raise ValueError(f"algo={cfg.algo!r} is not one of {sorted(ALGORITHMS)}")
    device = torch.device(cfg.device)
    encoder = None
    if cfg.algo.endswith("care"):
        names = envs.task_names(cfg.benchmark)
        if len(names) != num_tasks:
            raise ValueError(f"{cfg.benchmark} has {len(names)} tasks, the agent was asked for {num_tasks}")
        encoder = CAREEncoder(obs_dim, task_metadata(names), cfg.care)
    if cfg.algo.startswith("tsac"):
        return TSAC(obs_dim, act_dim, num_tasks, cfg.sac, cfg.tsac, device=device, encoder=encoder,
                    precision=cfg.precision)
    if cfg.algo == "softmod":
        return SoftModMTSAC(obs_dim, act_dim, num_tasks, cfg.sac, device=device, precision=cfg.precision,
                            softmod=cfg.softmod)
    cls = {"pcgrad": PCGradMTSAC}.get(cfg.algo, MTSAC)
    return cls(obs_dim, act_dim, num_tasks, cfg.sac, device=device, encoder=encoder, precision=cfg.precision)
