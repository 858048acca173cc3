"""The tables: the paper's published numbers, our cells beside them, Table I's MT10 cells at CPU scale and its
outcome over five methods, a study's variants, the MT-SAC gap reading and the text of a table."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
from study_folders import write_run

from tsac_lite.experiments import study_curves, tables
from tsac_lite.experiments.catalogue import STUDIES
from tsac_lite.experiments.tables import paper_results
from tsac_lite.run.metrics import MetricsLog

PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "tsac.tex"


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


def test_table_reads_smoothed_means_at_the_papers_checkpoints_by_hand(tmp_path):
    steps = [50_000, 100_000, 150_000, 200_000]
    write_run(tmp_path, "MT10", "tsac", 1, steps, [(0.0, 0.0), (0.2, 0.2), (0.6, 0.6), (0.4, 0.4)])
    write_run(tmp_path, "MT10", "tsac", 2, steps, [(0.2, 0.2), (0.4, 0.4), (0.2, 0.2), (0.8, 0.8)])
    curves = study_curves.load_curves(tmp_path)
    rows = {r["checkpoint"]: r for r in tables.table(curves, ("150k", "0.8M", "final", "best", 120_000), window=2)}
    # window 2: seed 1 -> 0, 0.1, 0.4, 0.5; seed 2 -> 0.2, 0.3, 0.3, 0.5; mean 0.1, 0.2, 0.35, 0.5
    assert rows["150k"]["mean"] == pytest.approx(0.35) and rows["150k"]["step"] == 150_000
    assert rows["150k"]["stderr"] == pytest.approx(np.std([0.4, 0.3], ddof=1) / np.sqrt(2))
    assert rows["120000"]["mean"] == pytest.approx(0.2) and rows["120000"]["step"] == 100_000
    assert rows["final"]["mean"] == pytest.approx(0.5) and rows["final"]["stderr"] == pytest.approx(0.0)
    assert rows["best"]["mean"] == pytest.approx(0.5) and rows["best"]["step"] == 200_000
    assert not rows["0.8M"]["reached"] and np.isnan(rows["0.8M"]["mean"])
    assert rows["150k"]["method"] == "TSAC" and rows["150k"]["seeds"] == 2
    # Beside the paper: our TSAC MT10 150k cell is filled, every other cell of Table I is not.
    beside = tables.beside_paper(curves, "I", window=2)
    filled = [r for r in beside if not np.isnan(r["ours_mean"])]
    assert [(r["method"], r["benchmark"]) for r in filled] == [("TSAC", "MT10")]
    assert filled[0]["ours_mean"] == pytest.approx(0.35) and filled[0]["paper_mean"] == 0.39
    assert filled[0]["ours_seeds"] == 2 and len(beside) == 10
    text = tables.format_table(filled, {"method": "m", "paper_mean": "paper", "ours_mean": "ours"})
    assert "0.390 ± 0.115" in text and "0.350 ± 0.050" in text
    # A 200k run fills no cell of Table II: not 0.8M, not 1M, and not "best", whose horizon is 1M.
    assert all(np.isnan(r["ours_mean"]) for r in tables.beside_paper(curves, "II", window=2))
    with pytest.raises(ValueError, match="table 'IV' is not in"):
        tables.beside_paper({}, "IV")


def test_best_beside_the_paper_stops_at_the_tables_horizon(tmp_path):
    steps = [500_000, 800_000, 1_000_000, 1_200_000]
    write_run(tmp_path, "MT10", "mtsac", 1, steps, [(0.2, 0.2), (0.6, 0.6), (0.4, 0.4), (1.0, 1.0)])
    rows = {r["checkpoint"]: r for r in tables.beside_paper(study_curves.load_curves(tmp_path), "II", window=1)
            if r["method"] == "MT-SAC"}
    assert rows["0.8M"]["ours_mean"] == pytest.approx(0.6) and rows["1M"]["ours_mean"] == pytest.approx(0.4)
    assert rows["best"]["ours_mean"] == pytest.approx(0.6)  # not the 1.0 reached after 1M


def test_beside_paper_says_why_a_cell_is_empty(tmp_path):
    write_run(tmp_path, "MT10", "tsac", 1, [50_000, 100_000], [(0.5, 0.5)] * 2)  # short of Table I's 150k
    write_run(tmp_path, "MT10", "care", 1, [140_000, 160_000], [(0.5, 0.5)] * 2)  # past 150k, not evaluated there
    write_run(tmp_path, "MT10", "mtsac", 1, [150_000], [(0.5, 0.5)])
    rows = {(r["method"], r["benchmark"]): r for r in tables.beside_paper(study_curves.load_curves(tmp_path), "I", 1)}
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
    rows = {r["method"]: r for r in tables.variant_table(tmp_path, steps=30, diagnostics=("delta_det_abs",))}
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
    text = tables.format_table(list(rows.values()), columns)
    assert "0.800 ± 0.100" in text and "1.000 ±" not in text  # one seed prints its mean alone
    md = tables.format_table(list(rows.values()), columns, markdown=True, digits=2).splitlines()
    assert md[:2] == ["| method | best | first >= 0.8 |", "|---|---|---|"]
    assert md[2:] == ["| mtsac | 1.00 | 10 |", "| tsac | 0.80 ± 0.10 | 20 |"]


def _table1_runs(folder, steps, seeds=(1, 2, 3), **per_task):
    """Per-task success (two tasks) at every step for each method of ``per_task`` ({study method: its success}),
    the same for every seed."""
    for seed in seeds:
        for method, success in per_task.items():
            write_run(folder, "MT10", method, seed, steps, [success] * len(steps))


def test_table1_cells_read_150k_and_the_last_evaluations_so_far(tmp_path):
    steps = [3_000 * k for k in range(1, 8)]  # 21k of 150k
    write_run(tmp_path, "MT10", "tsac", 1, steps, [(0, 0), (0, 0), (1, 0), (1, 1), (0, 1), (1, 1), (1, 1)])
    write_run(tmp_path, "MT10", "tsac", 2, steps[:6], [(0, 0)] * 6)
    write_run(tmp_path, "MT10", "care", 1, steps, [(0, 0)] * 7)
    rows = {r["paper_method"]: r for r in tables.table1_cells(study_curves.load_curves(tmp_path), last=3)}
    tsac = rows["TSAC"]
    assert not tsac["reached"] and np.isnan(tsac["at_150k_mean"]) and tsac["step"] == 18_000 and tsac["seeds"] == 2
    # last 3 evaluations up to 18k: seed 1 -> (1, 0.5, 1) mean 5/6, seed 2 -> 0; over seeds 5/12 +- 5/12
    assert tsac["last_mean"] == pytest.approx(5 / 12) and tsac["last_stderr"] == pytest.approx(5 / 12)
    assert tsac["paper_mean"] == 0.39 and rows["CARE"]["paper_mean"] == 0.26
    # Every Table I row is there: a method without runs with the paper's numbers alone.
    assert list(rows) == ["TSAC", "CARE", "MT-SAC", "Soft-Mod", "PCGrad"]
    for method, paper in (("MT-SAC", 0.198), ("Soft-Mod", 0.18), ("PCGrad", 0.276)):
        assert (rows[method]["seeds"], rows[method]["paper_mean"]) == (0, paper)
        assert np.isnan(rows[method]["last_mean"]) and not rows[method]["reached"]
    outcome = tables.table1_outcome(study_curves.load_curves(tmp_path), reps=200)
    assert outcome["outcome"] == "not yet" and (outcome["judged"], outcome["comparisons"]) == ([], [])
    assert outcome["waiting"] == ["TSAC", "CARE", "MT-SAC", "Soft-Mod", "PCGrad"]
    assert "TSAC 0 of 2; CARE 0 of 2; MT-SAC 0 of 2; Soft-Mod 0 of 2; PCGrad 0 of 2" in outcome["text"]


@pytest.mark.parametrize("tsac, care, mtsac, softmod, pcgrad, expected", [
    ((1, 1), (0, 0), (0, 0), (0, 0), (0, 0), "confirms"),
    ((0, 0), (0, 0), (0, 0), (0, 0), (1, 1), "contradicts"),  # PCGrad alone beats TSAC
    ((1, 1), (0, 0), (0, 0), (1, 1), (0, 0), "partly confirms"),  # Soft-Mod level with TSAC, the others beaten
    ((0.5, 0.5), (0.5, 0.5), (0.5, 0.5), (0.5, 0.5), (0.5, 0.5), "neither confirms nor contradicts"),
])
def test_table1_outcome_at_150k_over_all_five_methods(tmp_path, tsac, care, mtsac, softmod, pcgrad, expected):
    steps = [145_000, 150_000]
    _table1_runs(tmp_path, steps, tsac=tsac, care=care, mtsac=mtsac, softmod=softmod, pcgrad=pcgrad)
    curves = study_curves.load_curves(tmp_path)
    outcome = tables.table1_outcome(curves, planned=3, reps=200)
    assert outcome["outcome"] == expected, outcome["text"]
    assert (outcome["judged"], outcome["waiting"]) == (["CARE", "MT-SAC", "Soft-Mod", "PCGrad"], [])
    assert outcome["text"].startswith(
        f"{expected} Table I's ordering (TSAC above CARE, MT-SAC, Soft-Mod and PCGrad) at 150k"), outcome["text"]
    assert [p["y"] for p in outcome["comparisons"]] == ["CARE", "MT-SAC", "Soft-Mod", "PCGrad"]
    assert f"TSAC {np.mean(tsac):.2f} (paper 0.390)" in outcome["text"]
    assert f"Soft-Mod {np.mean(softmod):.2f} (paper 0.180)" in outcome["text"]
    assert f"PCGrad {np.mean(pcgrad):.2f} (paper 0.276)" in outcome["text"]
    rows = tables.table1_cells(curves, last=2, planned=3)
    assert [r["paper_method"] for r in rows] == ["TSAC", "CARE", "MT-SAC", "Soft-Mod", "PCGrad"]
    assert all(r["reached"] and r["step"] == 150_000 and r["seeds_of"] == "3 of 3" for r in rows)
    assert rows[0]["at_150k_mean"] == pytest.approx(np.mean(tsac))
    assert rows[4]["at_150k_mean"] == pytest.approx(np.mean(pcgrad))


def test_table1_outcome_judges_the_baselines_at_150k_and_names_those_waiting(tmp_path):
    """CARE and MT-SAC have their three seeds at 150k; Soft-Mod one of three, PCGrad three at 90k: TSAC is judged
    against CARE and MT-SAC alone, and the text says so before its verdict. A late baseline that gets there joins
    the verdict; one there on other seeds than TSAC's stops it."""
    done, short = [145_000, 150_000], [85_000, 90_000]
    _table1_runs(tmp_path, done, tsac=(1, 1), care=(0, 0), mtsac=(0, 0))
    _table1_runs(tmp_path, done, seeds=(1,), softmod=(1, 1))
    _table1_runs(tmp_path, short, pcgrad=(1, 1))
    outcome = tables.table1_outcome(study_curves.load_curves(tmp_path, reached=150_000), planned=3, reps=200)
    assert (outcome["judged"], outcome["waiting"]) == (["CARE", "MT-SAC"], ["Soft-Mod", "PCGrad"])
    assert outcome["outcome"] == "confirms", outcome["text"]
    assert outcome["text"].startswith("on CARE and MT-SAC only (Soft-Mod, PCGrad not yet at 150k): confirms Table "
                                      "I's ordering (TSAC above CARE and MT-SAC) at 150k"), outcome["text"]
    assert [p["y"] for p in outcome["comparisons"]] == ["CARE", "MT-SAC"]
    assert "Soft-Mod 1.00" not in outcome["text"] and "P(TSAC > Soft-Mod)" not in outcome["text"]
    # Read without reached=, PCGrad's seeds end at 90k: still waiting, and the same verdict on the other two.
    unread = tables.table1_outcome(study_curves.load_curves(tmp_path), planned=3, reps=200)
    assert (unread["outcome"], unread["judged"], unread["waiting"]) == ("confirms", ["CARE", "MT-SAC"],
                                                                        ["Soft-Mod", "PCGrad"])
    assert "PCGrad's 3 seeds to 90,000 steps" in unread["text"]
    # PCGrad gets to 150k on TSAC's seeds, level with TSAC: it joins the verdict, which is then not a confirmation.
    _table1_runs(tmp_path / "later", done, tsac=(1, 1), care=(0, 0), mtsac=(0, 0), pcgrad=(1, 1))
    _table1_runs(tmp_path / "later", done, seeds=(1,), softmod=(1, 1))
    later = tables.table1_outcome(study_curves.load_curves(tmp_path / "later"), planned=3, reps=200)
    assert (later["judged"], later["waiting"]) == (["CARE", "MT-SAC", "PCGrad"], ["Soft-Mod"])
    assert later["text"].startswith("on CARE, MT-SAC and PCGrad only (Soft-Mod not yet at 150k): partly confirms "
                                    "Table I's ordering (TSAC above CARE, MT-SAC and PCGrad)"), later["text"]
    # On other seeds than TSAC's, a baseline at 150k is not compared, and nothing is stated.
    _table1_runs(tmp_path / "other", done, tsac=(1, 1), care=(0, 0), mtsac=(0, 0))
    _table1_runs(tmp_path / "other", done, seeds=(1, 2, 4), pcgrad=(0, 0))
    other = tables.table1_outcome(study_curves.load_curves(tmp_path / "other"), planned=3, reps=50)
    assert (other["outcome"], other["judged"], other["waiting"]) == ("not yet", [], ["Soft-Mod"])
    assert "TSAC [1, 2, 3]; CARE [1, 2, 3]; MT-SAC [1, 2, 3]; PCGrad [1, 2, 4]" in other["text"]


def test_table1_outcome_is_not_yet_while_tsac_or_every_baseline_is_short(tmp_path):
    done = [145_000, 150_000]
    _table1_runs(tmp_path / "tsac", done, tsac=(1, 1))  # TSAC alone: no baseline to judge it against
    alone = tables.table1_outcome(study_curves.load_curves(tmp_path / "tsac"), planned=3, reps=50)
    assert (alone["outcome"], alone["judged"]) == ("not yet", [])
    assert alone["waiting"] == ["CARE", "MT-SAC", "Soft-Mod", "PCGrad"]
    assert alone["text"].startswith("not yet: seeds at 150k steps per task: TSAC 3 of 3; CARE 0 of 3")
    _table1_runs(tmp_path / "baselines", done, care=(0, 0), mtsac=(0, 0), softmod=(0, 0), pcgrad=(0, 0))
    _table1_runs(tmp_path / "baselines", done, seeds=(1, 2), tsac=(1, 1))  # TSAC short of its three seeds
    short = tables.table1_outcome(study_curves.load_curves(tmp_path / "baselines"), planned=3, reps=50)
    assert (short["outcome"], short["judged"], short["waiting"]) == ("not yet", [], ["TSAC"])
    assert "TSAC 2 of 3; CARE 3 of 3" in short["text"]


def test_table1_cells_at_150k_is_the_single_evaluation_there(tmp_path):
    """At 150k: the evaluation at 150k, unsmoothed; beside it the mean of the last evaluations up to 150k."""
    steps = [138_000, 141_000, 144_000, 147_000, 150_000, 153_000]
    for seed, at_150k in ((1, (1, 1)), (2, (1, 0))):
        write_run(tmp_path, "MT10", "tsac", seed, steps, [(0, 0)] * 4 + [at_150k, (0, 0)])
    rows = tables.table1_cells(study_curves.load_curves(tmp_path), last=5)
    # seed 1: 1.0 at 150k, seed 2: 0.5 -> 0.75 +- 0.25; the last five up to 150k: 0.2 and 0.1 -> 0.15 +- 0.05
    assert rows[0]["at_150k_mean"] == pytest.approx(0.75) and rows[0]["at_150k_stderr"] == pytest.approx(0.25)
    assert rows[0]["last_mean"] == pytest.approx(0.15) and rows[0]["last_stderr"] == pytest.approx(0.05)
    assert rows[0]["step"] == 150_000 and rows[0]["reached"]


def test_table1_outcome_reads_the_last_five_evaluations_and_the_same_seeds(tmp_path):
    """The outcome scores each seed by its mean over the last five evaluations to 150k, as the cell beside the
    paper's does: a TSAC that solves both tasks at 150k alone, and nothing before, does not beat a baseline that
    solves one of them at all five."""
    steps = [3_000 * k for k in range(46, 51)]  # 138k to 150k
    for seed in (1, 2, 3):
        write_run(tmp_path, "MT10", "tsac", seed, steps, [(0, 0)] * 4 + [(1, 1)])
        write_run(tmp_path, "MT10", "care", seed, steps, [(1, 0)] * 5)
        write_run(tmp_path, "MT10", "mtsac", seed, steps, [(0, 0)] * 5)
    outcome = tables.table1_outcome(study_curves.load_curves(tmp_path), planned=3, reps=200)
    # per task TSAC 0.2 against CARE (1, 0): P = (0 + 1) / 2 = 0.5; against MT-SAC (0, 0): 1
    assert [p["value"] for p in outcome["comparisons"]] == [0.5, 1.0]
    assert outcome["outcome"] == "partly confirms", outcome["text"]
    assert outcome["text"].startswith("on CARE and MT-SAC only (Soft-Mod, PCGrad not yet at 150k): partly confirms")
    assert "last 5 evaluations" in outcome["text"] and "3 a side" in outcome["text"]
    # Seeds at 150k that differ between methods are not compared.
    write_run(tmp_path, "MT10", "tsac", 4, steps, [(1, 1)] * 5)
    shifted = study_curves.load_curves(tmp_path)
    outcome = tables.table1_outcome(shifted, planned=3, reps=50)
    assert outcome["outcome"] == "not yet" and "TSAC [1, 2, 3, 4]; CARE [1, 2, 3]; MT-SAC [1, 2, 3])" in outcome["text"]
    # Trained past 150k but never evaluated there: the cell cannot be read.
    write_run(tmp_path / "off", "MT10", "tsac", 1, [140_000, 160_000], [(1, 1)] * 2)
    with pytest.raises(ValueError, match="not at 150,000"):
        tables.table1_outcome(study_curves.load_curves(tmp_path / "off"), reps=50)


def test_table1_outcome_on_curves_cut_back_by_a_short_seed_says_so(tmp_path):
    """Read without ``reached``, a group's curves end where its shortest seed ends: the seed at 150k is not counted,
    and the text says how to count it."""
    _table1_runs(tmp_path, [3_000 * k for k in range(1, 51)], seeds=(1,), tsac=(1, 1), care=(0, 0), mtsac=(0, 0))
    write_run(tmp_path, "MT10", "tsac", 2, [3_000], [(0, 0)])
    cut = tables.table1_outcome(study_curves.load_curves(tmp_path), planned=2, reps=50)
    assert cut["outcome"] == "not yet" and "TSAC 0 of 2" in cut["text"]
    assert "TSAC's 2 seeds to 3,000 steps" in cut["text"] and "load_curves(folder, reached=150_000)" in cut["text"]
    read = tables.table1_outcome(study_curves.load_curves(tmp_path, reached=150_000), planned=2, reps=50)
    assert "TSAC 1 of 2" in read["text"] and "reached=" not in read["text"]


def test_table1_outcome_needs_two_seeds_at_150k_even_when_one_is_planned(tmp_path):
    _table1_runs(tmp_path, [147_000, 150_000], seeds=(1,), tsac=(1, 1), care=(0, 0), mtsac=(0, 0))
    outcome = tables.table1_outcome(study_curves.load_curves(tmp_path), planned=1, reps=50)
    assert outcome["outcome"] == "not yet" and "TSAC 1 of 2" in outcome["text"]


def test_the_gap_reading_scores_each_seed_on_its_window_and_names_the_variants_that_explain(tmp_path):
    """Worked by hand, window 20-30: baseline seeds (1 + 1)/2 = 1.0 and (0.5 + 1)/2 = 0.75: mean 0.875, s.e. 0.125.
    'low': seeds 0.0 and 0.25, mean 0.125, s.e. 0.125; 0.875 - 0.125 = 0.75 > 0.25, it explains. 'same': seeds 1.0
    and 0.5, mean 0.75, s.e. 0.25; 0.125 < 0.375, it does not. 'one': one seed, nothing yet; 'short' stops at 20."""
    base, gap = tmp_path / "table1", tmp_path / "gap"
    write_run(base, "MT10", "mtsac", 1, [10, 20, 30, 40], [(0, 0), (1, 1), (1, 1), (0, 0)])
    write_run(base, "MT10", "mtsac", 2, [10, 20, 30, 40], [(0, 0), (0, 1), (1, 1), (1, 1)])
    write_run(gap, "MT10", "low", 1, [10, 20, 30], [(1, 1), (0, 0), (0, 0)])
    write_run(gap, "MT10", "low", 2, [10, 20, 30], [(1, 1), (0, 0), (0, 1)])
    write_run(gap, "MT10", "same", 1, [10, 20, 30], [(0, 0), (1, 1), (1, 1)])
    write_run(gap, "MT10", "same", 2, [10, 20, 30], [(0, 0), (1, 0), (0, 1)])
    write_run(gap, "MT10", "one", 1, [10, 20, 30], [(0, 0), (0, 0), (0, 0)])
    write_run(gap, "MT10", "short", 1, [10, 20], [(0, 0), (0, 0)])
    rows = {r["method"]: r for r in tables.gap_reading(gap, base, window=(20, 30))}
    b = rows["baseline (mtsac)"]
    assert (b["seeds"], b["mean"], b["stderr"], b["by_seed"]) == (2, 0.875, 0.125, {1: 1.0, 2: 0.75})
    assert (rows["low"]["mean"], rows["low"]["stderr"], rows["low"]["explains"]) == (0.125, 0.125, True)
    assert (rows["same"]["mean"], rows["same"]["stderr"], rows["same"]["explains"]) == (0.75, 0.25, False)
    assert rows["low"]["ratio"] == pytest.approx(1 / 7) and rows["same"]["ratio"] == pytest.approx(6 / 7)
    assert b["ratio"] == 1.0
    assert rows["one"]["seeds"] == 1 and rows["one"]["explains"] is None
    assert rows["short"]["seeds"] == 0 and rows["short"]["explains"] is None and np.isnan(rows["short"]["mean"])
    # Per task, the same seeds: the baseline reach (1 + 0.5)/2 and push 1; 'low' reach 0 and push (0 + 0.5)/2.
    assert b["tasks"] == {"reach-v3": 0.75, "push-v3": 1.0} and rows["low"]["tasks"] == {"reach-v3": 0.0,
                                                                                          "push-v3": 0.25}
    by_task = tables.gap_tasks(list(rows.values()))
    assert [r["task"] for r in by_task] == ["reach-v3", "push-v3"]
    assert (by_task[0]["baseline (mtsac)"], by_task[0]["low"], by_task[1]["same"]) == (0.75, 0.0, 0.75)
    assert np.isnan(by_task[0]["short"])  # no seed in the window


def test_fig6_groups_take_sp_dominated_from_the_table1_study_and_the_others_from_the_fig6_study(tmp_path):
    done = [145_000, 150_000]
    _table1_runs(tmp_path / "table1", done, tsac=(1, 0), care=(0, 0))
    _table1_runs(tmp_path / "fig6", done, softclip=(0, 1), equal=(0, 0))
    groups = study_curves.fig6_groups(tmp_path / "table1", tmp_path / "fig6")
    assert list(groups) == ["sp_dominated", "equal", "softclip"]  # Fig. 6's order; acp_dominated has no runs
    assert groups["sp_dominated"].label == "sp_dominated" and groups["sp_dominated"].paper_method is None
    np.testing.assert_array_equal(groups["sp_dominated"].per_task[0, -1], [1, 0])
    np.testing.assert_array_equal(groups["softclip"].per_task[0, -1], [0, 1])
    assert list(study_curves.fig6_groups(tmp_path / "table1", tmp_path / "none")) == ["sp_dominated"]


@pytest.mark.parametrize("sp, acp, equal, softclip, expected", [
    ((1, 1), (0, 0), (0, 0), (0, 0), "confirms"),
    ((1, 1), (1, 1), (0, 0), (0, 0), "partly confirms"),
    ((0, 0), (0, 0), (1, 1), (0, 0), "contradicts"),  # equal above the paper's choice
    ((0.5, 0.5), (0.5, 0.5), (0.5, 0.5), (0.5, 0.5), "neither confirms nor contradicts"),
])
def test_fig6_outcome_judges_sp_dominated_against_each_other_function(tmp_path, sp, acp, equal, softclip, expected):
    done = [145_000, 150_000]
    _table1_runs(tmp_path / "table1", done, tsac=sp)
    _table1_runs(tmp_path / "fig6", done, acp_dominated=acp, equal=equal, softclip=softclip)
    groups = study_curves.fig6_groups(tmp_path / "table1", tmp_path / "fig6", reached=150_000)
    outcome = tables.fig6_outcome(groups, planned=3, reps=200)
    assert outcome["outcome"] == expected, outcome["text"]
    assert (outcome["judged"], outcome["waiting"]) == (["acp_dominated", "equal", "softclip"], [])
    assert outcome["text"].startswith(f"{expected} Fig. 6's ordering (sp_dominated above acp_dominated, equal and "
                                      "softclip) at 150k"), outcome["text"]
    assert f"equal {np.mean(equal):.2f}" in outcome["text"]


def test_fig6_outcome_waits_for_the_fig6_runs_and_names_those_short(tmp_path):
    done = [145_000, 150_000]
    _table1_runs(tmp_path / "table1", done, tsac=(1, 1))
    alone = tables.fig6_outcome(study_curves.fig6_groups(tmp_path / "table1", tmp_path / "fig6"), planned=3, reps=50)
    assert (alone["outcome"], alone["judged"]) == ("not yet", [])
    assert alone["waiting"] == ["acp_dominated", "equal", "softclip"]
    assert alone["text"] == ("not yet: seeds at 150k steps per task: sp_dominated 3 of 3; acp_dominated 0 of 3; "
                             "equal 0 of 3; softclip 0 of 3; nothing to state about Fig. 6")
    _table1_runs(tmp_path / "fig6", done, equal=(0, 0))
    _table1_runs(tmp_path / "fig6", [85_000, 90_000], acp_dominated=(0, 0))
    partial = tables.fig6_outcome(study_curves.fig6_groups(tmp_path / "table1", tmp_path / "fig6",
                                                           reached=150_000), planned=3, reps=200)
    assert (partial["outcome"], partial["judged"]) == ("confirms", ["equal"])
    assert partial["waiting"] == ["acp_dominated", "softclip"]
    assert partial["text"].startswith("on equal only (acp_dominated, softclip not yet at 150k): confirms Fig. 6's "
                                      "ordering (sp_dominated above equal)"), partial["text"]


def test_fig6_outcome_refuses_a_function_trained_past_150k_without_an_evaluation_there(tmp_path):
    _table1_runs(tmp_path / "table1", [145_000, 150_000], tsac=(1, 1))
    _table1_runs(tmp_path / "fig6", [148_000, 151_000], equal=(0, 0))
    groups = study_curves.fig6_groups(tmp_path / "table1", tmp_path / "fig6")
    with pytest.raises(ValueError, match="equal on MT10 is evaluated to 151,000 steps but not at 150,000: Fig. 6"):
        tables.fig6_outcome(groups, planned=3, reps=50)


def test_cadence_cells_read_only_the_evaluations_at_mtrls_cadence(tmp_path):
    assert tables.MTRL_EVAL_EVERY == 30_000  # 150-step episodes, eval_freq 10,000: lcm(150, 10,000)
    steps = [15_000 * k for k in range(1, 11)]  # 15k ... 150k
    at_30k = {1: [(0, 0), (1, 0), (0, 1), (1, 1), (1, 1)], 2: [(0, 0), (0, 0), (1, 0), (0, 1), (1, 1)]}
    for seed, success in at_30k.items():
        # every evaluation between two multiples of 30k solves both tasks: the reading must skip it
        write_run(tmp_path, "MT10", "care", seed, steps, [s for pair in zip([(1, 1)] * 5, success) for s in pair])
    rows = {r["window"]: r for r in tables.cadence_cells(study_curves.load_curves(tmp_path))}
    assert [rows[k]["from_step"] for k in range(1, 6)] == [150_000, 120_000, 90_000, 60_000, 30_000]
    # k = 1: both seeds 1 at 150k. k = 2: seed 1 (1 + 1) / 2, seed 2 (0.5 + 1) / 2 -> 0.875 +- 0.125.
    # k = 5: seed 1 (0 + .5 + .5 + 1 + 1) / 5 = 0.6, seed 2 (0 + 0 + .5 + .5 + 1) / 5 = 0.4 -> 0.5 +- 0.1.
    assert (rows[1]["mean"], rows[1]["stderr"]) == (1.0, 0.0)
    assert rows[2]["mean"] == pytest.approx(0.875) and rows[2]["stderr"] == pytest.approx(0.125)
    assert rows[5]["mean"] == pytest.approx(0.5) and rows[5]["stderr"] == pytest.approx(0.1)
    assert rows[5]["paper_mean"] == 0.26 and rows[5]["seeds"] == 2
    with pytest.raises(ValueError, match=r"no evaluation at steps \[4000, 8000"):
        tables.cadence_cells(study_curves.load_curves(tmp_path), every=4_000)
    with pytest.raises(ValueError, match="window 6: from 1 to 5 evaluations"):
        tables.cadence_cells(study_curves.load_curves(tmp_path), windows=(6,))
    with pytest.raises(ValueError, match="every=0"):
        tables.cadence_cells(study_curves.load_curves(tmp_path), every=0)


def test_table1_two_settings_puts_a_second_studys_cells_beside_the_first(tmp_path):
    steps = [147_000, 150_000]
    first, second = tmp_path / "first", tmp_path / "second"
    for seed in (1, 2):
        write_run(first, "MT10", "tsac", seed, steps, [(1, 0), (1, 0)])  # 0.5 on both seeds
        write_run(first, "MT10", "mtsac", seed, steps, [(1, 1), (1, seed - 1)])  # last 2: 0.75 and 1.0
        write_run(second, "MT10", "tsac", seed, steps, [(1, 0), (0, 0)])  # 0.25 on both seeds
        write_run(second, "MT10", "mtsac", seed, steps, [(0, 0), (0, 0)])
    write_run(first, "MT10", "care", 1, steps, [(0, 0), (0, 0)])  # CARE in the first study only
    rows = tables.table1_two_settings(tables.table1_cells(study_curves.load_curves(first), last=2, planned=2),
                                      tables.table1_cells(study_curves.load_curves(second), last=2, planned=2))
    assert [r["method"] for r in rows] == ["TSAC", "MT-SAC"]  # the second study's methods
    tsac, mtsac = rows
    assert (tsac["paper_mean"], tsac["first_mean"], tsac["second_mean"]) == pytest.approx((0.39, 0.5, 0.25))
    assert tsac["ratio"] == pytest.approx(0.5) and (tsac["first_seeds_of"], tsac["seeds_of"]) == ("2 of 2", "2 of 2")
    # MT-SAC: seeds at 0.75 and 1.0 in the first setting, mean 0.875, standard error 0.125; 0 in the second
    assert (mtsac["first_mean"], mtsac["first_stderr"]) == pytest.approx((0.875, 0.125))
    assert (mtsac["second_mean"], mtsac["ratio"]) == (0.0, 0.0)
    # A first setting without the method, or at 0, gives no ratio.
    swapped = tables.table1_two_settings(tables.table1_cells(study_curves.load_curves(second), last=2),
                                         tables.table1_cells(study_curves.load_curves(first), last=2))
    assert [r["method"] for r in swapped] == ["TSAC", "CARE", "MT-SAC"]
    assert np.isnan(swapped[1]["first_mean"]) and np.isnan(swapped[1]["ratio"])
    assert np.isnan(swapped[2]["ratio"]) and swapped[2]["second_mean"] == pytest.approx(0.875)


def test_table1_outcome_over_the_methods_a_study_trains(tmp_path):
    _table1_runs(tmp_path, [145_000, 150_000], tsac=(1, 1), care=(0, 0), mtsac=(0, 0))
    curves = study_curves.load_curves(tmp_path)
    outcome = tables.table1_outcome(curves, planned=3, reps=200, methods=("TSAC", "CARE", "MT-SAC"))
    assert (outcome["outcome"], outcome["judged"], outcome["waiting"]) == ("confirms", ["CARE", "MT-SAC"], [])
    assert outcome["text"].startswith("confirms Table I's ordering (TSAC above CARE and MT-SAC)"), outcome["text"]
    # Over all five, Soft-Mod and PCGrad have no runs: the verdict covers the other two only, and says so.
    assert tables.table1_outcome(curves, planned=3, reps=200)["waiting"] == ["Soft-Mod", "PCGrad"]
    assert tables.table1_methods(STUDIES["table1-v2-mt10-cpu"]) == ("TSAC", "CARE", "MT-SAC")  # not one-hot MT-SAC
    assert tables.table1_methods(STUDIES["table1-mt10-cpu"]) == tables.TABLE1_PAPER_METHODS
    for methods in (("CARE", "TSAC"), ("TSAC", "SAC"), (), ("TSAC", "MT-SAC", "CARE"), ("TSAC", "CARE", "CARE")):
        with pytest.raises(ValueError, match="TSAC first"):
            tables.table1_outcome(curves, methods=methods)


def test_the_correction_reading_sets_the_composed_policy_against_the_sp_alone_by_hand(tmp_path):
    """Two seeds reach 12k, a third stops at 9k and is left out. Each seed is scored over its last 2 evaluations up
    to 12k (the 15k row is past it): seed 1 composed (0.5 + 1.0) / 2 = 0.75, SP alone (0.0 + 0.5) / 2 = 0.25, seed 2
    0.5 and 0.5; the differences 0.5 and 0.0 have mean 0.25 and standard error 0.25. Only seed 1 has a robust score
    at 12k with the SP alone's: perturbed 0.6 against 0.2 (task means)."""
    rows = {1: [(3_000, 0.0, 0.0), (6_000, 0.0, 0.0), (9_000, 0.5, 0.0), (12_000, 1.0, 0.5), (15_000, 0.0, 0.0)],
            2: [(3_000, 0.0, 0.0), (9_000, 0.5, 0.5), (12_000, 0.5, 0.5)],
            3: [(3_000, 1.0, 1.0), (9_000, 1.0, 1.0)]}
    for seed, points in rows.items():
        log = MetricsLog(tmp_path / "MT10" / "tsac" / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for steps, composed, alone in points:  # two tasks: reach always as the mean, push 0 for the SP alone
            log.append({"env_steps": steps, "eval_success": composed, "eval_success_sp": alone,
                        "eval_success/reach-v3": composed, "eval_success/push-v3": composed,
                        "eval_success_sp/reach-v3": 2 * alone, "eval_success_sp/push-v3": 0.0,
                        "delta_det_abs": 0.5, "clip_saturation": 0.25})
    (tmp_path / "MT10" / "tsac" / "seed1" / "robust_score.json").write_text(json.dumps(
        {"step": 12_000, "scores": {"perturbed": {"reach-v3": 1.0, "push-v3": 0.2},
                                    "perturbed_sp": {"reach-v3": 0.4, "push-v3": 0.0}}}))
    (tmp_path / "MT10" / "tsac" / "seed2" / "robust_score.json").write_text(json.dumps(
        {"step": 9_000, "scores": {"perturbed": {"reach-v3": 1.0}, "perturbed_sp": {"reach-v3": 1.0}}}))
    reading = tables.correction_reading(tmp_path, step=12_000, last=2)
    assert [r["seed"] for r in reading["seeds"]] == [1, 2]
    one, two = reading["seeds"]
    assert (one["composed"], one["sp_alone"], two["composed"], two["sp_alone"]) == (0.75, 0.25, 0.5, 0.5)
    assert np.isnan(two["perturbed"]) and np.isnan(two["perturbed_difference"])  # its score is for another step
    s = reading["summary"]
    assert s["difference"]["mean"] == 0.25 and abs(s["difference"]["stderr"] - 0.25) < 1e-12
    assert s["composed"]["mean"] == 0.625 and s["sp_alone"]["mean"] == 0.375
    assert abs(s["perturbed_difference"]["mean"] - 0.4) < 1e-12 and s["perturbed_difference"]["seeds"] == 1
    assert np.isnan(s["perturbed_difference"]["stderr"])
    tasks = {t["task"]: t for t in reading["tasks"]}
    assert tasks["reach-v3"] == {"task": "reach-v3", "composed": 0.625, "sp_alone": 0.75}
    assert tasks["push-v3"]["sp_alone"] == 0.0
    assert "above the SP alone on 1 of 2 seeds and below it on 0" in reading["text"]
    assert "perturbed episodes 0.60 against 0.20 (1 seed; difference 0.40)" in reading["text"]
    assert tables.correction_reading(tmp_path, step=30_000)["text"] == "no run has reached 30,000 steps yet"
    short = MetricsLog(tmp_path / "MT10" / "tsac" / "seed5" / "metrics.csv")  # without the SP alone, short of 12k
    short.path.parent.mkdir(parents=True)
    short.append({"env_steps": 6_000, "eval_success": 0.5})
    assert [r["seed"] for r in tables.correction_reading(tmp_path, step=12_000, last=2)["seeds"]] == [1, 2]
    MetricsLog(tmp_path / "MT10" / "tsac" / "seed4" / "metrics.csv").path.parent.mkdir(parents=True)
    no_sp = MetricsLog(tmp_path / "MT10" / "tsac" / "seed4" / "metrics.csv")
    no_sp.append({"env_steps": 12_000, "eval_success": 0.5})
    with pytest.raises(ValueError, match="seed4: its metrics.csv has no eval_success_sp"):
        tables.correction_reading(tmp_path, step=12_000)


def test_fig6_corrections_read_sp_dominated_from_table_i_and_the_others_from_the_fig6_study(tmp_path):
    """sp_dominated is the Table I study's TSAC, acp_dominated the Fig. 6 study's run of that name; a function with
    no run says so, and a Fig. 6 folder that does not exist gives no entry of its functions."""
    def run(folder, method, composed, alone):
        log = MetricsLog(folder / "MT10" / method / "seed1" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        log.append({"env_steps": 150_000, "eval_success": composed, "eval_success_sp": alone})

    run(tmp_path / "table1", "tsac", 0.5, 0.25)
    run(tmp_path / "table1", "care", 0.9, 0.0)  # not a Fig. 6 source
    run(tmp_path / "fig6", "acp_dominated", 0.75, 0.25)
    readings = tables.fig6_corrections(tmp_path / "table1", tmp_path / "fig6")
    assert list(readings) == ["sp_dominated", "acp_dominated", "equal", "softclip"]
    assert readings["sp_dominated"]["summary"]["difference"]["mean"] == 0.25
    assert readings["acp_dominated"]["summary"]["difference"]["mean"] == 0.5
    assert readings["equal"]["text"] == "no run has reached 150,000 steps yet"
    assert list(tables.fig6_corrections(tmp_path / "table1", tmp_path / "absent")) == ["sp_dominated"]


def test_steps_to_levels_reads_the_first_step_the_smoothed_seed_mean_reaches(tmp_path):
    """Two seeds, each smoothed over 2 evaluations, then their mean (worked by hand below): 0.2 is first reached at 3k
    and 0.4 at 4k, 0.5 never; up to 3k, 0.4 is never reached."""
    success = np.array([[0.0, 0.2, 0.6, 0.6, 0.4], [0.0, 0.1, 0.1, 0.3, 0.4]])
    # smoothed over 2: seed 1 [0, 0.1, 0.4, 0.6, 0.5], seed 2 [0, 0.05, 0.1, 0.2, 0.35]; mean [0, .075, .25, .4, .425]
    c = study_curves.Curves("tsac", "MT10", [1, 2], np.array([1e3, 2e3, 3e3, 4e3, 5e3]), success, ["reach-v3"],
                            success[:, :, None], algo="tsac-care")
    (row,) = tables.steps_to_levels({("tsac", "MT10"): c}, levels=(0.2, 0.4, 0.5), window=2)
    assert (row["to_0.2"], row["to_0.4"], row["seeds"]) == (3_000, 4_000, 2) and np.isnan(row["to_0.5"])
    (early,) = tables.steps_to_levels({("tsac", "MT10"): c}, levels=(0.4,), window=2, horizon=3_000)
    assert np.isnan(early["to_0.4"])
