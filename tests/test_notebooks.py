"""Every notebook runs top to bottom under papermill at a tiny horizon (one test per notebook)."""

from pathlib import Path

import nbformat
import papermill
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

_SHORT = dict(warmup_steps=20, max_episode_steps=20, eval_every=20, eval_episodes=1, batch_size_per_task=8,
              hidden_sizes=[16, 16])
TINY = {
    "01_sac_single_task.ipynb": dict(_SHORT, steps=60, video_steps=8),
    "02_baselines_mt10.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 runs of each: test_care etc.
    "03_tsac_mt10.ipynb": dict(_SHORT, steps=40, video_steps=5, video_size=48),
    "04_ablation_editing.ipynb": dict(_SHORT, steps=40, benchmark="reach-v3"),  # MT10 is exercised by 03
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


@pytest.mark.parametrize("name", sorted(TINY))
def test_notebook_executes(tmp_path, name):
    params = dict(TINY[name], out_dir=str(tmp_path / "run"))
    papermill.execute_notebook(str(NOTEBOOKS / name), str(tmp_path / name), parameters=params, cwd=str(tmp_path),
                               progress_bar=False, kernel_name="python3")
    assert list((tmp_path / "run").rglob("metrics.csv")), "the notebook trained nothing"
