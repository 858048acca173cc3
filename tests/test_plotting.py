"""The figures the notebooks draw: panels named for what they hold, short runs over committed references, heatmaps
readable at fifty tasks."""

import json

import matplotlib
import numpy as np
import pytest

from tsac_lite.experiments import plotting, reference_runs, study_curves, tables
from tsac_lite.run.config import TrainConfig, to_dict
from tsac_lite.run.metrics import MetricsLog

matplotlib.use("Agg")

TASKS = ("reach-v3", "push-v3")


def _run(path, steps, success=0.5, **columns):
    """A run folder with config.json and metrics.csv: one row per step of ``steps``."""
    log = MetricsLog(path / "metrics.csv")
    path.mkdir(parents=True, exist_ok=True)
    for i, step in enumerate(steps):
        row = {"env_steps": step, "wall_time": 10.0 * (i + 1), "steps_per_second": 5.0, "eval_success": success}
        row.update({f"eval_success/{t}": success for t in TASKS})
        row.update({k: (v[i] if isinstance(v, (list, tuple)) else v) for k, v in columns.items()})
        log.append(row)
    return path


def _tsac_columns():
    columns = {"eval_success_sp": 0.25, "lambda": 1.0, "delta_abs": 0.5, "critic_loss": 1.0}
    for name in ("alpha_sp", "alpha_acp"):
        columns[name] = 0.5
        columns.update({f"{name}/{t}": 0.5 for t in TASKS})
    columns.update({f"eval_success_sp/{t}": 0.25 for t in TASKS})
    return columns


def test_temperature_sets_are_the_alpha_columns_only():
    columns = ["alpha", "alpha/reach-v3", "alpha_sp/reach-v3", "alpha_acp/push-v3", "eval_success/reach-v3",
               "eval_success_sp/reach-v3", "eval_success_sp"]
    assert plotting.temperature_sets(columns) == ["alpha", "alpha_acp", "alpha_sp"]


def test_plot_run_draws_the_sp_alone_as_success_and_only_alphas_as_temperatures(tmp_path):
    run = _run(tmp_path / "tsac", [10, 20, 30], **_tsac_columns())
    fig = plotting.plot_run(run, title="TSAC")
    titles = [ax.get_title() for ax in fig.axes]
    assert "Temperatures (alpha_sp) per task" in titles and "Temperatures (alpha_acp) per task" in titles
    assert not [t for t in titles if "eval_success" in t]  # success columns are no temperature panel
    success = fig.axes[titles.index("Evaluation success")]
    assert [line.get_label() for line in success.get_lines()] == ["eval_success",
                                                                   "eval_success_sp (SP alone, delta = 0)"]
    assert "success rate" in [ax.get_ylabel() for ax in fig.axes]  # the heatmap's colour bar
    temperature = fig.axes[titles.index("Temperatures (alpha_sp) per task")]
    assert temperature.get_yscale() == "log" and "log scale" in temperature.get_ylabel()


def _reference_study(root, name="ref-study", method="mtsac", steps=(100, 200, 300, 400)):
    for seed, success in ((1, 0.2), (2, 0.4)):
        run = _run(root / name / "reach-v3" / method / f"seed{seed}", steps, success=success)
        cfg = TrainConfig(algo=method, benchmark="reach-v3", seed=seed, steps=steps[-1], max_episode_steps=100)
        (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    return root


def test_committed_references_read_a_study_and_say_how_it_differs(tmp_path):
    root = _reference_study(tmp_path)
    refs = reference_runs.committed_references("reach-v3", {"ref-study": ["mtsac", "absent"], "no-such-study": None},
                                        root=root)
    assert [r.label for r in refs] == ["ref-study: MT-SAC with one-hot task id, 2 seeds, 400 steps"]
    ref = refs[0]
    steps, success = ref.column("eval_success")
    assert steps.tolist() == [100, 200, 300, 400] and success.shape == (2, 4)
    assert np.isnan(ref.column("not-logged")[1]).all()
    assert ref.wall_time_at(150) == pytest.approx(15.0) and np.isnan(ref.wall_time_at(500))
    mine = TrainConfig(algo="mtsac", benchmark="reach-v3", seed=7, steps=50, max_episode_steps=100, eval_every=25)
    assert ref.differences(mine) == ["eval_every: 25 -> 5000"]  # seed and steps never count
    assert reference_runs.committed_references("MT10", root=root) == []


def test_plot_over_reference_draws_runs_above_references_with_expected_lines(tmp_path):
    refs = reference_runs.committed_references("reach-v3", {"ref-study": ["mtsac"]}, root=_reference_study(tmp_path))
    run = _run(tmp_path / "short", [50, 100], success=0.1)
    ax = plotting.plot_over_reference({"this run": run}, refs, lines={"paper: 0.39": 0.39}, title="t")
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels[:3] == [refs[0].label, "paper: 0.39", "this run"]
    reference, _, mine = ax.get_lines()[:3]
    assert reference.get_ydata() == pytest.approx([0.3] * 4)  # the mean over the two seeds
    assert mine.get_linewidth() > reference.get_linewidth()
    assert [t.get_text() for t in ax.texts] == ["short runs end"]
    assert ax.get_ylim() == pytest.approx((-0.03, 1.03))


def test_plot_columns_draws_references_and_expected_curves(tmp_path):
    refs = reference_runs.committed_references("reach-v3", {"ref-study": ["mtsac"]}, root=_reference_study(tmp_path))
    run = _run(tmp_path / "tsac", [10, 20, 30], **_tsac_columns())
    t = np.array([0.0, 30.0])
    fig = plotting.plot_columns(run, {"lambda": "lambda", "delta_abs": "|delta|"}, ncols=2, references=refs,
                                lines={"lambda": {"no success": (t, 1 + t)}, "delta_abs": {"maximum": 0.51}})
    lam, delta = fig.axes[:2]
    assert [line.get_label() for line in lam.get_lines()] == ["no success", "this run"]  # refs log no lambda
    assert [line.get_label() for line in delta.get_lines()] == ["maximum", "this run"]
    assert lam.get_title() == "lambda"


def test_task_heatmaps_stay_readable_at_fifty_tasks(tmp_path):
    tasks = [f"task{i}-v3" for i in range(50)]
    log = MetricsLog(tmp_path / "mt50" / "metrics.csv")
    log.path.parent.mkdir(parents=True)
    for step in (500, 1000, 1500):
        log.append({"env_steps": step, "eval_success": 0.1, **{f"eval_success/{t}": 0.1 for t in tasks}})
    fig = plotting.plot_task_evaluations(tmp_path / "mt50")
    heatmap, colourbar = fig.axes
    assert [t.get_text() for t in heatmap.get_yticklabels()] == [t.removesuffix("-v3") for t in tasks]
    assert min(t.get_fontsize() for t in heatmap.get_yticklabels()) >= 7
    assert "success rate" in colourbar.get_ylabel()

    curves = {("tsac", "MT50"): study_curves.Curves("tsac", "MT50", [1], np.array([1500]), np.array([[0.1]]), tasks,
                                               np.full((1, 1, 50), 0.1), "tsac")}
    fig = plotting.plot_task_success(curves, "MT50")
    ax = fig.axes[0]
    assert len(ax.get_yticklabels()) == 50 and [t.get_text() for t in ax.get_xticklabels()] == [
        "TSAC (MT-SAC trunk) (n=1)"]  # tasks down, methods across
    assert fig.axes[1].get_ylabel() == "success rate"


def test_plot_curves_draws_reference_lines_on_every_panel():
    curves = {("mtsac", b): study_curves.Curves("mtsac", b, [1], np.array([10, 20]), np.array([[0.0, 0.5]]), ["x-v3"],
                                           np.zeros((1, 2, 1)), "mtsac") for b in ("MT10", "MT50")}
    fig = plotting.plot_curves(curves, window=1, lines={"paper: 0.2": 0.2})
    for ax in fig.axes:
        assert "paper: 0.2" in [line.get_label() for line in ax.get_lines()]


def test_plot_curves_draws_training_seeds_and_references_in_their_methods_colours():
    def one(method, seeds, steps, algo):
        n = len(steps)
        return study_curves.Curves(method, "MT10", seeds, np.array(steps), np.full((len(seeds), n), 0.5), ["x-v3"],
                              np.zeros((len(seeds), n, 1)), algo, one_hot_input=False)

    done = {("care", "MT10"): one("care", [1], [3_000, 6_000], "care")}
    training = [one("care", [2], [3_000], "care"), one("mtsac", [1], [3_000], "mtsac")]
    fig = plotting.plot_curves(done, window=1, partial=training,
                               references={"CARE": 0.26, "MT-SAC": 0.198, "TSAC": 0.39})
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert "CARE (n=1)" in lines  # one seed: labelled as one, with no band
    assert not fig.axes[0].collections
    care, care_2 = lines["CARE (n=1)"], lines["CARE, seed 2 (training)"]
    assert care_2.get_color() == care.get_color() and care_2.get_linestyle() == "--"
    mtsac = lines["MT-SAC, no task id, as in mtrl, seed 1 (training)"]
    dotted = {line.get_ydata()[0]: line.get_color() for line in fig.axes[0].get_lines() if line.get_linestyle() == ":"}
    # The paper's cells in the colour of their methods' runs; TSAC, with no run drawn, gets none.
    assert dotted == {0.26: care.get_color(), 0.198: mtsac.get_color()}


def test_plot_beside_paper_says_why_our_bar_is_missing():
    rows = [{"method": m, "benchmark": "MT10", "checkpoint": "150k", "paper_mean": 0.3, "paper_stderr": 0.1,
             "ours_mean": mean, "ours_stderr": np.nan, "ours_seeds": 1, "ours_step": 0, "ours_missing": missing}
            for m, mean, missing in (("TSAC", np.nan, "not reached"), ("CARE", np.nan, "not run"),
                                     ("MT-SAC", 0.4, ""))]
    rows.append({**rows[0], "method": "PCGrad"})
    del rows[-1]["ours_missing"]  # a row that does not say why
    fig = plotting.plot_beside_paper(rows)
    assert [t.get_text() for t in fig.axes[0].texts] == ["not reached", "not run", "no number"]


def test_a_loss_smoothed_over_reference_is_drawn_past_its_first_nan(tmp_path):
    """Losses are NaN at a run's first evaluation (nothing trained yet): smoothed, only the windows holding it are."""
    for seed in (1, 2):
        run = _run(tmp_path / "ref-study" / "reach-v3" / "mtsac" / f"seed{seed}", [100, 200, 300, 400],
                   critic_loss=[np.nan, 1.0, 3.0, 5.0])
        cfg = TrainConfig(algo="mtsac", benchmark="reach-v3", seed=seed, steps=400, max_episode_steps=100)
        (run / "config.json").write_text(json.dumps(to_dict(cfg)))
    refs = reference_runs.committed_references("reach-v3", {"ref-study": None}, root=tmp_path)
    run = _run(tmp_path / "short", [100, 200, 300], critic_loss=[np.nan, 2.0, 4.0])
    ax = plotting.plot_over_reference({"this run": run}, refs, column="critic_loss", window=2)
    lines = {line.get_label(): line.get_ydata() for line in ax.get_lines()}
    np.testing.assert_allclose(lines[refs[0].label], [np.nan, np.nan, 2.0, 4.0])
    np.testing.assert_allclose(lines["this run"], [np.nan, np.nan, 3.0])


def test_one_name_and_one_colour_per_method_from_one_table():
    from tsac_lite.algos.registry import ALGORITHMS
    from tsac_lite.experiments import styles

    names = [s.name for s in styles.METHODS.values()]
    colours = [s.colour for s in styles.METHODS.values()]
    assert len(set(names)) == len(names) and len(set(colours)) == len(colours)
    for algo in ALGORITHMS:  # every algorithm, and MT-SAC both ways, has a style
        assert styles.method_style(algo).name
    assert styles.method_style("mtsac", False).name == study_curves.MTSAC_LABELS["mtsac"][False]
    # the tables' labels (Curves.label) map to the figures' names: the paper's TSAC is TSAC on CARE, one-hot MT-SAC
    # is not mtrl's
    assert styles.name("TSAC") == "TSAC on CARE" and styles.name("TSAC (MT-SAC trunk)") == "TSAC (MT-SAC trunk)"
    assert styles.colour("MT-SAC") == styles.colour("MT-SAC with one-hot task id") != styles.colour(
        "MT-SAC, no task id, as in mtrl")


def test_figures_draw_each_method_in_its_colour_and_name_the_papers_cells_and_seeds():
    from tsac_lite.experiments import styles

    def one(method, seeds, algo, one_hot=True):
        return study_curves.Curves(method, "MT10", seeds, np.array([3_000, 6_000]), np.full((len(seeds), 2), 0.5),
                              ["x-v3"], np.zeros((len(seeds), 2, 1)), algo, one_hot_input=one_hot)

    done = {("tsac", "MT10"): one("tsac", [1, 2], "tsac-care")}
    training = [one("mtsac", [1], "mtsac", False), one("mtsac", [2], "mtsac", False)]
    fig = plotting.plot_curves(done, window=1, partial=training, references={"TSAC": 0.39})
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    assert lines["TSAC on CARE (n=2)"].get_color() == styles.colour("TSAC")
    assert lines["paper: TSAC 0.390"].get_color() == styles.colour("TSAC")  # the paper's cell has a legend entry
    seed_1 = lines["MT-SAC, no task id, as in mtrl, seed 1 (training)"]
    seed_2 = lines["MT-SAC, no task id, as in mtrl, seed 2 (training)"]
    assert seed_1.get_color() == seed_2.get_color() == styles.colour("MT-SAC, no task id, as in mtrl")
    assert seed_1.get_marker() != seed_2.get_marker()  # seeds told apart


def test_plot_variants_draws_a_bar_per_method_a_dot_per_seed_and_the_references(tmp_path):
    import matplotlib.collections

    def run(method, seed, success):
        log = MetricsLog(tmp_path / "reach-v3" / method / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for i, s in enumerate(success):
            log.append({"env_steps": 10 * (i + 1), "eval_success": s})

    for seed, late in ((1, 1.0), (2, 0.5)):
        run("mtsac", seed, [0.0, 0.0, late])
    run("tsac", 1, [0.0, 0.0, 0.0])
    rows = tables.variant_table(tmp_path, steps=30)
    fig = plotting.plot_variants(rows, labels={"mtsac": "MT-SAC"})
    ax = fig.axes[0]
    assert sorted(t.get_text() for t in ax.get_yticklabels()) == ["MT-SAC (n=2)", "tsac (n=1)"]
    assert [round(b.get_width(), 6) for b in ax.patches] == [0.75, 0.0]  # the late means, in row order
    dots = sorted(float(x) for coll in ax.collections if isinstance(coll, matplotlib.collections.PathCollection)
                  for x, _ in coll.get_offsets())
    assert dots == [0.0, 0.5, 1.0]  # one dot per seed
    assert sorted(line.get_label() for line in ax.get_lines() if line.get_linestyle() == "--") == [
        "MT-SAC: 0.75", "tsac: 0.00"]


def test_plot_correction_draws_both_policies_and_their_difference_seed_by_seed():
    """The composed policy and the SP alone as two bands over seeds on top; below, each seed's difference (smoothed
    over 1 here, so the values as given) and their mean, which is composed minus SP alone averaged over seeds."""
    steps = np.array([3_000.0, 6_000.0, 9_000.0])
    composed = np.array([[0.2, 0.4, 0.6], [0.0, 0.2, 0.4]])
    alone = np.array([[0.2, 0.2, 0.2], [0.0, 0.0, 0.4]])
    reading = {"curve": {"steps": steps, "composed": composed, "sp_alone": alone},
               "seeds": [{"seed": 1}, {"seed": 2}]}
    fig = plotting.plot_correction(reading, window=1)
    top, bottom = fig.axes[:2]
    assert [t.get_text() for t in top.get_legend().get_texts()] == ["composed policy (n=2)",
                                                                    "SP alone (delta = 0) (n=2)"]
    assert np.allclose(top.lines[0].get_ydata(), [0.1, 0.3, 0.5]) and np.allclose(top.lines[1].get_ydata(),
                                                                                  [0.1, 0.1, 0.3])
    labelled = {line.get_label(): line.get_ydata() for line in bottom.lines}
    assert np.allclose(labelled["seed 1"], [0.0, 0.2, 0.4]) and np.allclose(labelled["seed 2"], [0.0, 0.2, 0.0])
    assert np.allclose(labelled["mean over seeds"], [0.0, 0.2, 0.2])
    matplotlib.pyplot.close(fig)
