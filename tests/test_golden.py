"""Golden runs: a short fixed-seed training of every algorithm must write the metrics.csv committed in
``tests/golden/`` (timing columns aside), so that a change meant to leave training untouched provably does.

Six more pin the ``table1-mt10-cpu`` study's methods at its own settings (shrunk in length and width only; Soft
Modularization's modules keep the study's 256, ``softmod.width``), so a change to a code path that only the benchmark
setting takes is caught too.

``tests/golden/written-by.json`` records what wrote each file (CPU, its flags' digest, ATen's instruction set, torch,
the package's commit). Where this machine computes as that one did, the run must repeat the file exactly; on any
other machine each value must agree to a relative ``crossmachine.RTOL``, chosen between the drift that another
CPU's arithmetic causes and what a real change to an update does (``tests/crossmachine.py`` has the figures). A test
here shows that one such change fails the comparison.

A change that alters what training computes must regenerate these files, and their record, on purpose and say so:

    GOLDEN_UPDATE=1 python -m pytest tests/test_golden.py
"""

import csv
import os
from pathlib import Path

import pytest
from conftest import TIMING_COLUMNS, tiny_config
from crossmachine import RTOL, assert_matches, differences, largest_difference, record_writer, written_by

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
"""What the Table I golden runs shrink of the study's configs (length, widths, batch; Soft Modularization's modules,
``softmod.width``, stay 256); every other field, among them
the benchmark setting (fixed goals, V1 rewards, standard success, running-std rewards, the warm-up burst, Xavier
initialisation, MT-SAC without the task id), is the study's own."""


def table1_config(method: str):
    """The ``table1-mt10-cpu`` study's config of ``method``, shrunk by :data:`SHRUNK` (which sets the seed too)."""
    from tsac_lite.experiments.catalogue import STUDIES
    from tsac_lite.experiments.study import plan
    from tsac_lite.run.config import with_overrides

    spec = next(s for s in plan(STUDIES[TABLE1_STUDY]) if s.method == method and s.seed == 1)
    return with_overrides(spec.config, SHRUNK)


TABLE1_GOLDEN = ("tsac", "care", "mtsac", "mtsac-one-hot", "softmod", "pcgrad")


@pytest.mark.parametrize("algo", ALGOS + [f"{TABLE1_STUDY}-{m}" for m in TABLE1_GOLDEN])
def test_golden_run_writes_the_committed_metrics(tmp_path, algo):
    cfg = (table1_config(algo.removeprefix(f"{TABLE1_STUDY}-")) if algo.startswith(TABLE1_STUDY)
           else golden_config(algo))
    run = train(cfg, tmp_path / algo, progress=False)
    got = run / "metrics.csv"
    expected = GOLDEN / f"{algo}.csv"
    if os.environ.get("GOLDEN_UPDATE") == "1":
        expected.write_text(got.read_text())
        record_writer(GOLDEN, expected.name)
    assert expected.exists(), f"{expected} is missing: create it with GOLDEN_UPDATE=1"
    assert_matches(_rows(expected), _rows(got), written_by(GOLDEN).get(expected.name), f"golden run {algo}",
                   REGENERATE)


REGENERATE = ("If the change is meant to alter what training computes, regenerate the files on purpose: "
              "GOLDEN_UPDATE=1 python -m pytest tests/test_golden.py, then commit tests/golden/ saying why.")


def test_a_learning_rate_changed_in_its_third_digit_fails_the_cross_machine_comparison(tmp_path):
    """The critic's learning rate 3.00e-4 -> 3.01e-4, and nothing else: the mtsac golden run then differs from its
    file far beyond the tolerance that lets another CPU's arithmetic pass."""
    cfg = golden_config("mtsac")
    assert cfg.sac.critic_lr == 3e-4
    cfg.sac.critic_lr = 3.01e-4
    want, have = _rows(GOLDEN / "mtsac.csv"), _rows(train(cfg, tmp_path / "changed", progress=False) / "metrics.csv")
    assert differences(want, have, exact=False)
    assert largest_difference(want, have) > 10 * RTOL


def test_the_comparison_is_exact_on_the_writers_arithmetic_and_within_the_tolerance_elsewhere():
    """A value off in its seventh digit passes another machine's comparison and fails the writer's own; one off in
    its third fails both, and the failure names the writer's machine beside this one and how to regenerate."""
    from crossmachine import this_machine

    want = [{"env_steps": "50", "q": "27.02825164794922", "alpha": "1.0"}]
    drifted = [{"env_steps": "50", "q": "27.02825152873993", "alpha": "1.0"}]
    changed = [{"env_steps": "50", "q": "27.1", "alpha": "1.0"}]
    here, elsewhere = {**this_machine(), "commit": "abc"}, {**this_machine(), "cpu": "AMD EPYC", "commit": "abc"}
    assert_matches(want, drifted, elsewhere, "a run", REGENERATE)
    assert_matches(want, want, here, "a run", REGENERATE)
    with pytest.raises(AssertionError, match="exactly"):
        assert_matches(want, drifted, here, "a run", REGENERATE)
    with pytest.raises(AssertionError) as failure:
        assert_matches(want, changed, elsewhere, "a run", REGENERATE)
    text = str(failure.value)
    assert "step 50 q: committed 27.02825164794922, now 27.1" in text and '"cpu": "AMD EPYC"' in text
    assert f'this machine: {{"cpu": "{this_machine()["cpu"]}"' in text and "GOLDEN_UPDATE=1" in text
