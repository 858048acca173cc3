import json
import re
from pathlib import Path

import numpy as np
import pytest

from tsac_lite.experiments import results
from tsac_lite.experiments import study as study_lib
from tsac_lite.experiments.results import at_step, best, mean_and_stderr, paper_results, smooth
from tsac_lite.run.checkpoint import MetricsLog

PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "tsac.tex"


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


@pytest.mark.skipif(not PAPER.exists(), reason="the paper's source is not beside this checkout")
def test_paper_results_match_the_tables_in_the_latex_source():
    tex = PAPER.read_text()
    cells = {}
    for row in re.findall(r"^\s*(?:\\textbf\{)?([A-Za-z\- ]+?)(?:\(ours\))?\}?\s*&(.+?)\\\\", tex, re.M):
        name = row[0].strip().replace("Soft Mod", "Soft-Mod")
        numbers = re.findall(r"([0-9.]+) \$\\pm\$ ([0-9.]+)", row[1])
        if numbers:
            cells.setdefault(name, []).append([(float(m), float(s)) for m, s in numbers])
    ours = paper_results()
    assert len(ours) == 10 + 15 + 12
    tables = {"I": 0, "II": 1, "III": 2}
    for r in ours:  # Table III has no PCGrad row, so each method's rows come in table order
        row = cells[r["method"]][tables[r["table"]]]
        if r["table"] == "I":
            column = {"MT10": 0, "MT50": 1}[r["benchmark"]]
        else:
            column = {"0.8M": 0, "1M": 1, "best": 2}[r["checkpoint"]]
        assert row[column] == (float(r["mean"]), float(r["stderr"])), r


def _write_run(folder, benchmark, method, seed, steps, success, tasks=("reach-v3", "push-v3")):
    """A metrics.csv as training writes it: per-task columns and their mean."""
    log = MetricsLog(folder / benchmark / method / f"seed{seed}" / "metrics.csv")
    log.path.parent.mkdir(parents=True)
    for step, per_task in zip(steps, success):
        row = {"env_steps": step, "eval_success": float(np.mean(per_task))}
        row.update({f"eval_success/{t}": float(s) for t, s in zip(tasks, per_task)})
        log.append(row)


def test_load_curves_cuts_seeds_to_their_common_evaluations(tmp_path):
    _write_run(tmp_path, "MT10", "tsac", 1, [10, 20, 30], [(0, 1), (1, 1), (1, 0)])
    _write_run(tmp_path, "MT10", "tsac", 2, [10, 20], [(0, 0), (0, 1)])  # still training
    _write_run(tmp_path, "MT10", "mtsac", 1, [10], [(1, 0)])
    curves = results.load_curves(tmp_path)
    assert set(curves) == {("tsac", "MT10"), ("mtsac", "MT10")}
    c = curves["tsac", "MT10"]
    assert c.seeds == [1, 2] and c.label == "TSAC" and c.tasks == ["reach-v3", "push-v3"]
    np.testing.assert_array_equal(c.steps, [10, 20])
    np.testing.assert_allclose(c.success, [[0.5, 1.0], [0.0, 0.5]])
    np.testing.assert_allclose(c.per_task[:, 1, :], [[1, 1], [0, 1]])  # (seed, evaluation, task)
    np.testing.assert_allclose(results.task_success(c), [[1, 1], [0, 1]])
    np.testing.assert_allclose(results.task_success(c, step=15), [[0, 1], [0, 0]])
    with pytest.raises(FileNotFoundError, match="no <benchmark>/<method>/seed<k>/metrics.csv"):
        results.load_curves(tmp_path / "empty")


def test_seeds_are_read_on_the_evaluations_they_share(tmp_path):
    """Seed 1 trained to 50 steps, evaluated every 20 and at its last step, then on to 80: its rows are 20, 40, 50,
    60, 80. Seed 2 trained to 80 at once: 20, 40, 60, 80. The group is read at the steps both have."""
    grown, straight = [20, 40, 50, 60, 80], [20, 40, 60, 80]
    _write_run(tmp_path, "MT10", "tsac", 1, grown, [(0, 0), (0, 1), (1, 1), (1, 0), (1, 1)])
    _write_run(tmp_path, "MT10", "tsac", 2, straight, [(0, 0), (0, 0), (1, 1), (1, 1)])
    for seed in (1, 2):
        _write_config(tmp_path, "MT10", "tsac", seed, algo="tsac", eval_every=20)
    c = results.load_curves(tmp_path)["tsac", "MT10"]
    np.testing.assert_array_equal(c.steps, [20, 40, 60, 80])
    np.testing.assert_allclose(c.success, [[0.0, 0.5, 0.5, 1.0], [0.0, 0.0, 1.0, 1.0]])
    np.testing.assert_allclose(c.per_task[0, 2], [1, 0])  # seed 1 at 60, not its row at 50
    (ref,) = results.committed_references("MT10", {tmp_path.name: ["tsac"]}, root=tmp_path.parent)
    np.testing.assert_allclose(ref.column("eval_success")[1], c.success)  # a reference's columns on those steps
    # The seed mean over the shared steps is 0, 0.25, 0.75, 1: it reaches 0.8 at 80. Row by row it would be 1 at the
    # third rows, seed 1's 50 beside seed 2's 60.
    assert results.variant_table(tmp_path, steps=80)[0]["first_0.8"] == 80
    # Runs evaluated every 20 beside every 30 are not one group's seeds.
    _write_run(tmp_path, "MT10", "care", 1, [20, 40, 60], [(0, 0)] * 3)
    _write_run(tmp_path, "MT10", "care", 2, [30, 60], [(0, 0)] * 2)
    _write_config(tmp_path, "MT10", "care", 1, algo="care", eval_every=20)
    _write_config(tmp_path, "MT10", "care", 2, algo="care", eval_every=30)
    with pytest.raises(ValueError, match="seed 1 every 20, seed 2 every 30.*must share eval_every"):
        results.load_curves(tmp_path)
    _write_run(tmp_path / "apart", "MT10", "care", 1, [20], [(0, 0)])
    _write_run(tmp_path / "apart", "MT10", "care", 2, [30], [(0, 0)])
    with pytest.raises(ValueError, match="share no evaluation step"):
        results.load_curves(tmp_path / "apart")


def test_table_reads_smoothed_means_at_the_papers_checkpoints_by_hand(tmp_path):
    steps = [50_000, 100_000, 150_000, 200_000]
    _write_run(tmp_path, "MT10", "tsac", 1, steps, [(0.0, 0.0), (0.2, 0.2), (0.6, 0.6), (0.4, 0.4)])
    _write_run(tmp_path, "MT10", "tsac", 2, steps, [(0.2, 0.2), (0.4, 0.4), (0.2, 0.2), (0.8, 0.8)])
    curves = results.load_curves(tmp_path)
    rows = {r["checkpoint"]: r for r in results.table(curves, ("150k", "0.8M", "final", "best", 120_000), window=2)}
    # window 2: seed 1 -> 0, 0.1, 0.4, 0.5; seed 2 -> 0.2, 0.3, 0.3, 0.5; mean 0.1, 0.2, 0.35, 0.5
    assert rows["150k"]["mean"] == pytest.approx(0.35) and rows["150k"]["step"] == 150_000
    assert rows["150k"]["stderr"] == pytest.approx(np.std([0.4, 0.3], ddof=1) / np.sqrt(2))
    assert rows["120000"]["mean"] == pytest.approx(0.2) and rows["120000"]["step"] == 100_000
    assert rows["final"]["mean"] == pytest.approx(0.5) and rows["final"]["stderr"] == pytest.approx(0.0)
    assert rows["best"]["mean"] == pytest.approx(0.5) and rows["best"]["step"] == 200_000
    assert not rows["0.8M"]["reached"] and np.isnan(rows["0.8M"]["mean"])
    assert rows["150k"]["method"] == "TSAC" and rows["150k"]["seeds"] == 2
    # Beside the paper: our TSAC MT10 150k cell is filled, every other cell of Table I is not.
    beside = results.beside_paper(curves, "I", window=2)
    filled = [r for r in beside if not np.isnan(r["ours_mean"])]
    assert [(r["method"], r["benchmark"]) for r in filled] == [("TSAC", "MT10")]
    assert filled[0]["ours_mean"] == pytest.approx(0.35) and filled[0]["paper_mean"] == 0.39
    assert filled[0]["ours_seeds"] == 2 and len(beside) == 10
    text = results.format_table(filled, {"method": "m", "paper_mean": "paper", "ours_mean": "ours"})
    assert "0.390 ± 0.115" in text and "0.350 ± 0.050" in text
    # A 200k run fills no cell of Table II: not 0.8M, not 1M, and not "best", whose horizon is 1M.
    assert all(np.isnan(r["ours_mean"]) for r in results.beside_paper(curves, "II", window=2))
    with pytest.raises(ValueError, match="table 'IV' is not in"):
        results.beside_paper({}, "IV")


def test_best_beside_the_paper_stops_at_the_tables_horizon(tmp_path):
    steps = [500_000, 800_000, 1_000_000, 1_200_000]
    _write_run(tmp_path, "MT10", "mtsac", 1, steps, [(0.2, 0.2), (0.6, 0.6), (0.4, 0.4), (1.0, 1.0)])
    rows = {r["checkpoint"]: r for r in results.beside_paper(results.load_curves(tmp_path), "II", window=1)
            if r["method"] == "MT-SAC"}
    assert rows["0.8M"]["ours_mean"] == pytest.approx(0.6) and rows["1M"]["ours_mean"] == pytest.approx(0.4)
    assert rows["best"]["ours_mean"] == pytest.approx(0.6)  # not the 1.0 reached after 1M


def test_aggregate_metrics_and_probability_of_improvement_by_hand(tmp_path):
    tasks = ("a-v3", "b-v3", "c-v3", "d-v3")
    _write_run(tmp_path, "MT10", "tsac", 1, [10], [(0.0, 0.1, 0.2, 0.3)], tasks)
    _write_run(tmp_path, "MT10", "tsac", 2, [10], [(0.4, 0.5, 0.6, 1.0)], tasks)
    _write_run(tmp_path, "MT10", "mtsac", 1, [10], [(0.0, 0.0, 0.0, 0.0)], tasks)
    _write_run(tmp_path, "MT10", "mtsac", 2, [10], [(0.0, 0.0, 0.0, 0.0)], tasks)
    curves = results.load_curves(tmp_path)
    rows = {(r["method"], r["metric"]): r for r in results.aggregate_metrics(curves, reps=200)}
    # 8 scores sorted: 0 .1 .2 .3 .4 .5 .6 1; the IQM is the mean of the middle four, the median (.3 + .4) / 2
    assert rows["TSAC", "IQM"]["value"] == pytest.approx(0.35)
    assert rows["TSAC", "mean"]["value"] == pytest.approx(3.1 / 8)
    assert rows["TSAC", "median"]["value"] == pytest.approx(0.35)
    for r in rows.values():
        assert r["low"] <= r["value"] <= r["high"] and (r["runs"], r["tasks"]) == (2, 4)
    assert rows["MT-SAC", "mean"]["high"] == 0.0
    better = results.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=200)
    # TSAC's score beats MT-SAC's on every task but "a", where seed 1 ties (0 vs 0, counted 1/2): (4 - 1/4) / 4
    assert better["value"] == pytest.approx((3 + 0.75) / 4)
    worse = results.probability_of_improvement(curves["mtsac", "MT10"], curves["tsac", "MT10"], reps=200)
    assert worse["value"] == pytest.approx(1 - better["value"])


def test_improvement_is_rliables_probability_of_improvement_and_counts_ties_half():
    from rliable import metrics as rly_metrics

    # By hand: task 1, x (1, 0) against y (0, 0): pairs 1>0, 1>0, 0=0, 0=0 -> (2 + 2 / 2) / 4 = 0.75; task 2, x (0, 0)
    # against y (1, 1): 0. Over the two tasks: 0.375.
    x, y = np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 1.0], [0.0, 1.0]])
    assert results.improvement(x, y) == pytest.approx(0.375)
    rng = np.random.default_rng(4)
    for n, m in ((3, 3), (2, 5)):
        a, b = rng.integers(0, 6, (n, 10)) / 5, rng.integers(0, 6, (m, 10)) / 5  # last-5 means: ties are common
        assert results.improvement(a, b) == pytest.approx(rly_metrics.probability_of_improvement(a, b))
    batched = results.improvement(np.stack([x, y]), np.stack([y, x]))  # replicates along a leading axis
    np.testing.assert_allclose(batched, [0.375, 0.625])


def test_the_interval_of_p_improvement_resamples_whole_seeds(tmp_path):
    """One seed good on every task, one bad on every task: a resample of whole seeds can draw the bad one twice (P = 0)
    or the good one twice (P = 1), so the interval runs from 0 to 1; drawing each task's seed apart, as rliable's
    stratified bootstrap does, would almost never put the bad seed on all three tasks at once."""
    tasks = ("a-v3", "b-v3", "c-v3")
    _write_run(tmp_path, "MT10", "tsac", 1, [10], [(1.0, 1.0, 1.0)], tasks)
    _write_run(tmp_path, "MT10", "tsac", 2, [10], [(0.0, 0.0, 0.0)], tasks)
    for seed in (1, 2):
        _write_run(tmp_path, "MT10", "mtsac", seed, [10], [(0.5, 0.5, 0.5)], tasks)
    curves = results.load_curves(tmp_path)
    p = results.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=400, seed=1)
    assert (p["value"], p["low"], p["high"]) == (0.5, 0.0, 1.0)
    again = results.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=400, seed=1)
    assert again == p  # seeded: the same interval every time


def test_task_success_over_the_last_evaluations_and_aggregates_per_group(tmp_path):
    tasks = ("a-v3", "b-v3")
    _write_run(tmp_path, "MT10", "tsac", 1, [10, 20, 30], [(0.0, 1.0), (1.0, 1.0), (1.0, 0.0)], tasks)
    _write_run(tmp_path, "MT10", "tsac", 2, [10, 20, 30], [(0.0, 0.0), (0.0, 1.0), (1.0, 1.0)], tasks)
    _write_run(tmp_path, "MT10", "mtsac", 1, [10, 20, 30], [(0.0, 0.0)] * 3, tasks)
    _write_run(tmp_path, "MT10", "mtsac", 2, [10, 20, 30], [(1.0, 0.0)] * 3, tasks)
    curves = results.load_curves(tmp_path)
    tsac = curves["tsac", "MT10"]
    np.testing.assert_allclose(results.task_success(tsac, 30, last=2), [[1.0, 0.5], [0.5, 1.0]])
    np.testing.assert_allclose(results.task_success(tsac, 20, last=5), [[0.5, 1.0], [0.0, 0.5]])  # only two so far
    with pytest.raises(ValueError, match="last=0"):
        results.task_success(tsac, last=0)
    # A group's interval is its own: the same alone as beside another group.
    alone = results.aggregate_metrics({("tsac", "MT10"): tsac}, reps=100, last=2)
    beside = [r for r in results.aggregate_metrics(curves, reps=100, last=2) if r["method"] == "TSAC"]
    assert alone == beside
    assert {r["metric"]: r["value"] for r in alone}["mean"] == pytest.approx(0.75)


def test_aggregates_compare_groups_at_their_common_step_and_cells_need_an_exact_evaluation(tmp_path):
    tasks = ("a-v3", "b-v3")
    _write_run(tmp_path, "MT10", "tsac", 1, [10, 20], [(0.0, 0.0), (1.0, 1.0)], tasks)
    _write_run(tmp_path, "MT10", "mtsac", 1, [10], [(0.5, 0.5)], tasks)  # still at step 10
    curves = results.load_curves(tmp_path)
    rows = {(r["method"], r["metric"]): r for r in results.aggregate_metrics(curves, reps=50)}
    assert rows["TSAC", "mean"]["value"] == 0.0 and rows["TSAC", "mean"]["step"] == 10  # not TSAC's 1.0 at 20
    p = results.probability_of_improvement(curves["tsac", "MT10"], curves["mtsac", "MT10"], reps=50)
    assert (p["step"], p["value"]) == (10, 0.0)
    _write_run(tmp_path / "other", "MT10", "care", 1, [10], [(0.5,)], ("c-v3",))
    with pytest.raises(ValueError, match="different tasks"):
        results.probability_of_improvement(curves["tsac", "MT10"], results.load_curves(tmp_path / "other")["care",
                                                                                                           "MT10"])
    # Evaluated at 140k and 160k but not at 150k: Table I's cell stays empty rather than borrow a neighbour.
    _write_run(tmp_path / "off", "MT10", "tsac", 1, [140_000, 160_000], [(0.5, 0.5), (0.5, 0.5)], tasks)
    cell = [r for r in results.beside_paper(results.load_curves(tmp_path / "off"), "I", window=1)
            if (r["method"], r["benchmark"]) == ("TSAC", "MT10")][0]
    assert np.isnan(cell["ours_mean"]) and cell["ours_seeds"] == 0


def test_beside_paper_says_why_a_cell_is_empty(tmp_path):
    _write_run(tmp_path, "MT10", "tsac", 1, [50_000, 100_000], [(0.5, 0.5)] * 2)  # short of Table I's 150k
    _write_run(tmp_path, "MT10", "care", 1, [140_000, 160_000], [(0.5, 0.5)] * 2)  # past 150k, not evaluated there
    _write_run(tmp_path, "MT10", "mtsac", 1, [150_000], [(0.5, 0.5)])
    rows = {(r["method"], r["benchmark"]): r for r in results.beside_paper(results.load_curves(tmp_path), "I", 1)}
    assert rows["TSAC", "MT10"]["ours_missing"] == "not reached"
    assert rows["CARE", "MT10"]["ours_missing"] == "not evaluated at 150k"
    assert rows["MT-SAC", "MT10"]["ours_missing"] == "" and rows["MT-SAC", "MT10"]["ours_mean"] == 0.5
    assert rows["TSAC", "MT50"]["ours_missing"] == "not run"
    assert all(np.isnan(r["ours_mean"]) == bool(r["ours_missing"]) for r in rows.values())


def test_variant_table_by_hand(tmp_path):
    def run(method, seed, success, extra=None):
        log = MetricsLog(tmp_path / "reach-v3" / method / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for i, s in enumerate(success):
            log.append({"env_steps": 10 * (i + 1), "eval_success": s, **(extra or {})})

    run("tsac", 1, [0.2, 0.9, 0.4], {"delta_det_abs": 0.3})
    run("tsac", 2, [0.0, 0.7, 0.6], {"delta_det_abs": 0.1})
    run("tsac", 3, [0.5])  # still training: left out and counted
    run("mtsac", 1, [0.8, 1.0, 1.0])
    rows = {r["method"]: r for r in results.variant_table(tmp_path, steps=30, diagnostics=("delta_det_abs",))}
    t = rows["tsac"]
    assert (t["seeds"], t["short_runs"]) == (2, 1)
    assert t["best_mean"] == pytest.approx(0.8) and t["best_stderr"] == pytest.approx(0.1)  # bests 0.9, 0.7
    assert t["final_mean"] == pytest.approx(0.5) and t["final_stderr"] == pytest.approx(0.1)  # finals 0.4, 0.6
    assert t["first_0.8"] == 20 and t["delta_det_abs"] == pytest.approx(0.2)  # seed means 0.1, 0.8, 0.5
    assert t["late_mean"] == pytest.approx(0.5)  # the last third (step 30 > 20): 0.4 and 0.6
    assert t["late_by_seed"] == pytest.approx({1: 0.4, 2: 0.6})
    m = rows["mtsac"]
    assert m["first_0.8"] == 10 and np.isnan(m["best_stderr"]) and np.isnan(m["delta_det_abs"])  # one seed
    columns = {"method": "method", "best_mean": "best", "first_0.8": "first >= 0.8"}
    text = results.format_table(list(rows.values()), columns)
    assert "0.800 ± 0.100" in text and "1.000 ±" not in text  # one seed prints its mean alone
    md = results.format_table(list(rows.values()), columns, markdown=True, digits=2).splitlines()
    assert md[:2] == ["| method | best | first >= 0.8 |", "|---|---|---|"]
    assert md[2:] == ["| mtsac | 1.00 | 10 |", "| tsac | 0.80 ± 0.10 | 20 |"]


def test_plot_variants_draws_a_bar_per_method_a_dot_per_seed_and_the_references(tmp_path):
    import matplotlib
    import matplotlib.collections

    matplotlib.use("Agg")
    from tsac_lite.experiments import plotting

    def run(method, seed, success):
        log = MetricsLog(tmp_path / "reach-v3" / method / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for i, s in enumerate(success):
            log.append({"env_steps": 10 * (i + 1), "eval_success": s})

    for seed, late in ((1, 1.0), (2, 0.5)):
        run("mtsac", seed, [0.0, 0.0, late])
    run("tsac", 1, [0.0, 0.0, 0.0])
    rows = results.variant_table(tmp_path, steps=30)
    fig = plotting.plot_variants(rows, labels={"mtsac": "MT-SAC"})
    ax = fig.axes[0]
    assert sorted(t.get_text() for t in ax.get_yticklabels()) == ["MT-SAC (n=2)", "tsac (n=1)"]
    assert [round(b.get_width(), 6) for b in ax.patches] == [0.75, 0.0]  # the late means, in row order
    dots = sorted(float(x) for coll in ax.collections if isinstance(coll, matplotlib.collections.PathCollection)
                  for x, _ in coll.get_offsets())
    assert dots == [0.0, 0.5, 1.0]  # one dot per seed
    assert sorted(line.get_label() for line in ax.get_lines() if line.get_linestyle() == "--") == [
        "MT-SAC: 0.75", "tsac: 0.00"]


def _write_config(folder, benchmark, method, seed, **fields):
    (folder / benchmark / method / f"seed{seed}" / "config.json").write_text(json.dumps(fields))


def test_mtsac_labels_tell_the_task_id_apart_and_only_mtrls_fills_the_papers_cell(tmp_path):
    steps = [150_000]
    for method, one_hot in (("mtsac", False), ("mtsac-one-hot", True), ("wide-mtsac", True)):
        _write_run(tmp_path, "MT10", method, 1, steps, [(0.5, 0.5)])
        _write_config(tmp_path, "MT10", method, 1, algo="mtsac", one_hot_input=one_hot)
    curves = results.load_curves(tmp_path)
    assert curves["mtsac", "MT10"].label == "MT-SAC, no task id, as in mtrl"
    assert curves["mtsac", "MT10"].paper_method == "MT-SAC"
    # The Table I study's one-hot MT-SAC is named by what it trained, and fills no paper cell.
    assert curves["mtsac-one-hot", "MT10"].label == "MT-SAC with one-hot task id"
    assert curves["mtsac-one-hot", "MT10"].paper_method is None
    # A study's own method name: not a paper method, so named as the study names it, and no paper cell.
    assert curves["wide-mtsac", "MT10"].label == "wide-mtsac"
    assert curves["wide-mtsac", "MT10"].paper_method is None
    filled = [r for r in results.beside_paper(curves, "I", window=1) if not np.isnan(r["ours_mean"])]
    assert [(r["method"], r["ours_mean"]) for r in filled] == [("MT-SAC", 0.5)]
    # Under a paper method's name, one-hot MT-SAC runs say so and fill no paper cell.
    _write_config(tmp_path, "MT10", "mtsac", 1, algo="mtsac", one_hot_input=True)
    c = results.load_curves(tmp_path)["mtsac", "MT10"]
    assert c.label == "MT-SAC with one-hot task id" and c.paper_method is None


def _table1_runs(folder, steps, tsac, care, mtsac, seeds=(1, 2, 3)):
    """Per-task success (two tasks) at every step for each method, the same for every seed."""
    for seed in seeds:
        for method, per_task in (("tsac", tsac), ("care", care), ("mtsac", mtsac)):
            _write_run(folder, "MT10", method, seed, steps, [per_task] * len(steps))


def test_table1_cells_read_150k_and_the_last_evaluations_so_far(tmp_path):
    steps = [3_000 * k for k in range(1, 8)]  # 21k of 150k
    _write_run(tmp_path, "MT10", "tsac", 1, steps, [(0, 0), (0, 0), (1, 0), (1, 1), (0, 1), (1, 1), (1, 1)])
    _write_run(tmp_path, "MT10", "tsac", 2, steps[:6], [(0, 0)] * 6)
    _write_run(tmp_path, "MT10", "care", 1, steps, [(0, 0)] * 7)
    rows = {r["paper_method"]: r for r in results.table1_cells(results.load_curves(tmp_path), last=3)}
    tsac = rows["TSAC"]
    assert not tsac["reached"] and np.isnan(tsac["at_150k_mean"]) and tsac["step"] == 18_000 and tsac["seeds"] == 2
    # last 3 evaluations up to 18k: seed 1 -> (1, 0.5, 1) mean 5/6, seed 2 -> 0; over seeds 5/12 +- 5/12
    assert tsac["last_mean"] == pytest.approx(5 / 12) and tsac["last_stderr"] == pytest.approx(5 / 12)
    assert tsac["paper_mean"] == 0.39 and rows["CARE"]["paper_mean"] == 0.26
    outcome = results.table1_outcome(results.load_curves(tmp_path), reps=200)
    assert outcome["outcome"] == "not yet" and "MT-SAC" in outcome["text"]


@pytest.mark.parametrize("tsac, care, mtsac, expected", [
    ((1, 1), (0, 0), (0, 0), "confirms"),
    ((0, 0), (1, 1), (0, 0), "contradicts"),
    ((1, 1), (0, 0), (1, 1), "partly confirms"),
    ((0.5, 0.5), (0.5, 0.5), (0.5, 0.5), "neither confirms nor contradicts"),
])
def test_table1_outcome_at_150k(tmp_path, tsac, care, mtsac, expected):
    steps = [145_000, 150_000]
    _table1_runs(tmp_path, steps, tsac, care, mtsac)
    curves = results.load_curves(tmp_path)
    outcome = results.table1_outcome(curves, reps=200)
    assert outcome["outcome"] == expected, outcome["text"]
    assert outcome["text"].startswith(f"{expected} Table I's ordering") and len(outcome["comparisons"]) == 2
    assert f"TSAC {np.mean(tsac):.2f} (paper 0.390)" in outcome["text"]
    rows = results.table1_cells(curves, last=2)
    assert [r["paper_method"] for r in rows] == ["TSAC", "CARE", "MT-SAC"]
    assert all(r["reached"] and r["step"] == 150_000 for r in rows)
    assert rows[0]["at_150k_mean"] == pytest.approx(np.mean(tsac))


def test_table1_cells_at_150k_is_the_single_evaluation_there(tmp_path):
    """At 150k: the evaluation at 150k, unsmoothed; beside it the mean of the last evaluations up to 150k."""
    steps = [138_000, 141_000, 144_000, 147_000, 150_000, 153_000]
    for seed, at_150k in ((1, (1, 1)), (2, (1, 0))):
        _write_run(tmp_path, "MT10", "tsac", seed, steps, [(0, 0)] * 4 + [at_150k, (0, 0)])
    rows = results.table1_cells(results.load_curves(tmp_path), last=5)
    # seed 1: 1.0 at 150k, seed 2: 0.5 -> 0.75 +- 0.25; the last five up to 150k: 0.2 and 0.1 -> 0.15 +- 0.05
    assert rows[0]["at_150k_mean"] == pytest.approx(0.75) and rows[0]["at_150k_stderr"] == pytest.approx(0.25)
    assert rows[0]["last_mean"] == pytest.approx(0.15) and rows[0]["last_stderr"] == pytest.approx(0.05)
    assert rows[0]["step"] == 150_000 and rows[0]["reached"]


def test_a_growing_study_is_read_from_its_seeds_at_150k_and_each_run_on_its_own(tmp_path):
    """A seed just started does not cut back a finished one: ``reached`` reads the finished seeds, ``run_curves`` the
    others, each as far as it has come; one seed at 150k per method states nothing, and prints no error or interval."""
    study = study_lib.Study("t1", {"tsac": {"algo": "tsac-care"}, "care": {"algo": "care"}, "mtsac": {"algo": "mtsac"}},
                            ["MT10"], [1, 2], 150_000)
    (tmp_path / study_lib.STUDY_FILE).write_text(json.dumps(study.to_dict()))
    done = [3_000 * k for k in range(1, 51)]  # 3k to 150k
    for method, per_task in (("tsac", (1, 1)), ("care", (1, 0)), ("mtsac", (0, 0))):
        _write_run(tmp_path, "MT10", method, 1, done, [per_task] * len(done))
    _write_run(tmp_path, "MT10", "care", 2, [3_000, 6_000], [(0, 0), (0, 1)])
    finished = results.load_curves(tmp_path, reached=150_000)
    assert {k: c.seeds for k, c in finished.items()} == {("tsac", "MT10"): [1], ("care", "MT10"): [1],
                                                        ("mtsac", "MT10"): [1]}
    assert int(finished["care", "MT10"].steps[-1]) == 150_000  # not cut back to seed 2's 6,000
    assert int(results.load_curves(tmp_path)["care", "MT10"].steps[-1]) == 6_000  # all seeds: their common steps
    furthest = results.load_curves(tmp_path, furthest=True)["care", "MT10"]
    assert furthest.seeds == [1] and int(furthest.steps[-1]) == 150_000
    # A short run is drawn over the longest curve a growing study has.
    (ref,) = results.committed_references("MT10", {tmp_path.name: ["care"]}, root=tmp_path.parent)
    assert ref.curves.seeds == [1] and int(ref.curves.steps[-1]) == 150_000
    training = results.run_curves(tmp_path, short_of=150_000)
    assert [(c.method, c.seeds, c.steps.tolist()) for c in training] == [("care", [2], [3_000, 6_000])]
    assert len(results.run_curves(tmp_path)) == 4
    rows = {r["paper_method"]: r for r in results.table1_cells(finished, planned=2)}
    assert rows["CARE"]["at_150k_mean"] == 0.5 and np.isnan(rows["CARE"]["at_150k_stderr"])
    assert rows["CARE"]["seeds_of"] == "1 of 2"
    outcome = results.table1_outcome(finished, planned=2, reps=50)
    assert outcome["outcome"] == "not yet"
    assert "TSAC 1 of 2; CARE 1 of 2; MT-SAC 1 of 2" in outcome["text"]
    # One run a side: P(X > Y) over tasks is still defined, its bootstrap interval is not.
    p = results.probability_of_improvement(finished["tsac", "MT10"], finished["care", "MT10"], step=150_000, reps=50)
    assert p["value"] == 0.75 and np.isnan(p["low"]) and np.isnan(p["high"])
    aggregate = results.aggregate_metrics(finished, step=150_000, reps=50)
    assert all(np.isnan(r["low"]) and np.isnan(r["high"]) for r in aggregate)
    progress = {r["run"]: r for r in results.progress_table(tmp_path, last=2)}
    assert list(progress) == ["MT10/tsac/seed1", "MT10/care/seed1", "MT10/mtsac/seed1", "MT10/tsac/seed2",
                              "MT10/care/seed2", "MT10/mtsac/seed2"]
    assert (progress["MT10/care/seed1"]["state"], progress["MT10/care/seed1"]["steps"]) == ("complete", 150_000)
    assert (progress["MT10/care/seed2"]["state"], progress["MT10/care/seed2"]["steps"]) == ("partial", 6_000)
    assert progress["MT10/care/seed2"]["last_eval"] == 0.5 and progress["MT10/care/seed2"]["last"] == 0.25
    assert progress["MT10/tsac/seed2"]["state"] == "not started" and np.isnan(progress["MT10/tsac/seed2"]["last"])


def test_progress_and_provenance_tell_finished_stopped_and_cut_off_sessions_apart(tmp_path):
    """A run evaluated to its horizon whose last session never finished (killed between its last row and its final
    checkpoint) is resumed, so it is partial, as RunDir.state has it; a session stopped on request says so."""
    from tsac_lite.run.config import to_dict
    from tsac_lite.run.rundir import RunDir

    study = study_lib.Study("p", {"mtsac": {"algo": "mtsac"}}, ["reach-v3"], [1, 2, 3, 4, 5], 3_000)
    (tmp_path / study_lib.STUDY_FILE).write_text(json.dumps(study.to_dict()))
    specs = {spec.seed: spec for spec in study_lib.plan(study)}
    session = {"commit": "abc", "machine": "m", "started": "t0"}
    ends = {1: {"finished": "t1", "to_step": 3_000}, 2: {}, 3: {"stopped": "t3", "to_step": 2_000}, 4: None}
    for seed, end in ends.items():
        steps = [1_500] if seed == 3 else [1_500, 3_000]
        _write_run(tmp_path, "reach-v3", "mtsac", seed, steps, [(0.5, 0.5)] * len(steps))
        (tmp_path / specs[seed].path / "config.json").write_text(json.dumps(to_dict(specs[seed].config)))
        if end is not None:  # seed 4 was trained outside a study: no sessions on record
            RunDir(tmp_path / specs[seed].path).record_session([{**session, **end}])
    progress = {r["run"]: r["state"] for r in results.progress_table(tmp_path)}
    assert list(progress.values()) == ["complete", "partial", "partial", "complete", "not started"]
    for spec in specs.values():
        state = RunDir(tmp_path / spec.path).state(spec.config)
        assert progress[str(spec.path)] == {"new": "not started"}.get(state, state)
    ended = {r["run"]: r["finished"] for r in results.provenance_table(tmp_path)}
    assert ended == {"reach-v3/mtsac/seed1": "t1", "reach-v3/mtsac/seed2": "running or killed",
                     "reach-v3/mtsac/seed3": "stopped at step 2,000, t3", "reach-v3/mtsac/seed4": ""}


def test_table1_outcome_reads_the_last_five_evaluations_and_the_same_seeds(tmp_path):
    """The outcome scores each seed by its mean over the last five evaluations to 150k, as the cell beside the
    paper's does: a TSAC that solves both tasks at 150k alone, and nothing before, does not beat a baseline that
    solves one of them at all five."""
    steps = [3_000 * k for k in range(46, 51)]  # 138k to 150k
    for seed in (1, 2, 3):
        _write_run(tmp_path, "MT10", "tsac", seed, steps, [(0, 0)] * 4 + [(1, 1)])
        _write_run(tmp_path, "MT10", "care", seed, steps, [(1, 0)] * 5)
        _write_run(tmp_path, "MT10", "mtsac", seed, steps, [(0, 0)] * 5)
    outcome = results.table1_outcome(results.load_curves(tmp_path), planned=3, reps=200)
    # per task TSAC 0.2 against CARE (1, 0): P = (0 + 1) / 2 = 0.5; against MT-SAC (0, 0): 1
    assert [p["value"] for p in outcome["comparisons"]] == [0.5, 1.0]
    assert outcome["outcome"] == "partly confirms", outcome["text"]
    assert "last 5 evaluations" in outcome["text"] and "3 a side" in outcome["text"]
    # Seeds at 150k that differ between methods are not compared.
    _write_run(tmp_path, "MT10", "tsac", 4, steps, [(1, 1)] * 5)
    shifted = results.load_curves(tmp_path)
    outcome = results.table1_outcome(shifted, planned=3, reps=50)
    assert outcome["outcome"] == "not yet" and "TSAC [1, 2, 3, 4]" in outcome["text"]
    # Trained past 150k but never evaluated there: the cell cannot be read.
    _write_run(tmp_path / "off", "MT10", "tsac", 1, [140_000, 160_000], [(1, 1)] * 2)
    with pytest.raises(ValueError, match="not at 150,000"):
        results.table1_outcome(results.load_curves(tmp_path / "off"), reps=50)


def test_table1_outcome_on_curves_cut_back_by_a_short_seed_says_so(tmp_path):
    """Read without ``reached``, a group's curves end where its shortest seed ends: the seed at 150k is not counted,
    and the text says how to count it."""
    _table1_runs(tmp_path, [3_000 * k for k in range(1, 51)], (1, 1), (0, 0), (0, 0), seeds=(1,))
    _write_run(tmp_path, "MT10", "tsac", 2, [3_000], [(0, 0)])
    cut = results.table1_outcome(results.load_curves(tmp_path), planned=2, reps=50)
    assert cut["outcome"] == "not yet" and "TSAC 0 of 2" in cut["text"]
    assert "TSAC's 2 seeds to 3,000 steps" in cut["text"] and "load_curves(folder, reached=150_000)" in cut["text"]
    read = results.table1_outcome(results.load_curves(tmp_path, reached=150_000), planned=2, reps=50)
    assert "TSAC 1 of 2" in read["text"] and "reached=" not in read["text"]


def test_table1_outcome_needs_two_seeds_at_150k_even_when_one_is_planned(tmp_path):
    _table1_runs(tmp_path, [147_000, 150_000], (1, 1), (0, 0), (0, 0), seeds=(1,))
    outcome = results.table1_outcome(results.load_curves(tmp_path), planned=1, reps=50)
    assert outcome["outcome"] == "not yet" and "TSAC 1 of 2" in outcome["text"]


def test_same_seeds_pairs_two_groups_by_the_seeds_both_have():
    def group(seeds):
        return results.Curves("m", "MT10", list(seeds), np.array([10]), np.array(seeds, float)[:, None],
                              ["x-v3"], np.array(seeds, float)[:, None, None], "mtsac")

    x, y = results.same_seeds(group([1, 2, 3]), group([3, 1]))
    assert x.seeds == y.seeds == [1, 3] and x.success[:, 0].tolist() == [1.0, 3.0] and y.per_task.shape == (2, 1, 1)
    with pytest.raises(ValueError, match="share no seed"):
        results.same_seeds(group([1]), group([2]))


def test_the_gap_reading_scores_each_seed_on_its_window_and_names_the_variants_that_explain(tmp_path):
    """Worked by hand, window 20-30: baseline seeds (1 + 1)/2 = 1.0 and (0.5 + 1)/2 = 0.75: mean 0.875, s.e. 0.125.
    'low': seeds 0.0 and 0.25, mean 0.125, s.e. 0.125; 0.875 - 0.125 = 0.75 > 0.25, it explains. 'same': seeds 1.0
    and 0.5, mean 0.75, s.e. 0.25; 0.125 < 0.375, it does not. 'one': one seed, nothing yet; 'short' stops at 20."""
    base, gap = tmp_path / "table1", tmp_path / "gap"
    _write_run(base, "MT10", "mtsac", 1, [10, 20, 30, 40], [(0, 0), (1, 1), (1, 1), (0, 0)])
    _write_run(base, "MT10", "mtsac", 2, [10, 20, 30, 40], [(0, 0), (0, 1), (1, 1), (1, 1)])
    _write_run(gap, "MT10", "low", 1, [10, 20, 30], [(1, 1), (0, 0), (0, 0)])
    _write_run(gap, "MT10", "low", 2, [10, 20, 30], [(1, 1), (0, 0), (0, 1)])
    _write_run(gap, "MT10", "same", 1, [10, 20, 30], [(0, 0), (1, 1), (1, 1)])
    _write_run(gap, "MT10", "same", 2, [10, 20, 30], [(0, 0), (1, 0), (0, 1)])
    _write_run(gap, "MT10", "one", 1, [10, 20, 30], [(0, 0), (0, 0), (0, 0)])
    _write_run(gap, "MT10", "short", 1, [10, 20], [(0, 0), (0, 0)])
    rows = {r["method"]: r for r in results.gap_reading(gap, base, window=(20, 30))}
    b = rows["baseline (mtsac)"]
    assert (b["seeds"], b["mean"], b["stderr"], b["by_seed"]) == (2, 0.875, 0.125, {1: 1.0, 2: 0.75})
    assert (rows["low"]["mean"], rows["low"]["stderr"], rows["low"]["explains"]) == (0.125, 0.125, True)
    assert (rows["same"]["mean"], rows["same"]["stderr"], rows["same"]["explains"]) == (0.75, 0.25, False)
    assert rows["one"]["seeds"] == 1 and rows["one"]["explains"] is None
    assert rows["short"]["seeds"] == 0 and rows["short"]["explains"] is None and np.isnan(rows["short"]["mean"])
