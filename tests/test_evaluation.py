"""Robust scores of a trained policy (``tsac_lite.run.evaluation``) and ``evaluate --robust``."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from tsac_lite import cli
from tsac_lite.run import evaluation
from tsac_lite.run.envs import ScriptedPolicy
from tsac_lite.run.evaluation import evaluate_policy
from tsac_lite.run.rundir import ROBUST_SCORE_FILE
from tsac_lite.run.training import train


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
    record = json.loads((run / ROBUST_SCORE_FILE).read_text())
    assert set(record["scores"]) == {"protocol", "perturbed"} and set(record["scores"]["perturbed"]) == {"reach-v3"}
    assert (record["step"], record["episodes"], record["noise"]) == (40, 2, 1e-4)
    assert record["aten_cpu_capability"] and record["machine"]
    assert cli.main(["evaluate", str(run), "--save"]) == 2
    assert "apply to the robust score: add --robust" in capsys.readouterr().err


def test_robust_scores_are_read_as_one_evaluation_per_group_at_the_policies_step(tmp_path):
    """Two methods, two seeds each, with scores worked out by hand: each group's success is its seeds' task means,
    and the Table I readers take them as they take evaluations."""
    from tsac_lite.experiments import statistics, study_curves, tables

    scores = {("tsac", 1): [1.0, 0.5], ("tsac", 2): [0.5, 0.5], ("care", 1): [0.0, 0.5], ("care", 2): [0.0, 0.0]}
    for (method, seed), values in scores.items():
        run = tmp_path / "MT10" / method / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "config.json").write_text(json.dumps({"algo": {"tsac": "tsac-care", "care": "care"}[method]}))
        record = {"step": 150_000, "scores": {"perturbed": dict(zip(["reach-v3", "push-v3"], values)),
                                               "protocol": dict(zip(["reach-v3", "push-v3"], [1.0, 1.0]))}}
        (run / ROBUST_SCORE_FILE).write_text(json.dumps(record))
    curves = study_curves.load_robust_curves(tmp_path)
    tsac, care = curves["tsac", "MT10"], curves["care", "MT10"]
    assert (tsac.label, care.label) == ("TSAC", "CARE") and tsac.steps.tolist() == [150_000]
    assert tsac.success[:, 0].tolist() == [0.75, 0.5] and care.success[:, 0].tolist() == [0.25, 0.0]
    cells = {r["method"]: r for r in tables.table1_cells(curves, last=1)}
    assert cells["TSAC"]["at_150k_mean"] == 0.625 and cells["CARE"]["at_150k_mean"] == 0.125
    # P(TSAC > CARE): reach 4 of 4 pairs above; push: 0.5 > 0.5 tie, 0.5 > 0.0 above, twice each -> 3 of 4.
    assert statistics.improvement(statistics.task_success(tsac), statistics.task_success(care)) == (1.0 + 0.75) / 2
    assert study_curves.load_robust_curves(tmp_path, "protocol")["care", "MT10"].success[:, 0].tolist() == [1.0, 1.0]
    with pytest.raises(ValueError, match="have no 'goals' score"):
        study_curves.load_robust_curves(tmp_path, "goals")


def test_a_study_export_with_robust_scores_each_final_policy_once_per_step(tmp_path, capsys):
    from tsac_lite.experiments import runner
    from tsac_lite.experiments import study as study_lib

    study = {"name": "tiny", "methods": ["mtsac"], "benchmarks": ["reach-v3"], "seeds": [1], "steps": 40,
             "overrides": {"warmup_steps": 20, "max_episode_steps": 20, "eval_every": 20, "checkpoint_every": 20,
                           "eval_episodes": 1, "goals": "fixed", "batch_size_per_task": 4, "buffer_capacity": 1000,
                           "sac.hidden_sizes": [16, 16]}}
    spec, out, dest = tmp_path / "tiny.json", tmp_path / "study", tmp_path / "export"
    spec.write_text(json.dumps(study))
    runner.run_local(study_lib.Study.from_dict(study), out, workers=1, progress=False)
    args = ["study", str(spec), "--out", str(out), "--export", str(dest), "--weights", "--robust"]
    assert cli.main(args) == 0
    record = dest / "reach-v3/mtsac/seed1" / ROBUST_SCORE_FILE
    assert json.loads(record.read_text())["step"] == 40 and "perturbed 0." in capsys.readouterr().out
    assert cli.main(args) == 0  # scored already for this step: left as it is
    assert "perturbed" not in capsys.readouterr().out
    assert cli.main(["study", str(spec), "--out", str(out), "--export", str(dest), "--robust"]) == 2
    assert "give it with --export DEST --weights" in capsys.readouterr().err


def test_tsacs_sp_alone_is_scored_beside_the_composed_policy_as_its_run_evaluated_it(tmp_path, tiny, capsys):
    """robust_scores scores each of the agent's evaluation policies too: TSAC's SP alone gets the protocol's success
    the run itself logged (eval_success_sp/<task> at its last evaluation), and, with noise 0, the same perturbed
    score; evaluate --robust --save writes both beside the composed policy's."""
    from tsac_lite.run.metrics import load_metrics
    from tsac_lite.run.policy import load_trained

    run = tmp_path / "r"
    train(tiny(algo="tsac", steps=40, warmup_steps=20, checkpoint_every=20, eval_every=40, goals="fixed"), run,
          progress=False)
    trained = load_trained(run)
    logged = load_metrics(run)
    scores = evaluation.robust_scores(trained.config, trained.agent, episodes=2, noise=0.0)
    assert set(scores) == {"protocol", "perturbed", "protocol_sp", "perturbed_sp"}
    assert scores["protocol_sp"].tolist() == [logged[f"eval_success_sp/{t}"][-1] for t in trained.task_names]
    assert scores["protocol"].tolist() == [logged[f"eval_success/{t}"][-1] for t in trained.task_names]
    assert np.array_equal(scores["perturbed_sp"], scores["protocol_sp"])
    capsys.readouterr()
    assert cli.main(["evaluate", str(run), "--robust", "--robust-episodes", "2", "--save"]) == 0
    assert "perturbed_sp" in capsys.readouterr().out
    record = json.loads((run / ROBUST_SCORE_FILE).read_text())
    assert set(record["scores"]) == {"protocol", "perturbed", "protocol_sp", "perturbed_sp"}
    # The extra policy is what gets scored: Meta-World's expert as an evaluation policy solves reach in every episode
    # where the composed policy, barely trained, does not.
    long_episodes = dataclasses.replace(trained.config, max_episode_steps=150)
    expert = ScriptedPolicy("reach-v3")
    trained.agent.evaluation_policies = lambda: {"expert": lambda obs: expert.act(obs, deterministic=True)}
    scored = evaluation.robust_scores(long_episodes, trained.agent, episodes=2)
    assert scored["protocol_expert"].tolist() == scored["perturbed_expert"].tolist() == [1.0]
    assert scored["protocol"].tolist() == [0.0]
