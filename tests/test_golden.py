"""Golden runs: a short fixed-seed training of every algorithm must write exactly the metrics.csv committed in
``tests/golden/`` (timing columns aside), so that a change meant to leave training untouched provably does.

Four more pin the ``table1-mt10-cpu`` study's methods at its own settings (shrunk in length and width only), so a
change to a code path that only the benchmark setting takes is caught too.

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


TABLE1_STUDY = "table1-mt10-cpu"
SHRUNK = {"steps": 60, "warmup_steps": 20, "warmup_updates": 30, "max_episode_steps": 20, "eval_every": 30,
          "checkpoint_every": 20, "batch_size_per_task": 4, "buffer_capacity": 1_000, "sac.hidden_sizes": [16, 16],
          "seed": 3}
"""What the Table I golden runs shrink of the study's configs (length, widths, batch); every other field, among them
the benchmark setting (fixed goals, V1 rewards, standard success, running-std rewards, the warm-up burst, Xavier
initialisation, MT-SAC without the task id), is the study's own."""


def table1_config(method: str):
    """The ``table1-mt10-cpu`` study's config of ``method``, shrunk by :data:`SHRUNK` (which sets the seed too)."""
    from tsac_lite.experiments.catalogue import STUDIES
    from tsac_lite.experiments.study import plan
    from tsac_lite.run.config import with_overrides

    spec = next(s for s in plan(STUDIES[TABLE1_STUDY]) if s.method == method and s.seed == 1)
    return with_overrides(spec.config, SHRUNK)


@pytest.mark.parametrize("algo", ALGOS + [f"{TABLE1_STUDY}-{m}" for m in ("tsac", "care", "mtsac", "mtsac-one-hot")])
def test_golden_run_writes_the_committed_metrics(tmp_path, algo):
    cfg = (table1_config(algo.removeprefix(f"{TABLE1_STUDY}-")) if algo.startswith(TABLE1_STUDY)
           else golden_config(algo))
    run = train(cfg, tmp_path / algo, progress=False)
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
