"""Every notebook runs top to bottom under papermill at a tiny horizon (one test per notebook)."""

from pathlib import Path

import nbformat
import papermill
import pytest

from tsac_lite.checkpoint import MetricsLog

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

_SHORT = dict(warmup_steps=20, max_episode_steps=20, eval_every=20, eval_episodes=1, batch_size_per_task=8,
              hidden_sizes=[16, 16])
TINY = {
    "01_sac_single_task.ipynb": dict(_SHORT, steps=60, video_steps=8),
    "02_baselines_mt10.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 runs of each: test_care etc.
    "03_tsac_mt10.ipynb": dict(_SHORT, steps=40, video_steps=5, video_size=48),
    "04_ablation_editing.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 is exercised by 03
    # One TSAC run in the kernel: an MT50 build costs ~30 s; MT-SAC on MT50 is checked by
    # benchmarks/all_algorithms.py, the pool of workers by test_study, film_run by 01 and 03.
    "05_mt50.ipynb": dict({k: v for k, v in _SHORT.items() if k != "batch_size_per_task"}, steps=40, seeds=[1],
                          batch_size_per_task=2, methods=["tsac"], workers=1, film=False),
    "06_results.ipynb": dict(reps=50),  # plus the folders test_results_notebook makes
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


@pytest.mark.parametrize("name", sorted(set(TINY) - {"06_results.ipynb"}))
def test_notebook_executes(tmp_path, name):
    params = dict(TINY[name], out_dir=str(tmp_path / "run"))
    papermill.execute_notebook(str(NOTEBOOKS / name), str(tmp_path / name), parameters=params, cwd=str(tmp_path),
                               progress_bar=False, kernel_name="python3")
    assert list((tmp_path / "run").rglob("metrics.csv")), "the notebook trained nothing"


def test_results_notebook_puts_our_runs_beside_the_papers_tables(tmp_path):
    """06 reads the committed reduced-horizon study, and a study folder at the paper's horizon (a synthetic one)."""
    paper_horizon = tmp_path / "paper-short"
    for seed, success in ((1, 0.5), (2, 0.3)):
        log = MetricsLog(paper_horizon / "MT10" / "tsac" / f"seed{seed}" / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for step in (75_000, 150_000):
            log.append({"env_steps": step, "eval_success": success, "eval_success/reach-v3": success})
    name = "06_results.ipynb"
    params = dict(TINY[name], runs_dir=str(paper_horizon), window=1)  # results_dir: the committed data/results
    papermill.execute_notebook(str(NOTEBOOKS / name), str(tmp_path / name), parameters=params, cwd=str(tmp_path),
                               progress_bar=False, kernel_name="python3")
    text = "".join(o.get("text", "") for c in nbformat.read(tmp_path / name, as_version=4).cells
                   for o in c.get("outputs", []))
    assert "0.390 ± 0.115  0.400 ± 0.100" in text  # Table I, TSAC on MT10: the paper's cell, then ours
    assert "P(TSAC (MT-SAC trunk) > MT-SAC) at step 20,000" in text and "max_episode_steps: 500 -> 150" in text
    assert "has no study.json: check by hand" in text
    assert "tsac-diagnosis: 30,000 steps per task, seeds [1, 2, 3]" in text  # 6.5 reads the committed diagnosis
    assert "tsac-diagnosis-mt10: 30,000 steps per task, seeds [1, 2, 3]" in text  # and its MT10 part
    assert "acp-alpha-0.05" in text
