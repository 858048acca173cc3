"""Building the agent that ``TrainConfig.algo`` names (``tsac_lite.algos.registry`` lists them)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch

from tsac_lite.algos import registry
from tsac_lite.algos.care import CAREEncoder, task_metadata
from tsac_lite.algos.contract import Agent
from tsac_lite.algos.networks import StateOnlyEncoder

if TYPE_CHECKING:
    from tsac_lite.run.config import TrainConfig


def make_agent(cfg: TrainConfig, obs_dim: int, act_dim: int, num_tasks: int) -> Agent:
    """The agent named by ``cfg.algo``, built for the benchmark's dimensions on ``cfg.device``: its networks read the
    one-hot task id unless ``cfg.one_hot_input`` is False, and start as ``cfg.sac.init`` says."""
    algorithm = registry.get(cfg.algo)
    encoder = None
    if algorithm.care_encoder:
        from tsac_lite.run import envs  # here: building an agent without CARE needs no Meta-World

        names = envs.task_names(cfg.benchmark)
        if len(names) != num_tasks:
            raise ValueError(f"{cfg.benchmark} has {len(names)} tasks, the agent was asked for {num_tasks}")
        encoder = CAREEncoder(obs_dim, task_metadata(names), cfg.care)
    elif not cfg.one_hot_input:
        encoder = StateOnlyEncoder(obs_dim, num_tasks)
    sections = {name: getattr(cfg, name) for name in algorithm.config_sections}
    agent = algorithm.agent(obs_dim, act_dim, num_tasks, cfg.sac, device=torch.device(cfg.device), encoder=encoder,
                            precision=cfg.precision, **sections)
    agent.initialise(cfg.sac.init)
    return agent
