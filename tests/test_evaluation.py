"""Robust scores of a trained policy (``tsac_lite.run.evaluation``) and ``evaluate --robust``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tsac_lite import cli
from tsac_lite.run import evaluation
from tsac_lite.run.envs import ScriptedPolicy
from tsac_lite.run.training import evaluate_policy, train


class _Recorder:
    """Acts as zeros and keeps every observation it was shown."""

    def __init__(self):
        self.seen = []

    def act(self, obs, deterministic=True):
        self.seen.append(np.array(obs))
        return np.zeros((len(obs), 4), dtype=np.float32)


def test_the_noise_reaches_the_state_entries_alone_with_the_standard_deviation_asked_for():
    obs = np.zeros((2000, 12), dtype=np.float32)
    obs[:, 10] = 1.0  # the one-hot id of the first of two tasks
    recorder = _Recorder()
    evaluation._Perturbed(recorder, 0.01, 10, np.random.default_rng(0)).act(obs)
    seen = recorder.seen[0]
    assert np.array_equal(seen[:, 10:], obs[:, 10:])
    assert abs(seen[:, :10].std() - 0.01) < 3e-4 and abs(seen[:, :10].mean()) < 3e-4
    assert np.array_equal(obs[:, :10], np.zeros((2000, 10)))  # the caller's array is untouched


def test_without_noise_every_perturbed_episode_is_the_protocols_own(tmp_path, tiny):
    """Under fixed goals with a deterministic policy each episode of a task is the same one, so with noise 0 the
    perturbed score is the protocol's success; with noise, seeded, it is the same number every time it is asked."""
    run = tmp_path / "r"
    cfg = tiny(steps=40, warmup_steps=20, checkpoint_every=20, eval_every=40, goals="fixed")
    train(cfg, run, progress=False)
    from tsac_lite.run.policy import load_trained

    trained = load_trained(run)
    protocol = evaluate_policy(trained.config, trained.agent)["success"]
    still = evaluation.perturbed_success(trained.config, trained.agent, episodes=3, noise=0.0)
    assert np.array_equal(still, protocol)
    once = evaluation.perturbed_success(trained.config, trained.agent, episodes=2, noise=0.05)
    again = evaluation.perturbed_success(trained.config, trained.agent, episodes=2, noise=0.05)
    assert np.array_equal(once, again)
    with pytest.raises(ValueError, match="episodes=0: give at least 1"):
        evaluation.perturbed_success(trained.config, trained.agent, episodes=0)
    with pytest.raises(ValueError, match="noise=nan"):
        evaluation.perturbed_success(trained.config, trained.agent, noise=float("nan"))


def test_the_goal_sweep_scores_meta_worlds_expert_as_solving_every_goal_and_standing_still_as_none(tiny):
    """reach-v3's scripted expert reaches each of the first goals within 150 steps; a policy that never moves
    reaches none of them (every goal of reach lies well outside its 5 cm success radius from the start)."""
    cfg = tiny(max_episode_steps=150, goals="fixed")
    assert evaluation.goal_sweep_success(cfg, ScriptedPolicy("reach-v3"), goals=3).tolist() == [1.0]
    assert evaluation.goal_sweep_success(cfg, _Recorder(), goals=3).tolist() == [0.0]
    with pytest.raises(ValueError, match="goals=51: give 1 to 50 goals per task"):
        evaluation.goal_sweep_success(cfg, _Recorder(), goals=51)


def test_cli_evaluate_robust_prints_and_saves_the_scores(tmp_path, tiny, capsys):
    run = tmp_path / "r"
    train(tiny(steps=40, warmup_steps=20, checkpoint_every=20, eval_every=40, goals="fixed"), run, progress=False)
    capsys.readouterr()
    assert cli.main(["evaluate", str(run), "--robust", "--robust-episodes", "2", "--save"]) == 0
    out = capsys.readouterr().out
    assert "robust scores: perturbed = 2 episodes per task, observation noise 0.0001" in out
    record = json.loads((run / evaluation.ROBUST_SCORE_FILE).read_text())
    assert set(record["scores"]) == {"protocol", "perturbed"} and set(record["scores"]["perturbed"]) == {"reach-v3"}
    assert (record["step"], record["episodes"], record["noise"]) == (40, 2, 1e-4)
    assert record["aten_cpu_capability"] and record["machine"]
    assert cli.main(["evaluate", str(run), "--save"]) == 2
    assert "apply to the robust score: add --robust" in capsys.readouterr().err
