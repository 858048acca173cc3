"""Every notebook runs top to bottom under papermill at a tiny horizon (one test per notebook), and prints what it
teaches: its tables, labels and expected values."""

import json
import re
from pathlib import Path

import nbformat
import numpy as np
import papermill
import pytest

from tsac_lite.run.metrics import MetricsLog

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
COMMITTED = str(NOTEBOOKS.parent / "data" / "results")
"""The committed study exports the notebooks read (their parameter ``committed_dir``): they run in tmp_path."""

_SHORT = dict(warmup_steps=20, max_episode_steps=20, eval_every=20, eval_episodes=1, batch_size_per_task=8,
              hidden_sizes=[16, 16])
TINY = {
    "01_sac_single_task.ipynb": dict(_SHORT, steps=60, video_steps=8),
    "02_baselines_mt10.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 runs of each: test_care etc.
    "03_tsac_mt10.ipynb": dict(_SHORT, steps=40, video_steps=5, video_size=48, compare_mtsac=True),
    "04_ablation_editing.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 is exercised by 03
    # One TSAC run in the kernel: an MT50 build costs ~30 s; MT-SAC on MT50 is checked by
    # benchmarks/all_algorithms.py, the pool of workers by test_study, film_run by 01 and 03.
    "05_mt50.ipynb": dict({k: v for k, v in _SHORT.items() if k != "batch_size_per_task"}, steps=40, seeds=[1],
                          batch_size_per_task=2, methods=["tsac"], workers=1, film=False),
    "06_results.ipynb": dict(reps=50, video_size=24),  # plus the folders test_results_notebook makes
}
"""Parameters that make each notebook finish in seconds to a minute (the notebooks' defaults are the real runs)."""


def test_every_notebook_has_a_tiny_parameter_set_and_no_outputs():
    found = sorted(p.name for p in NOTEBOOKS.glob("*.ipynb"))
    assert found == sorted(TINY)
    for name in found:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), f"{name} has outputs"
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1, f"{name} needs exactly one cell tagged 'parameters'"


CHAPTERS = sorted(set(TINY) - {"06_results.ipynb"})

EXPECTED = {
    "01_sac_single_task.ipynb": [
        r"largest entropy of a 4-d tanh-squashed Gaussian: 2\.735 nats",
        r"sampled there with networks\.squashed_sample: -mean log pi = 2\.7\d\d",  # the sampler agrees
        r"random actions .* steps in the goal region 0",
        r"terminal d +\[0\. 0\. 0\. 0\. 0\. 0\. 0\. 0\.\]",  # time limits are bootstrapped
        r"reward_version: 'v1' -> 'v2'",  # how the run differs from the paper's setting
        r"tsac-diagnosis: MT-SAC with one-hot task id, 3 seeds, 30,000 steps differs from this run in: .*goals",
        r"SAC +60 steps per task in",
    ],
    "02_baselines_mt10.ipynb": [
        # CARE's untrained attention, seeded: near uniform (0.227 to 0.289 under seeds 0 to 3, on reach-v3 and
        # MT10; the range admits any initialisation within 0.05 of 0.25)
        r"row sums: 1\.0000 to 1\.0000 \(expected 1\); weights 0\.(2\d\d) to 0\.(2\d\d|300) \(uniform: 0\.25\)",
        r"row sums: 1\.0000 to 1\.0000 \(expected 1\)\n",  # Soft Modularization's routing
        r"plain mean: \[0\.0, 0\.5\]   PCGrad: \[0\.25, 0\.75\]",
        r"(?m)^MT-SAC with one-hot task id +0\.00", r"(?m)^CARE +0\.00", r"(?m)^Soft-Mod +0\.00",
        r"(?m)^PCGrad +0\.00",  # each method by its one name (tsac_lite.experiments.styles)
        r"tsac-diagnosis: MT-SAC with one-hot task id, 3 seeds, 30,000 steps\n +differs from MT-SAC with one-hot "
        r"task id here in",
        r"(?m)^PCGrad +40 steps per task in",
    ],
    "03_tsac_mt10.ipynb": [
        r" 0\.60   \[\+0\.20, \+1\.00\] +delta in \[-1\.00, -0\.21\] +0\.60",  # from 1/2 on: inward only
        r" 1\.00   \[\+1\.00, \+1\.00\] +none +1\.00",  # only |a_hat| = 1 ignores delta
        r"fresh SP log-std -\d+\.\d \(expected -9",
        r"expected y = r - gamma x \d+\.\d = -\d+\.\d on average; computed mean y = -\d+\.\d",
        r"sp_value = \(alpha_sp \* log_prob_sp - q_edit\)\.mean\(\)  # Eq\. 9a",  # the library's lines, printed
        r"acp_value = \(alpha_acp \* log_prob_acp \+ distance - lam \* q_sparse_edit\)\.mean\(\)  # Eq\. 9b",
        r"sp_loss +-?\d+\.\d+ +yes +yes +yes +phi \(SP\) alone",  # the graph reaches all; the update steps one
        r"acp_loss +-?\d+\.\d+ +yes +yes +yes +psi \(ACP\) alone",
        r"reference +lambda 0\.2 vs 5 \(Eq\. 9b only\) +equal +moved differently +equal",  # the gradient paths
        r"reference +log alpha_sp -1 vs 1 \(Eq\. 9a only\) +moved differently +equal +equal",
        r"fused +lambda 0\.2 vs 5 \(Eq\. 9b only\) +equal +moved differently +equal",
        r"fused +log alpha_sp -1 vs 1 \(Eq\. 9a only\) +moved differently +equal +equal",
        r"first batch \(no success\): Lambda = mean R_s \+ c = -0\.50, lambda 1\.00 -> 1\.25",
        r"algo: 'tsac-care' -> 'tsac'",
        r"tsac\.budget: -0\.5\n +tsac\.lambda_init: 1\.0",  # the package's choices, named
        r"(?m)^TSAC \(MT-SAC trunk\) +0\.00",  # the success table names the trunk
        r"(?m)^MT-SAC with one-hot task id +0\.00",
        r"cpu-mt10: TSAC \(MT-SAC trunk\), 3 seeds, 20,000 steps \(reached 40 steps after",
        r"differs from TSAC \(MT-SAC trunk\) here in: .*tsac\.acp_init_temperature: 0\.05 -> None",
        r"this run at 40 steps: solved \d+ of 10 \(",
        r"the committed TSAC \(on CARE\) at 150,000 steps: solved \d+ of 10 \(",
    ],
    "04_ablation_editing.ipynb": [
        r"sp_dominated +0\.25 +0\.50\n", r"acp_dominated +0\.67 +0\.50\n", r"equal +0\.42 +0\.25\n",
        r"softclip +0\.24 +0\.00\n",  # 4.2: authority and share at the bound
        r"(not yet: seeds at 150k steps per task: sp_dominated 3 of 3|Fig\. 6's ordering \(sp_dominated above)",
        r"  sp_dominated: at 150,000 steps \(last 5 evaluations, 3 seeds\) the composed policy scores \d\.\d\d",
        r"tsac-diagnosis: softclip, 3 seeds, 30,000 steps \(softclip\)\n +differs from the softclip run",
        r"at the last evaluation:\nediting +delta_det_abs +delta_abs +hinge_active +clip_saturation +acp_entropy\n"
        r"sp_dominated .*\nacp_dominated .*\nequal .*\nsoftclip .*\n",
    ],
    "05_mt50.ipynb": [
        r"MT10: 10 tasks, a batch of 20 transitions \(2 to 2 per task\)",
        r"MT50: 50 tasks, a batch of 100 transitions \(2 to 2 per task\)",
        r"MT50 / MT10 per update: \d+\.\dx",
        r"MT50/tsac/seed1 +new +0 / 40 steps",
        r"committed MT50 runs to compare with: none yet",
        r"TSAC \(MT-SAC trunk\) +final",
        r"TSAC \(MT-SAC trunk\), seed 1 +40 steps per task in",
    ],
}
"""What each chapter must print at the TINY parameters (regular expressions, searched in its text outputs)."""


def _text_outputs(path: Path) -> str:
    nb = nbformat.read(path, as_version=4)
    return "".join(o.get("text", "") for c in nb.cells for o in c.get("outputs", []))


@pytest.mark.parametrize("name", CHAPTERS)
def test_notebook_executes_and_prints_what_it_teaches(tmp_path, name):
    params = dict(TINY[name], out_dir=str(tmp_path / "run"), committed_dir=COMMITTED)
    if name == "03_tsac_mt10.ipynb":  # a Table I study with an exported policy, for the video of the trained TSAC
        _table1_study(tmp_path / "table1")
        params["trained_dir"] = str(tmp_path / "table1")
    papermill.execute_notebook(str(NOTEBOOKS / name), str(tmp_path / name), parameters=params, cwd=str(tmp_path),
                               progress_bar=False, kernel_name="python3")
    assert list((tmp_path / "run").rglob("metrics.csv")), "the notebook trained nothing"
    text = _text_outputs(tmp_path / name)
    missing = [pattern for pattern in EXPECTED[name] if not re.search(pattern, text)]
    assert not missing, f"{name} did not print {missing}"
    nb = nbformat.read(tmp_path / name, as_version=4)
    results = [o.get("data", {}).get("text/plain", "") for c in nb.cells for o in c.get("outputs", [])
               if o.get("output_type") == "execute_result"]
    assert not [r for r in results if "torch._C.Generator" in r], "a cell shows a stray return value"
    if name == "03_tsac_mt10.ipynb":  # the figure and both videos, ten labelled 48-pixel tiles in a 4 x 3 grid
        import mediapy

        assert (tmp_path / "run" / "success.png").stat().st_size > 10_000
        for video in ("rollout.mp4", "trained.mp4"):
            frames = mediapy.read_video(tmp_path / "run" / video)
            assert frames.shape[1:] == (144, 192, 3) and len(frames) >= 5, (video, frames.shape)


def _markdown(name: str) -> list[str]:
    return [c.source for c in nbformat.read(NOTEBOOKS / name, as_version=4).cells if c.cell_type == "markdown"]


@pytest.mark.parametrize("name", CHAPTERS)
def test_each_chapter_says_what_it_teaches_how_long_it_takes_and_has_exercises(name):
    first = _markdown(name)[0]
    for heading in ("**What you will learn**", "**What it runs**", "**How long**", "**The paper's horizon**"):
        assert heading in first, f"{name}'s first cell lacks {heading}"
    assert re.search(r"\*\*How long\*\*[^\n]*2-core[^*]*?\d+(\.\d+)? (s|min)\b", first), "no measured run time"
    exercises = next(m for m in _markdown(name) if m.startswith("## Exercises"))
    items = re.findall(r"(?m)^\d\. \*\*", exercises)
    assert 2 <= len(items) <= 3 and exercises.count("<summary>Answer</summary>") == len(items)


def test_quoted_code_is_the_librarys():
    """A ```python block under a named module (`src/tsac_lite/algos/x.py`) repeats that module's lines verbatim."""
    root = NOTEBOOKS.parent
    quoted = 0
    for name in CHAPTERS:
        for source in _markdown(name):
            quote = r"`(src/tsac_lite/[\w/]+\.py)`[^`]*(?:`[^`]*`[^`]*)*?:\n\n```python\n(.*?)```"
            for module, block in re.findall(quote, source, flags=re.S):
                lines = {line.strip() for line in (root / module).read_text().splitlines()}
                stale = [line for line in block.splitlines() if line.strip() and line.strip() not in lines]
                assert not stale, f"{name} quotes lines that {module} no longer has: {stale}"
                quoted += 1
    assert quoted >= 3  # CARE, Soft Modularization, PCGrad


TABLE1_SUCCESS = {"tsac": (1.0, 1.0), "care": (1.0, 0.0), "mtsac": (0.0, 0.0), "mtsac-one-hot": (0.0, 1.0),
                  "softmod": (0.0, 1.0), "pcgrad": (1.0, 0.0)}
"""Each method's success on reach-v3 and push-v3 in the synthetic Table I study."""


def _table1_study(folder, name="table1-mt10-cpu", success=TABLE1_SUCCESS):
    """A Table I study folder as the study writes it, at 150k: by default TSAC solves both tasks, CARE one, MT-SAC
    none, and the first TSAC seed's final policy exported (an untrained agent's weights: the video is what is
    checked)."""
    import json

    from tsac_lite.experiments import study as study_lib
    from tsac_lite.experiments.catalogue import STUDIES
    from tsac_lite.run.agents import make_agent
    from tsac_lite.run.config import to_dict
    from tsac_lite.run.envs import task_names
    from tsac_lite.run.policy import save_policy

    folder.mkdir(parents=True)
    (folder / study_lib.STUDY_FILE).write_text(json.dumps(STUDIES[name].to_dict()))
    specs = {(s.method, s.seed): s for s in study_lib.plan(STUDIES[name])}
    tasks = ("reach-v3", "push-v3")
    for (method, _), spec in specs.items():
        per_task = success[method]
        run = folder / spec.path
        log = MetricsLog(run / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        alone = {"eval_success_sp": 0.5, "eval_success_sp/reach-v3": 1.0, "eval_success_sp/push-v3": 0.0,
                 "delta_det_abs": 0.6, "clip_saturation": 0.5} if method == "tsac" else {}  # the SP alone: reach
        for step in (147_000, 150_000):
            log.append({"env_steps": step, "eval_success": sum(per_task) / 2,
                        **{f"eval_success/{t}": v for t, v in zip(tasks, per_task)}, **alone})
        (run / "config.json").write_text(json.dumps(to_dict(spec.config)))
    spec = specs["tsac", 1]
    agent = make_agent(spec.config, 49, 4, 10)
    save_policy(agent, spec.config, folder / spec.path, dims={"obs_dim": 49, "act_dim": 4, "num_tasks": 10},
                task_names=task_names("MT10"), step=150_000)


def _robust_scores(folder):
    """robust_score.json beside every final policy of a :func:`_table1_study` folder, as ``evaluate --robust --save``
    writes it: the protocol's episode as the metrics have it, the perturbed score a little lower for TSAC."""
    import json

    perturbed = {"tsac": (0.9, 0.8), "care": (0.8, 0.0), "mtsac": (0.0, 0.0), "mtsac-one-hot": (0.0, 0.9),
                 "softmod": (0.0, 0.7), "pcgrad": (0.6, 0.0)}
    protocol = TABLE1_SUCCESS
    for method in perturbed:
        for seed in (1, 2, 3):
            scores = {name: dict(zip(("reach-v3", "push-v3"), values[method]))
                      for name, values in (("protocol", protocol), ("perturbed", perturbed))}
            (folder / "MT10" / method / f"seed{seed}" / "robust_score.json").write_text(
                json.dumps({"step": 150_000, "episodes": 10, "noise": 1e-4, "scores": scores}))


def test_results_notebook_puts_our_runs_beside_the_papers_tables(tmp_path):
    """06 leads with a Table I study (a synthetic one at 150k), then reads the committed reduced-horizon study and a
    study folder at the paper's horizon (a synthetic one)."""
    paper_horizon = tmp_path / "paper-short"
    for seed, success in ((1, 0.5), (2, 0.3)):
        log = MetricsLog(paper_horizon / "MT10" / "tsac" / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for step in (75_000, 150_000):
            log.append({"env_steps": step, "eval_success": success, "eval_success/reach-v3": success})
    _table1_study(tmp_path / "table1")
    _robust_scores(tmp_path / "table1")
    # Under V2 rewards: TSAC and one-hot MT-SAC solve one task of two, CARE and MT-SAC none.
    _table1_study(tmp_path / "table1-v2", "table1-v2-mt10-cpu", {"tsac": (1.0, 0.0), "care": (0.0, 0.0),
                                                                  "mtsac": (0.0, 0.0), "mtsac-one-hot": (1.0, 0.0)})
    name = "06_results.ipynb"
    params = dict(TINY[name], runs_dir=str(paper_horizon), table1_dir=str(tmp_path / "table1"), window=1,
                  table1_v2_dir=str(tmp_path / "table1-v2"), out_dir=str(tmp_path / "out"),
                  committed_dir=COMMITTED)  # results_dir: the committed one
    papermill.execute_notebook(str(NOTEBOOKS / name), str(tmp_path / name), parameters=params, cwd=str(tmp_path),
                               progress_bar=False, kernel_name="python3")
    text = "".join(o.get("text", "") for c in nbformat.read(tmp_path / name, as_version=4).cells
                   for o in c.get("outputs", []))
    # 6.1, the Table I study: its settings, the cells beside the paper's, the outcome in one line, the video.
    assert "batch_size_per_task: 128 -> 64" in text and "sac.hidden_sizes: (400, 400, 400) -> (256, 256, 256)" in text
    assert re.search(r"^TSAC +0\.390 ± 0\.115 +1\.000 ± 0\.000 +1\.000 ± 0\.000 +3 of 3", text, re.M)
    assert re.search(r"^MT10/mtsac/seed3 +complete +150,000 +0\.000 +0\.000", text, re.M)  # where each run stands
    assert "MT-SAC, no task id, as in mtrl  0.198 ± 0.068" in text
    # One-hot MT-SAC, trained beside them, gets a row of its own and no paper cell.
    assert re.search(r"^MT-SAC with one-hot task id +\S+ +0\.500 ± 0\.000 +0\.500 ± 0\.000 +3 of 3", text, re.M)
    # All five Table I methods at 150k: TSAC is judged against every baseline.
    assert ("outcome: confirms Table I's ordering (TSAC above CARE, MT-SAC, Soft-Mod and PCGrad) at 150k steps per "
            "task, at CPU scale: mean success over the last 5 evaluations TSAC 1.00 (paper 0.390), CARE 0.50 (paper "
            "0.260), Soft-Mod 0.50 (paper 0.180), PCGrad 0.50 (paper 0.276), MT-SAC 0.00 (paper 0.198)") in text
    assert "P(TSAC > CARE) at step 150,000" in text and "P(TSAC > MT-SAC with one-hot task id) at step 150,000" in text
    assert "critic-loss spikes (over 100x the run's median): none" in text  # none in these runs' metrics
    assert "step 150,000: solved" in text and (tmp_path / "out" / "table1_tsac.mp4").exists()
    assert "P(TSAC > CARE) at step 150,000, last 5, seeds [1, 2, 3]" in text  # paired by seed
    # Soft Modularization and PCGrad: rows of their own beside their paper cells, and a probability each.
    assert re.search(r"^Soft-Mod +0\.180 ± 0\.108 +0\.500 ± 0\.000 +0\.500 ± 0\.000 +3 of 3", text, re.M)
    assert "P(TSAC > PCGrad) at step 150,000" in text and "P(TSAC > Soft-Mod) at step 150,000" in text
    # The cells both ways: the protocol's episode and the robust score, with its interval and an outcome under each.
    assert re.search(r"^TSAC +0\.390 ± 0\.115 +1\.000 ± 0\.000 +0\.850 ± 0\.000 +0\.\d{3} to 0\.\d{3} +3 of 3",
                     text, re.M)
    assert "outcome under the paper's protocol (one episode per task): confirms" in text
    assert "outcome under the robust score (10 perturbed episodes per task): confirms" in text
    # What the correction adds: the composed policy (both tasks) against the SP alone (reach only), every seed.
    assert ("TSAC on CARE: at 150,000 steps (last 5 evaluations, 3 seeds) the composed policy scores 1.00 ± 0.00 and "
            "the SP alone 0.50 ± 0.00: the correction adds 0.50 ± 0.00, above the SP alone on 3 of 3 seeds") in text
    assert re.search(r"^push-v3 +1\.00 +0\.00 *$", text, re.M)
    # How soon each method reaches a level: TSAC (1.0 from 147k) at once, MT-SAC (0 throughout) never.
    assert re.search(r"^TSAC +3 +147,000 +147,000 +147,000 *$", text, re.M)
    assert re.search(r"^MT-SAC, no task id, as in mtrl +3 +— +— +— *$", text, re.M)
    # The reading of the committed runs is printed from them.
    assert re.search(r"MT-SAC, no task id, as in mtrl +0\.000 against 0\.198: 0\.0 x the paper's", text)
    # 6.2 onwards: one reference table of the paper's cells, ours beside them where they exist.
    assert "0.390 ± 0.115  0.400 ± 0.100" in text  # Table I, TSAC on MT10: the paper's cell, then ours
    assert "mtsac-gap-mt10" in text  # 6.3 reads the MT-SAC gap study, or says it is not there yet
    if (Path(COMMITTED) / "mtsac-gap-mt10" / "study.json").exists():  # and where each variant loses, task by task
        assert re.search(r"^reach-v3 +\S+ +(\d\.\d\d +){4}$", text.split("each task's success")[1], re.M)
    # ... and the Table I study at mtrl's evaluation cadence, which these runs (147k and 150k only) do not have
    assert "table1 cannot be read at mtrl's cadence: CARE: no evaluation at steps [30000, 60000" in text
    # ... and Table I again under V2 rewards: each cell in both settings beside the paper's, and its outcome line.
    assert re.search(r"^TSAC +0\.390 ± 0\.115 +1\.000 ± 0\.000 +0\.500 ± 0\.000 +0\.500 +3 of 3 +3 of 3", text, re.M)
    assert re.search(r"^CARE +0\.260 ± 0\.062 +0\.500 ± 0\.000 +0\.000 ± 0\.000 +0\.000 +3 of 3 +3 of 3", text, re.M)
    assert re.search(r"^MT10/care/seed3 +complete +150,000", text.split("table1-v2-mt10-cpu: ")[1], re.M)
    assert re.search(r"^MT-SAC with one-hot task id +— +0\.500 ± 0\.000 +0\.500 ± 0\.000 +1\.000 +3 of 3", text, re.M)
    assert ("outcome under V2 rewards: confirms Table I's ordering (TSAC above CARE and MT-SAC) at 150k steps per "
            "task, at CPU scale: mean success over the last 5 evaluations TSAC 0.50 (paper 0.390), CARE 0.00") in text
    assert "tsac.acp_init_temperature: 0.05 -> None" not in text.split("other differences from the paper")[1].split(
        "TSAC settings the paper gives no value for")[0]  # the package's choice is not listed as the paper's
    assert "P(TSAC (MT-SAC trunk) > MT-SAC with one-hot task id) at step 20,000" in text
    assert "max_episode_steps: 150 -> 500" not in text and "reward_version: 'v1' -> 'v2'" in text
    assert "has no study.json: check by hand" in text
    assert "tsac-diagnosis: 30,000 steps per task, seeds [1, 2, 3]" in text  # the appendix reads the diagnosis
    assert "tsac-diagnosis-mt10: 30,000 steps per task, seeds [1, 2, 3]" in text  # and its MT10 part
    assert "acp-alpha-0.05" in text


STALE_WHEN_COMPLETE = ("growing", "as far as it has come", "shown once that seed", "until it finishes")
"""Words a notebook may use of a committed study only while it is still training."""


def test_notebook_claims_about_committed_data_hold():
    """What the notebooks' text says of the committed studies is true of them: no word of a study still growing once
    its Table I runs are complete, and the readings the text states (MT-SAC without the task id the cell furthest
    from its paper cell, above it and level with or above TSAC) hold on the committed runs."""
    from tsac_lite.experiments import statistics, study_curves, study_record, tables

    folder = Path(COMMITTED) / "table1-mt10-cpu"
    states = {row["run"]: row["state"] for row in study_record.progress_table(folder)}
    table1 = [run for run in states if run.split("/")[1] in ("tsac", "care", "mtsac")]
    if all(states[run] == "complete" for run in table1):
        for name in sorted(TINY):
            for source in _markdown(name):
                stale = [word for word in STALE_WHEN_COMPLETE if word in source.lower()]
                assert not stale, f"{name} says {stale} of a complete study: {source[:120]!r}"
    cells = {r["paper_method"]: r for r in tables.table1_cells(study_curves.load_curves(folder, reached=150_000))
             if r["paper_method"] in tables.TABLE1_PAPER_METHODS}
    ran = [m for m in tables.TABLE1_PAPER_METHODS if cells[m]["seeds"]]  # the Table I rows with seeds at 150k
    if {"TSAC", "CARE", "MT-SAC"} <= set(ran):
        ratio = {m: cells[m]["last_mean"] / cells[m]["paper_mean"] for m in ran}
        assert max(ratio, key=lambda m: abs(np.log(ratio[m]))) == "MT-SAC" and ratio["MT-SAC"] > 1.5
        assert cells["MT-SAC"]["last_mean"] >= cells["TSAC"]["last_mean"] - cells["TSAC"]["last_stderr"]
    # 04 reads the committed reach-v3 comparison as softclip ahead of sp_dominated on every seed.
    reading = next(s for s in _markdown("04_ablation_editing.ipynb") if "What the committed runs say" in s)
    if "on every seed" in reading:
        rows = {r["method"]: r for r in tables.variant_table(Path(COMMITTED) / "tsac-diagnosis", steps=30_000)}
        sp, soft = rows["tsac"]["late_by_seed"], rows["softclip"]["late_by_seed"]
        assert sp.keys() == soft.keys() and all(soft[s] > sp[s] for s in sp)
    # 02 and 03 read the committed Table I curves as MT-SAC without the task id level with or above TSAC on CARE for
    # most of the 150k steps.
    curves = {c.algo: c for c in study_curves.load_curves(folder, reached=150_000).values() if c.algo in ("tsac-care",
                                                                                                        "mtsac")}
    if len(curves) == 2 and not curves["mtsac"].one_hot_input:
        tsac, mtsac = (statistics.smooth(curves[a].success, 5).mean(0) for a in ("tsac-care", "mtsac"))
        assert (mtsac >= tsac).mean() > 0.5


def test_notebooks_import_tsac_lite_before_torch():
    """Importing tsac_lite first sets the package's OpenMP spin count (``tsac_lite.SPIN_COUNT``) before torch loads
    its OpenMP runtime, as the command line does; a notebook that imports torch first trains without it."""
    for name in sorted(TINY):
        code = "\n".join(c.source for c in nbformat.read(NOTEBOOKS / name, as_version=4).cells
                         if c.cell_type == "code")
        first = re.search(r"(?m)^(import tsac_lite\b|import torch\b|from torch\b|from tsac_lite\b)", code)
        assert first and first.group(1) == "import tsac_lite", f"{name} imports {first and first.group(1)} first"


def test_chapter_one_tables_each_chapters_settings_as_its_parameters_have_them():
    """The table of 1.6 says, for every chapter, the defaults its parameters cell sets."""
    table = next(s for s in _markdown("01_sac_single_task.ipynb") if "Each chapter's settings" in s)
    rows = {int(line.split("|")[1]): [c.strip() for c in line.split("|")[1:-1]]
            for line in table.splitlines() if re.match(r"^\| \d ", line)}
    assert sorted(rows) == [1, 2, 3, 4, 5, 6]
    for name in CHAPTERS:
        chapter = int(name[:2])
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        params: dict = {}
        exec(next(c.source for c in nb.cells if "parameters" in c.metadata.get("tags", [])), params)
        _, benchmark, goals, rewards, episode, networks, steps, _ = rows[chapter]
        expected_benchmark = params.get("benchmark", params.get("task", "MT50" if chapter == 5 else None))
        assert benchmark.startswith(expected_benchmark), (name, benchmark)
        assert goals.startswith(params.get("goals", "random")), (name, goals)
        assert rewards.startswith("v2") and episode.startswith(str(params["max_episode_steps"])), name
        hidden = params["hidden_sizes"]
        assert networks.startswith(f"{hidden[0]} x {len(hidden)}, {params['batch_size_per_task']}"), (name, networks)
        assert steps == f"{params['steps']:,}", (name, steps)
    study = json.loads((Path(COMMITTED) / "table1-mt10-cpu" / "study.json").read_text())
    _, _, goals, rewards, episode, networks, steps, _ = rows[6]
    o = study["overrides"]
    assert goals.startswith(o["goals"]) and rewards.startswith(o["reward_version"]) and steps == f"{study['steps']:,}"
    assert networks.startswith(f"{o['sac.hidden_sizes'][0]} x 3, {o['batch_size_per_task']}")
    assert episode.startswith(str(o["max_episode_steps"]))
