"""What the notebooks share: their run configs, the settings they name as the paper's or the package's, and the
maximum entropy their figures are read against."""

import math

import numpy as np
import pytest
import torch

from tsac_lite.algos.networks import squashed_sample
from tsac_lite.experiments import tutorial
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.metrics import MetricsLog


def test_run_config_builds_a_validated_config_with_checkpoints_at_episode_boundaries():
    cfg = tutorial.run_config("tsac", "MT10", steps=4_000, eval_every=1_000, max_episode_steps=150,
                              hidden_sizes=[256, 256], tsac=dict(budget=-0.2))
    assert cfg.checkpoint_every == 900 and cfg.sac.hidden_sizes == (256, 256) and cfg.tsac.budget == -0.2
    assert cfg.batch_size_per_task == TrainConfig().batch_size_per_task  # what is not given is the default
    parameters = {"steps": 4_000, "eval_every": 1_000, "max_episode_steps": 150, "hidden_sizes": [256, 256],
                  "budget": -0.2, "out_dir": "runs/x"}  # a notebook's namespace
    assert tutorial.settings_from(parameters) == {"steps": 4_000, "eval_every": 1_000, "max_episode_steps": 150,
                                                  "hidden_sizes": [256, 256]}
    with pytest.raises(ConfigError, match="tsac.budget"):
        tutorial.run_config("tsac", "MT10", steps=4_000, tsac=dict(budget=0.5))


def test_differences_from_the_paper_name_the_method_and_the_benchmark_setting():
    cfg = tutorial.run_config("tsac", "MT10", steps=4_000, eval_every=1_000, max_episode_steps=150,
                              batch_size_per_task=64, hidden_sizes=[256, 256, 256])
    diff = tutorial.differences_from_paper(cfg)
    assert "algo: 'tsac-care' -> 'tsac'" in diff  # the paper's TSAC is built on CARE
    assert "batch_size_per_task: 128 -> 64" in diff and "reward_version: 'v1' -> 'v2'" in diff
    assert not [d for d in diff if d.startswith(("eval_every:", "checkpoint_every:", "care.", "max_episode_steps:"))]
    mtsac = tutorial.differences_from_paper(tutorial.run_config("mtsac", "MT10", steps=4_000))
    assert "one_hot_input: False -> True" in mtsac and not [d for d in mtsac if d.startswith("tsac.")]
    assert tutorial.our_choices(cfg) == {"tsac.budget": -0.5, "tsac.lambda_init": 1.0, "tsac.lambda_lr": 1e-4,
                                         "tsac.lambda_data": "rollout", "tsac.entropy_in_targets": "both",
                                         "tsac.acp_init_temperature": 0.05}


def test_the_maximum_entropy_matches_the_librarys_sampler():
    peak = tutorial.squashed_gaussian_maximum(act_dim=4)
    assert peak["entropy"] == pytest.approx(2.7345, abs=1e-3) and peak["entropy"] < 4 * math.log(2)
    torch.manual_seed(0)
    log_std = torch.full((200_000, 4), math.log(peak["sigma"]))
    action, log_prob = squashed_sample(torch.zeros_like(log_std), log_std)
    assert -log_prob.mean().item() == pytest.approx(peak["entropy"], abs=0.01)
    assert action.abs().mean().item() == pytest.approx(peak["mean_abs_action"], abs=0.005)
    for sigma in (0.5, 1.5):  # any other spread has less entropy
        _, log_prob = squashed_sample(torch.zeros_like(log_std), torch.full_like(log_std, math.log(sigma)))
        assert -log_prob.mean().item() < peak["entropy"]


def test_run_times_read_the_runs_own_clock(tmp_path):
    log = MetricsLog(tmp_path / "run" / "metrics.csv")
    log.path.parent.mkdir()
    for step, wall, speed, loss in ((100, 2.0, 400.0, np.nan), (200, 62.0, 10.0, 1.0), (300, 120.0, 12.0, 1.0)):
        log.append({"env_steps": step, "wall_time": wall, "steps_per_second": speed, "critic_loss": loss})
    line = tutorial.run_times({"MT-SAC": tmp_path / "run"})
    assert line == ("MT-SAC      300 steps per task in   120.0 s (2.0 min), "
                    "11.0 steps per task per second while learning")
