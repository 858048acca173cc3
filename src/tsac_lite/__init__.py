"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3."""

__version__ = "0.1.0"
