"""The algorithms a run can train, one entry each: plain data that config, agents, training, results and the
benchmarks read. It imports nothing, so reading it loads neither torch nor Meta-World."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Algorithm:
    name: str
    """What ``TrainConfig.algo`` and ``--algo`` take."""
    description: str
    label: str
    """How tables and plots name its runs (the paper's names for the paper's methods)."""
    agent: str
    """The agent class, ``module:Class`` within tsac_lite, imported when an agent is built."""
    care_encoder: bool = False
    """Whether its networks read CARE's mixture of state encoders instead of the raw state and one-hot."""
    config_sections: tuple[str, ...] = ()
    """The ``TrainConfig`` sections its agent takes by name, besides ``sac``."""
    shared_policy: bool = False
    """Whether it is TSAC: a shared policy that can be evaluated alone (delta = 0), ``eval_success_sp``."""

    @property
    def sections_read(self) -> tuple[str, ...]:
        """Every ``TrainConfig`` section its run reads: ``sac``, its own sections, and ``care`` for CARE's encoder."""
        return ("sac", *self.config_sections, *(("care",) if self.care_encoder else ()))


ALGORITHMS: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("mtsac", "MT-SAC: one actor and twin critics on [state, one-hot], a temperature per task",
              "MT-SAC", "sac:MTSAC"),
    Algorithm("care", "CARE: MT-SAC on CARE's metadata-driven mixture of state encoders",
              "CARE", "sac:MTSAC", care_encoder=True),
    Algorithm("pcgrad", "PCGrad: MT-SAC with conflicting per-task gradients projected away",
              "PCGrad", "pcgrad:PCGradMTSAC", config_sections=("pcgrad",)),
    Algorithm("softmod", "Soft Modularization: MT-SAC whose networks route between modules per task",
              "Soft-Mod", "softmod:SoftModMTSAC", config_sections=("softmod",)),
    Algorithm("tsac", "TSAC on the plain trunk: shared policy + action correction policy, sparse critic, lambda",
              "TSAC (MT-SAC trunk)", "tsac:TSAC", config_sections=("tsac",), shared_policy=True),
    Algorithm("tsac-care", "TSAC on CARE's encoder (the paper's main configuration)",
              "TSAC", "tsac:TSAC", care_encoder=True, config_sections=("tsac",), shared_policy=True),
)}
"""Every algorithm by name. Every agent has ``act``, ``observe``, ``update(batch)``, ``temperatures``, ``full_state``
and ``load_full_state``, so the training loop never needs to know which one it drives."""


def get(name: str) -> Algorithm:
    """The entry of ``name``; a ValueError naming the valid names if there is none."""
    if name not in ALGORITHMS:
        raise ValueError(f"algo={name!r} is not one of {sorted(ALGORITHMS)}")
    return ALGORITHMS[name]
