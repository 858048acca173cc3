"""The algorithms a run can train, one entry each, with the agent class that implements it: what the run's config,
the agent factory, the curves of a study and the benchmarks read."""

from __future__ import annotations

from dataclasses import dataclass

from tsac_lite.algos.contract import Agent
from tsac_lite.algos.pcgrad import PCGradMTSAC
from tsac_lite.algos.sac import MTSAC
from tsac_lite.algos.softmod import SoftModMTSAC
from tsac_lite.algos.tsac import TSAC


@dataclass(frozen=True)
class Algorithm:
    name: str
    """What ``TrainConfig.algo`` and ``--algo`` take."""
    description: str
    label: str
    """How tables and plots name its runs (the paper's names for the paper's methods)."""
    agent: type[Agent]
    """The agent class."""
    care_encoder: bool = False
    """Whether its networks read CARE's mixture of state encoders instead of the raw state and one-hot."""
    config_sections: tuple[str, ...] = ()
    """The ``TrainConfig`` sections its agent takes by name, besides ``sac``."""
    task_id_optional: bool = False
    """Whether its networks can do without the one-hot task id (``TrainConfig.one_hot_input = False``), as mtrl's
    MT-SAC, which tells tasks apart only by their temperatures."""

    @property
    def sections_read(self) -> tuple[str, ...]:
        """Every ``TrainConfig`` section its run reads: ``sac``, its own sections, and ``care`` for CARE's encoder."""
        return ("sac", *self.config_sections, *(("care",) if self.care_encoder else ()))


ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("mtsac", "MT-SAC: one actor and twin critics on [state, one-hot], a temperature per task",
              "MT-SAC", MTSAC, task_id_optional=True),
    Algorithm("care", "CARE: MT-SAC on CARE's metadata-driven mixture of state encoders",
              "CARE", MTSAC, care_encoder=True),
    Algorithm("pcgrad", "PCGrad: MT-SAC with conflicting per-task gradients projected away",
              "PCGrad", PCGradMTSAC, config_sections=("pcgrad",), task_id_optional=True),
    Algorithm("softmod", "Soft Modularization: MT-SAC whose networks route between modules per task",
              "Soft-Mod", SoftModMTSAC, config_sections=("softmod",)),
    Algorithm("tsac", "TSAC on the plain trunk: shared policy + action correction policy, sparse critic, lambda",
              "TSAC (MT-SAC trunk)", TSAC, config_sections=("tsac",)),
    Algorithm("tsac-care", "TSAC on CARE's encoder (the paper's main configuration)",
              "TSAC", TSAC, care_encoder=True, config_sections=("tsac",)),
)}
"""Every algorithm by name. Every agent keeps the contract of ``tsac_lite.algos.contract.Agent``, so the training loop
never needs to know which one it drives."""


def get(name: str) -> Algorithm:
    """The entry of ``name``; a ValueError naming the valid names if there is none."""
    if name not in ALGORITHMS:
        raise ValueError(f"algo={name!r} is not one of {sorted(ALGORITHMS)}")
    return ALGORITHMS[name]
