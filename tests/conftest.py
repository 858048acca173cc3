import os

os.environ.setdefault("MUJOCO_GL", "egl")

import ast  # noqa: E402
import functools  # noqa: E402
import inspect  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import goal_draws  # noqa: E402
import metaworld  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from tsac_lite.run.config import SACConfig, TrainConfig  # noqa: E402

torch.set_num_threads(1)

# Meta-World draws every task's goals anew each time it builds a benchmark; the draw is deterministic in the seed, so
# the test session keeps each one on disk and reuses it, here and in every Python process the tests start
# (goal_draws.py, sitecustomize.py). Runs outside the tests draw anew.
os.environ.setdefault(goal_draws.FOLDER_VARIABLE, str(Path(tempfile.gettempdir()) / "tsac-lite-test-goal-draws"))
_inherited = os.environ.get("PYTHONPATH")
os.environ["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent)] + ([_inherited] if _inherited else []))
goal_draws.keep_draws(metaworld, os.environ[goal_draws.FOLDER_VARIABLE])


TIMING_COLUMNS = ("wall_time", "steps_per_second")
"""Columns of metrics.csv that measure the machine, not the run: they differ between otherwise identical runs."""


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass, read from its source."""
    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for node, after in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)):
            docs[node.target.id] = " ".join(after.value.value.split())
    return docs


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


def short_cli_run(algo: str, out, benchmark: str = "MT10", steps: int = 20, episode: int = 10) -> list[str]:
    """Arguments of ``python -m tsac_lite train`` for a run of a few seconds, evaluated once at its end."""
    return ["train", "--algo", algo, "--benchmark", benchmark, "--steps", str(steps), "--warmup-steps", str(episode),
            "--max-episode-steps", str(episode), "--checkpoint-every", str(episode), "--eval-every", str(steps),
            "--eval-episodes", "1", "--batch-size-per-task", "4", "--sac.hidden-sizes", "16", "--out", str(out),
            "--no-progress"]
