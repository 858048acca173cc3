import re
from pathlib import Path

import numpy as np
import pytest

from tsac_lite.results import at_step, best, mean_and_stderr, paper_results, smooth

PAPER = Path(__file__).resolve().parents[2] / "shared" / "paper" / "tsac.tex"


def test_smooth_trailing_by_hand():
    np.testing.assert_allclose(smooth(np.array([0.0, 1.0, 0.0, 1.0, 1.0]), window=2), [0.0, 0.5, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(smooth(np.array([[3.0, 0.0, 0.0]]), window=3), [[3.0, 1.5, 1.0]])
    np.testing.assert_allclose(smooth(np.array([2.0, 4.0]), window=1), [2.0, 4.0])
    with pytest.raises(ValueError, match="window=0"):
        smooth(np.ones(3), window=0)


def test_mean_and_stderr_by_hand():
    mean, se = mean_and_stderr(np.array([[0.2, 1.0], [0.4, 1.0], [0.6, 1.0], [0.8, 1.0]]))
    np.testing.assert_allclose(mean, [0.5, 1.0])
    # std(ddof=1) of 0.2, 0.4, 0.6, 0.8 = sqrt(0.2 / 3); / sqrt(4)
    np.testing.assert_allclose(se, [np.sqrt(0.2 / 3) / 2, 0.0])
    np.testing.assert_allclose(mean_and_stderr(np.array([[0.3, 0.7]]))[1], [0.0, 0.0])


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
