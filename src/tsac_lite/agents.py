"""Building the agent that ``TrainConfig.algo`` names (``tsac_lite.registry`` lists them)."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

import torch

from tsac_lite import registry

if TYPE_CHECKING:
    from tsac_lite.config import TrainConfig
    from tsac_lite.sac import Agent


def agent_class(algorithm: registry.Algorithm) -> type[Agent]:
    """The class an entry of the registry names."""
    module, name = algorithm.agent.split(":")
    return getattr(importlib.import_module(f"tsac_lite.{module}"), name)


def make_agent(cfg: TrainConfig, obs_dim: int, act_dim: int, num_tasks: int) -> Agent:
    """The agent named by ``cfg.algo``, built for the benchmark's dimensions on ``cfg.device``: its networks read the
    one-hot task id unless ``cfg.one_hot_input`` is False, and start as ``cfg.sac.init`` says."""
    algorithm = registry.get(cfg.algo)
    encoder = None
    if algorithm.care_encoder:
        from tsac_lite import envs
        from tsac_lite.care import CAREEncoder, task_metadata

        names = envs.task_names(cfg.benchmark)
        if len(names) != num_tasks:
            raise ValueError(f"{cfg.benchmark} has {len(names)} tasks, the agent was asked for {num_tasks}")
        encoder = CAREEncoder(obs_dim, task_metadata(names), cfg.care)
    elif not cfg.one_hot_input:
        from tsac_lite.sac import StateOnlyEncoder

        encoder = StateOnlyEncoder(obs_dim, num_tasks)
    sections = {name: getattr(cfg, name) for name in algorithm.config_sections}
    agent = agent_class(algorithm)(obs_dim, act_dim, num_tasks, cfg.sac, device=torch.device(cfg.device),
                                   encoder=encoder, precision=cfg.precision, **sections)
    agent.initialise(cfg.sac.init)
    return agent
