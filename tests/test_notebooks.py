"""Every notebook runs top to bottom under papermill at a tiny horizon (one test per notebook)."""

from pathlib import Path

import nbformat
import papermill
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

TINY = {
    "01_sac_single_task.ipynb": dict(steps=60, warmup_steps=20, max_episode_steps=20, eval_every=30, eval_episodes=1,
                                     batch_size_per_task=16, hidden_sizes=[16, 16], video_steps=8),
}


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
    assert (tmp_path / "run" / "metrics.csv").exists()
