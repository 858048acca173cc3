"""Golden runs: a short fixed-seed training of every algorithm must write exactly the metrics.csv committed in
``tests/golden/`` (timing columns aside), so that a change meant to leave training untouched provably does.

A change that alters what training computes must regenerate these files on purpose and say so:

    GOLDEN_UPDATE=1 python -m pytest tests/test_golden.py
"""

import csv
import os
from pathlib import Path

import pytest
from conftest import TIMING_COLUMNS, tiny_config

from tsac_lite.run.training import train

GOLDEN = Path(__file__).resolve().parent / "golden"
ALGOS = ["mtsac", "care", "pcgrad", "softmod", "tsac", "tsac-care"]
BENCHMARKS = {"pcgrad": "MT10"}
"""One task is enough to pin an update's numerics, except PCGrad's projection between tasks."""


def golden_config(algo: str):
    """Two evaluations, two checkpoints, 80 updates with tiny networks: seconds per algorithm."""
    return tiny_config(algo=algo, benchmark=BENCHMARKS.get(algo, "reach-v3"), steps=100, warmup_steps=20,
                       eval_every=50, checkpoint_every=40, batch_size_per_task=8, seed=3)


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


@pytest.mark.parametrize("algo", ALGOS)
def test_golden_run_writes_the_committed_metrics(tmp_path, algo):
    run = train(golden_config(algo), tmp_path / algo, progress=False)
    got = run / "metrics.csv"
    expected = GOLDEN / f"{algo}.csv"
    if os.environ.get("GOLDEN_UPDATE") == "1":
        expected.write_text(got.read_text())
    assert expected.exists(), f"{expected} is missing: create it with GOLDEN_UPDATE=1"
    want, have = _rows(expected), _rows(got)
    assert len(want) == len(have)
    for w, h in zip(want, have):
        diff = {k: (w[k], h.get(k)) for k in w if w[k] != h.get(k)}
        assert not diff, f"{algo} at step {w['env_steps']}: (golden, now) = {diff}"
