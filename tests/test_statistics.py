"""Statistics over runs as the paper reports them, worked by hand: smoothing, mean and standard error, checkpoints and
the best point, per-task success, rliable's aggregates and the probability of improvement with its interval."""

import numpy as np
import pytest
from study_folders import write_run

from tsac_lite.experiments import statistics, study_curves, tables
from tsac_lite.experiments.statistics import at_step, best, mean_and_stderr, smooth


def test_smooth_trailing_by_hand():
    np.testing.assert_allclose(smooth(np.array([0.0, 1.0, 0.0, 1.0, 1.0]), window=2), [0.0, 0.5, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(smooth(np.array([[3.0, 0.0, 0.0]]), window=3), [[3.0, 1.5, 1.0]])
    np.testing.assert_allclose(smooth(np.array([2.0, 4.0]), window=1), [2.0, 4.0])
    with pytest.raises(ValueError, match="window=0"):
        smooth(np.ones(3), window=0)


def test_smooth_a_nan_spoils_only_the_windows_that_hold_it():
    """A loss column is NaN at a run's first evaluation: the windows holding it are NaN, every later one its mean."""
    nan = np.nan
    np.testing.assert_allclose(smooth(np.array([nan, 1, 2, 3, 4, 5]), window=2), [nan, nan, 1.5, 2.5, 3.5, 4.5])
    np.testing.assert_allclose(smooth(np.array([[1.0, nan, 2.0, 4.0, 6.0], [0.0, 1.0, 2.0, 3.0, 4.0]]), window=2),
                               [[1.0, nan, nan, 3.0, 5.0], [0.0, 0.5, 1.5, 2.5, 3.5]])  # row by row
    np.testing.assert_allclose(smooth(np.array([1.0, np.inf, 2.0, 3.0]), window=2), [1.0, np.inf, np.inf, 2.5])
    # Every window without a NaN is the plain mean of that window.
    values = np.random.default_rng(0).random((3, 12))
    values[1, 4] = nan
    out = smooth(values, window=3)
    for t in range(12):
        np.testing.assert_allclose(out[:, t], values[:, max(0, t - 2):t + 1].mean(axis=1))


def test_best_passes_over_nan():
    steps = np.array([10, 20, 30])
    b = best(steps, np.array([[np.nan, 0.2, 0.4], [0.4, 0.2, 0.6]]))
    assert (b.step, b.mean) == (30, pytest.approx(0.5))  # the seed mean is NaN at 10: no maximum there
    # Smoothed over 2: NaN, NaN (both windows hold the NaN), then 0.5.
    assert best(steps, smooth(np.array([[np.nan, 0.9, 0.1]]), window=2)).step == 30
    empty = best(steps, np.full((2, 3), np.nan))
    assert np.isnan(empty.mean) and np.isnan(empty.stderr) and empty.step == 30


def test_mean_and_stderr_by_hand():
    mean, se = mean_and_stderr(np.array([[0.2, 1.0], [0.4, 1.0], [0.6, 1.0], [0.8, 1.0]]))
    np.testing.assert_allclose(mean, [0.5, 1.0])
    # std(ddof=1) of 0.2, 0.4, 0.6, 0.8 = sqrt(0.2 / 3); / sqrt(4)
    np.testing.assert_allclose(se, [np.sqrt(0.2 / 3) / 2, 0.0])
    assert np.isnan(mean_and_stderr(np.array([[0.3, 0.7]]))[1]).all()  # one seed: no error to give


def test_at_step_and_best_by_hand():
    steps = np.array([50, 100, 150, 200])
    curves = np.array([[0.0, 0.2, 0.8, 0.4], [0.2, 0.4, 0.6, 0.6]])
    s = at_step(steps, curves, 175)  # the last evaluation at or before 175 is 150
    assert (s.step, s.mean) == (150, pytest.approx(0.7)) and s.stderr == pytest.approx(0.1)
    b = best(steps, curves)
    assert (b.step, b.mean, b.stderr) == (150, pytest.approx(0.7), pytest.approx(0.1))
    with pytest.raises(ValueError, match="no evaluation at or before step 10"):
        at_step(steps, curves, 10)


def test_aggregate_metrics_and_probability_of_improvement_by_hand(tmp_path):
    tasks = ("a-v3", "b-v3", "c-v3", "d-v3")
    write_run(tmp_path, "MT10", "tsac", 1, [10], [(0.0, 0.1, 0.2, 0.3)], tasks)
    write_run(tmp_path, "MT10", "tsac", 2, [10], [(0.4, 0.5, 0.6, 1.0)], tasks)
    write_run(tmp_path, "MT10", "mtsac", 1, [10], [(0.0, 0.0, 0.0, 0.0)], tasks)
    write_run(tmp_path, "MT10", "mtsac", 2, [10], [(0.0, 0.0, 0.0, 0.0)], tasks)
    curves = study_curves.load_curves(tmp_path)
    rows = {(r["method"], r["metric"]): r for r in statistics.aggregate_metrics(curves, reps=200)}
    # 8 scores sorted: 0 .1 .2 .3 .4 .5 .6 1; the IQM is the mean of the middle four, the median (.3 + .4) / 2
    assert rows["TSAC", "IQM"]["value"] == pytest.approx(0.35)
    assert rows["TSAC", "mean"]["value"] == pytest.approx(3.1 / 8)
    assert rows["TSAC", "median"]["value"] == pytest.approx(0.35)
    for r in rows.values():
        assert r["low"] <= r["value"] <= r["high"] and (r["runs"], r["tasks"]) == (2, 4)
    assert rows["MT-SAC", "mean"]["high"] == 0.0
    better = statistics.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=200)
    # TSAC's score beats MT-SAC's on every task but "a", where seed 1 ties (0 vs 0, counted 1/2): (4 - 1/4) / 4
    assert better["value"] == pytest.approx((3 + 0.75) / 4)
    worse = statistics.probability_of_improvement(curves["mtsac", "MT10"], curves["tsac", "MT10"], reps=200)
    assert worse["value"] == pytest.approx(1 - better["value"])


def test_improvement_is_rliables_probability_of_improvement_and_counts_ties_half():
    from rliable import metrics as rly_metrics

    # By hand: task 1, x (1, 0) against y (0, 0): pairs 1>0, 1>0, 0=0, 0=0 -> (2 + 2 / 2) / 4 = 0.75; task 2, x (0, 0)
    # against y (1, 1): 0. Over the two tasks: 0.375.
    x, y = np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 1.0], [0.0, 1.0]])
    assert statistics.improvement(x, y) == pytest.approx(0.375)
    rng = np.random.default_rng(4)
    for n, m in ((3, 3), (2, 5)):
        a, b = rng.integers(0, 6, (n, 10)) / 5, rng.integers(0, 6, (m, 10)) / 5  # last-5 means: ties are common
        assert statistics.improvement(a, b) == pytest.approx(rly_metrics.probability_of_improvement(a, b))
    batched = statistics.improvement(np.stack([x, y]), np.stack([y, x]))  # replicates along a leading axis
    np.testing.assert_allclose(batched, [0.375, 0.625])


def test_the_interval_of_p_improvement_resamples_whole_seeds(tmp_path):
    """One seed good on every task, one bad on every task: a resample of whole seeds can draw the bad one twice (P = 0)
    or the good one twice (P = 1), so the interval runs from 0 to 1; drawing each task's seed apart, as rliable's
    stratified bootstrap does, would almost never put the bad seed on all three tasks at once."""
    tasks = ("a-v3", "b-v3", "c-v3")
    write_run(tmp_path, "MT10", "tsac", 1, [10], [(1.0, 1.0, 1.0)], tasks)
    write_run(tmp_path, "MT10", "tsac", 2, [10], [(0.0, 0.0, 0.0)], tasks)
    for seed in (1, 2):
        write_run(tmp_path, "MT10", "mtsac", seed, [10], [(0.5, 0.5, 0.5)], tasks)
    curves = study_curves.load_curves(tmp_path)
    p = statistics.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=400, seed=1)
    assert (p["value"], p["low"], p["high"]) == (0.5, 0.0, 1.0)
    again = statistics.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=400, seed=1)
    assert again == p  # seeded: the same interval every time


def test_task_success_over_the_last_evaluations_and_aggregates_per_group(tmp_path):
    tasks = ("a-v3", "b-v3")
    write_run(tmp_path, "MT10", "tsac", 1, [10, 20, 30], [(0.0, 1.0), (1.0, 1.0), (1.0, 0.0)], tasks)
    write_run(tmp_path, "MT10", "tsac", 2, [10, 20, 30], [(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)], tasks)
    write_run(tmp_path, "MT10", "mtsac", 1, [10, 20, 30], [(0.0, 0.0)] * 3, tasks)
    write_run(tmp_path, "MT10", "mtsac", 2, [10, 20, 30], [(1.0, 0.0)] * 3, tasks)
    curves = study_curves.load_curves(tmp_path)
    tsac = curves["tsac", "MT10"]
    np.testing.assert_allclose(statistics.task_success(tsac, 30, last=2), [[1.0, 0.5], [0.5, 1.0]])
    np.testing.assert_allclose(statistics.task_success(tsac, 20, last=5), [[0.5, 1.0], [0.0, 0.5]])  # only two so far
    with pytest.raises(ValueError, match="last=0"):
        statistics.task_success(tsac, last=0)
    # A group's interval is its own: the same alone as beside another group.
    alone = statistics.aggregate_metrics({("tsac", "MT10"): tsac}, reps=100, last=2)
    beside = [r for r in statistics.aggregate_metrics(curves, reps=100, last=2) if r["method"] == "TSAC"]
    assert alone == beside
    assert {r["metric"]: r["value"] for r in alone}["mean"] == pytest.approx(0.75)


def test_aggregates_compare_groups_at_their_common_step_and_cells_need_an_exact_evaluation(tmp_path):
    tasks = ("a-v3", "b-v3")
    write_run(tmp_path, "MT10", "tsac", 1, [10, 20], [(0.0, 0.0), (1.0, 1.0)], tasks)
    write_run(tmp_path, "MT10", "mtsac", 1, [10], [(0.5, 0.5)], tasks)  # still at step 10
    curves = study_curves.load_curves(tmp_path)
    rows = {(r["method"], r["metric"]): r for r in statistics.aggregate_metrics(curves, reps=50)}
    assert rows["TSAC", "mean"]["value"] == 0.0 and rows["TSAC", "mean"]["step"] == 10  # not TSAC's 1.0 at 20
    p = statistics.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=50)
    assert (p["step"], p["value"]) == (10, 0.0)
    write_run(tmp_path / "other", "MT10", "care", 1, [10], [(0.5,)], ("c-v3",))
    other = study_curves.load_curves(tmp_path / "other")["care", "MT10"]
    with pytest.raises(ValueError, match="different tasks"):
        statistics.probability_of_improvement(curves["tsac", "MT10"], other)
    # Evaluated at 140k and 160k but not at 150k: Table I's cell stays empty rather than borrow a neighbour.
    write_run(tmp_path / "off", "MT10", "tsac", 1, [140_000, 160_000], [(0.5, 0.5), (0.5, 0.5)], tasks)
    cell = [r for r in tables.beside_paper(study_curves.load_curves(tmp_path / "off"), "I", window=1)
            if (r["method"], r["benchmark"]) == ("TSAC", "MT10")][0]
    assert np.isnan(cell["ours_mean"]) and cell["ours_seeds"] == 0


def test_same_seeds_pairs_two_groups_by_the_seeds_both_have():
    def group(seeds):
        return study_curves.Curves("m", "MT10", list(seeds), np.array([10]), np.array(seeds, float)[:, None],
                              ["x-v3"], np.array(seeds, float)[:, None, None], "mtsac")

    x, y = statistics.same_seeds(group([1, 2, 3]), group([3, 1]))
    assert x.seeds == y.seeds == [1, 3] and x.success[:, 0].tolist() == [1.0, 3.0] and y.per_task.shape == (2, 1, 1)
    with pytest.raises(ValueError, match="share no seed"):
        statistics.same_seeds(group([1]), group([2]))
