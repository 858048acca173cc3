"""A study folder's metrics read into curves: seeds on the evaluations they share, a growing study read from its
seeds at a step and each run on its own, and the labels that name each group of runs."""

import json

import numpy as np
import pytest
from study_folders import write_config, write_run

from tsac_lite.experiments import reference_runs, statistics, study_curves, study_record, tables
from tsac_lite.experiments import study as study_lib


def test_load_curves_cuts_seeds_to_their_common_evaluations(tmp_path):
    write_run(tmp_path, "MT10", "tsac", 1, [10, 20, 30], [(0, 1), (1, 1), (1, 0)])
    write_run(tmp_path, "MT10", "tsac", 2, [10, 20], [(0, 0), (0, 1)])  # still training
    write_run(tmp_path, "MT10", "mtsac", 1, [10], [(1, 0)])
    curves = study_curves.load_curves(tmp_path)
    assert set(curves) == {("tsac", "MT10"), ("mtsac", "MT10")}
    c = curves["tsac", "MT10"]
    assert c.seeds == [1, 2] and c.label == "TSAC" and c.tasks == ["reach-v3", "push-v3"]
    np.testing.assert_array_equal(c.steps, [10, 20])
    np.testing.assert_allclose(c.success, [[0.5, 1.0], [0.0, 0.5]])
    np.testing.assert_allclose(c.per_task[:, 1, :], [[1, 1], [0, 1]])  # (seed, evaluation, task)
    np.testing.assert_allclose(statistics.task_success(c), [[1, 1], [0, 1]])
    np.testing.assert_allclose(statistics.task_success(c, step=15), [[0, 1], [0, 0]])
    with pytest.raises(FileNotFoundError, match="no <benchmark>/<method>/seed<k>/metrics.csv"):
        study_curves.load_curves(tmp_path / "empty")


def test_seeds_are_read_on_the_evaluations_they_share(tmp_path):
    """Seed 1 trained to 50 steps, evaluated every 20 and at its last step, then on to 80: its rows are 20, 40, 50,
    60, 80. Seed 2 trained to 80 at once: 20, 40, 60, 80. The group is read at the steps both have."""
    grown, straight = [20, 40, 50, 60, 80], [20, 40, 60, 80]
    write_run(tmp_path, "MT10", "tsac", 1, grown, [(0, 0), (0, 1), (1, 1), (1, 0), (1, 1)])
    write_run(tmp_path, "MT10", "tsac", 2, straight, [(0, 0), (0, 0), (1, 1), (1, 1)])
    for seed in (1, 2):
        write_config(tmp_path, "MT10", "tsac", seed, algo="tsac", eval_every=20)
    c = study_curves.load_curves(tmp_path)["tsac", "MT10"]
    np.testing.assert_array_equal(c.steps, [20, 40, 60, 80])
    np.testing.assert_allclose(c.success, [[0.0, 0.5, 0.5, 1.0], [0.0, 0.0, 1.0, 1.0]])
    np.testing.assert_allclose(c.per_task[0, 2], [1, 0])  # seed 1 at 60, not its row at 50
    (ref,) = reference_runs.committed_references("MT10", {tmp_path.name: ["tsac"]}, root=tmp_path.parent)
    np.testing.assert_allclose(ref.column("eval_success")[1], c.success)  # a reference's columns on those steps
    # The seed mean over the shared steps is 0, 0.25, 0.75, 1: it reaches 0.8 at 80. Row by row it would be 1 at the
    # third rows, seed 1's 50 beside seed 2's 60.
    assert tables.variant_table(tmp_path, steps=80)[0]["first_0.8"] == 80
    # Runs evaluated every 20 beside every 30 are not one group's seeds.
    write_run(tmp_path, "MT10", "care", 1, [20, 40, 60], [(0, 0)] * 3)
    write_run(tmp_path, "MT10", "care", 2, [30, 60], [(0, 0)] * 2)
    write_config(tmp_path, "MT10", "care", 1, algo="care", eval_every=20)
    write_config(tmp_path, "MT10", "care", 2, algo="care", eval_every=30)
    with pytest.raises(ValueError, match="seed 1 every 20, seed 2 every 30.*must share eval_every"):
        study_curves.load_curves(tmp_path)
    write_run(tmp_path / "apart", "MT10", "care", 1, [20], [(0, 0)])
    write_run(tmp_path / "apart", "MT10", "care", 2, [30], [(0, 0)])
    with pytest.raises(ValueError, match="share no evaluation step"):
        study_curves.load_curves(tmp_path / "apart")


def test_mtsac_labels_tell_the_task_id_apart_and_only_mtrls_fills_the_papers_cell(tmp_path):
    steps = [150_000]
    for method, one_hot in (("mtsac", False), ("mtsac-one-hot", True), ("wide-mtsac", True)):
        write_run(tmp_path, "MT10", method, 1, steps, [(0.5, 0.5)])
        write_config(tmp_path, "MT10", method, 1, algo="mtsac", one_hot_input=one_hot)
    curves = study_curves.load_curves(tmp_path)
    assert curves["mtsac", "MT10"].label == "MT-SAC, no task id, as in mtrl"
    assert curves["mtsac", "MT10"].paper_method == "MT-SAC"
    # The Table I study's one-hot MT-SAC is named by what it trained, and fills no paper cell.
    assert curves["mtsac-one-hot", "MT10"].label == "MT-SAC with one-hot task id"
    assert curves["mtsac-one-hot", "MT10"].paper_method is None
    # A study's own method name: not a paper method, so named as the study names it, and no paper cell.
    assert curves["wide-mtsac", "MT10"].label == "wide-mtsac"
    assert curves["wide-mtsac", "MT10"].paper_method is None
    filled = [r for r in tables.beside_paper(curves, "I", window=1) if not np.isnan(r["ours_mean"])]
    assert [(r["method"], r["ours_mean"]) for r in filled] == [("MT-SAC", 0.5)]
    # Under a paper method's name, one-hot MT-SAC runs say so and fill no paper cell.
    write_config(tmp_path, "MT10", "mtsac", 1, algo="mtsac", one_hot_input=True)
    c = study_curves.load_curves(tmp_path)["mtsac", "MT10"]
    assert c.label == "MT-SAC with one-hot task id" and c.paper_method is None


def test_a_growing_study_is_read_from_its_seeds_at_150k_and_each_run_on_its_own(tmp_path):
    """A seed just started does not cut back a finished one: ``reached`` reads the finished seeds, ``run_curves`` the
    others, each as far as it has come; one seed at 150k per method states nothing, and prints no error or interval."""
    study = study_lib.Study("t1", {"tsac": {"algo": "tsac-care"}, "care": {"algo": "care"}, "mtsac": {"algo": "mtsac"}},
                            ["MT10"], [1, 2], 150_000)
    (tmp_path / study_lib.STUDY_FILE).write_text(json.dumps(study.to_dict()))
    done = [3_000 * k for k in range(1, 51)]  # 3k to 150k
    for method, per_task in (("tsac", (1, 1)), ("care", (1, 0)), ("mtsac", (0, 0))):
        write_run(tmp_path, "MT10", method, 1, done, [per_task] * len(done))
    write_run(tmp_path, "MT10", "care", 2, [3_000, 6_000], [(0, 0), (0, 1)])
    finished = study_curves.load_curves(tmp_path, reached=150_000)
    assert {k: c.seeds for k, c in finished.items()} == {("tsac", "MT10"): [1], ("care", "MT10"): [1],
                                                        ("mtsac", "MT10"): [1]}
    assert int(finished["care", "MT10"].steps[-1]) == 150_000  # not cut back to seed 2's 6,000
    assert int(study_curves.load_curves(tmp_path)["care", "MT10"].steps[-1]) == 6_000  # all seeds: their common steps
    furthest = study_curves.load_curves(tmp_path, furthest=True)["care", "MT10"]
    assert furthest.seeds == [1] and int(furthest.steps[-1]) == 150_000
    # A short run is drawn over the longest curve a growing study has.
    (ref,) = reference_runs.committed_references("MT10", {tmp_path.name: ["care"]}, root=tmp_path.parent)
    assert ref.curves.seeds == [1] and int(ref.curves.steps[-1]) == 150_000
    training = study_curves.run_curves(tmp_path, short_of=150_000)
    assert [(c.method, c.seeds, c.steps.tolist()) for c in training] == [("care", [2], [3_000, 6_000])]
    assert len(study_curves.run_curves(tmp_path)) == 4
    rows = {r["paper_method"]: r for r in tables.table1_cells(finished, planned=2)}
    assert rows["CARE"]["at_150k_mean"] == 0.5 and np.isnan(rows["CARE"]["at_150k_stderr"])
    assert rows["CARE"]["seeds_of"] == "1 of 2" and rows["Soft-Mod"]["seeds_of"] == "0 of 2"
    outcome = tables.table1_outcome(finished, planned=2, reps=50)
    assert outcome["outcome"] == "not yet" and outcome["judged"] == []
    assert "TSAC 1 of 2; CARE 1 of 2; MT-SAC 1 of 2; Soft-Mod 0 of 2; PCGrad 0 of 2" in outcome["text"]
    # One run a side: P(X > Y) over tasks is still defined, its bootstrap interval is not.
    p = statistics.probability_of_improvement(finished["tsac", "MT10"], finished["care", "MT10"], step=150_000, reps=50)
    assert p["value"] == 0.75 and np.isnan(p["low"]) and np.isnan(p["high"])
    aggregate = statistics.aggregate_metrics(finished, step=150_000, reps=50)
    assert all(np.isnan(r["low"]) and np.isnan(r["high"]) for r in aggregate)
    progress = {r["run"]: r for r in study_record.progress_table(tmp_path, last=2)}
    assert list(progress) == ["MT10/tsac/seed1", "MT10/care/seed1", "MT10/mtsac/seed1", "MT10/tsac/seed2",
                              "MT10/care/seed2", "MT10/mtsac/seed2"]
    assert (progress["MT10/care/seed1"]["state"], progress["MT10/care/seed1"]["steps"]) == ("complete", 150_000)
    assert (progress["MT10/care/seed2"]["state"], progress["MT10/care/seed2"]["steps"]) == ("partial", 6_000)
    assert progress["MT10/care/seed2"]["last_eval"] == 0.5 and progress["MT10/care/seed2"]["last"] == 0.25
    assert progress["MT10/tsac/seed2"]["state"] == "not started" and np.isnan(progress["MT10/tsac/seed2"]["last"])
