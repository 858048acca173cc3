"""The README's figures (``tsac_lite.experiments.figures``) are what ``make figures`` draws from the committed data.

Each plot is drawn again from ``data/results`` and compared with the committed PNG in ``docs/figures`` (RMS of the
pixel difference, matplotlib's image comparison), so a snapshot committed without its figures fails here. The policy
frame renders a rollout (about a minute); it is drawn by the same command and not compared here.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from matplotlib.testing.compare import compare_images

from tsac_lite.experiments import figures

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    assert {p.name for p in figures.draw(out, ROOT / figures.RESULTS, frame=False)} == set(figures.PLOTS)
    return out


@pytest.mark.parametrize("name", figures.PLOTS)
def test_a_committed_figure_is_what_the_committed_data_draws(name, drawn):
    committed = ROOT / figures.OUT / name
    assert committed.exists(), f"{committed} is missing: run make figures"
    assert committed.stat().st_size < 400 * 1024
    difference = compare_images(str(committed), str(drawn / name), tol=2.0)
    assert difference is None, f"{difference}; run make figures to draw the figures from the committed data again"
