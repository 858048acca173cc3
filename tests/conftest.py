import os

os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
import torch  # noqa: E402

from tsac_lite.config import SACConfig, TrainConfig  # noqa: E402

torch.set_num_threads(1)


def tiny_config(**overrides) -> TrainConfig:
    """A run small enough for a test: short episodes, small networks, frequent evaluation."""
    fields = dict(benchmark="reach-v3", steps=120, warmup_steps=40, max_episode_steps=20, eval_every=60,
                  eval_episodes=1, checkpoint_every=40, batch_size_per_task=16, buffer_capacity=10_000,
                  sac=SACConfig(hidden_sizes=(32, 32)))
    fields.update(overrides)
    return TrainConfig(**fields)


@pytest.fixture
def tiny():
    return tiny_config
