"""How far the golden runs (``tests/test_golden.py``) move under another CPU's arithmetic, and under real changes.

The tolerance of the suite's cross-machine comparisons (``tests/crossmachine.py``) must pass the first and fail the
second. Each set of runs trains the golden configs in a fresh process and compares every value of its metrics.csv
(timing columns aside) with the committed file, by ``crossmachine.relative_difference``:

* ``ATEN_CPU_CAPABILITY=default`` and ``=avx2``: ATen dispatches as on a CPU without AVX2 (or without AVX-512), the
  unchanged code; a stand-in for another processor;
* four deliberate changes, applied here by monkeypatching (the package's source is left as it is): the critic's
  learning rate changed in its third digit (3.00e-4 -> 3.01e-4); the TD target computed with the online critic
  instead of the target critic; TSAC's SP action fed to the ACP's loss without ``detach`` (TSAC runs only); and the
  first task's temperature(s) held at their value, so that its temperature update is skipped.

One line per run and set: the largest relative difference of any value, its column and the largest absolute one;
then per set the largest (drift) or smallest (changes) of those. ``--sets`` and ``--runs`` choose fewer than all six
sets and all twelve runs:

    python benchmarks/golden_margins.py --jobs 2 | tee benchmarks/results/golden_margins.txt
"""

from __future__ import annotations

import argparse
import csv
import inspect
import math
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = ROOT / "tests"
TIMING = ("wall_time", "steps_per_second")
TSAC_RUNS = ["tsac", "tsac-care", "table1-mt10-cpu-tsac"]
SETS = {
    "ATEN_CPU_CAPABILITY=default": ("default", "none", None),
    "ATEN_CPU_CAPABILITY=avx2": ("avx2", "none", None),
    "critic_lr 3.00e-4 -> 3.01e-4": (None, "lr", None),
    "TD target from the online critic": (None, "online_target", None),
    "TSAC: SP action not detached in the ACP loss": (None, "detach", TSAC_RUNS),
    "first task's temperature update skipped": (None, "temp_skip", None),
}
"""Name -> (ATEN_CPU_CAPABILITY or None, change, runs or None for all twelve)."""


def golden_names() -> list[str]:
    sys.path.insert(0, str(TESTS))
    import test_golden as tg

    return tg.ALGOS + [f"{tg.TABLE1_STUDY}-{m}" for m in tg.TABLE1_GOLDEN]


def apply_change(change: str) -> None:
    """Monkeypatch the package in this process with ``change`` (see the module docstring)."""
    from tsac_lite.algos import sac as sac_lib
    from tsac_lite.algos import tsac as tsac_lib
    from tsac_lite.algos.networks import soft_update

    def wrap_update(cls, before, after):
        original = cls.update

        def update(self, batch):
            state = before(self)
            metrics = original(self, batch)
            after(self, state)
            return metrics
        cls.update = update

    if change == "online_target":
        def swap_in(self):
            target = self.critic_target
            self.critic_target = self.critic
            return target

        def swap_back(self, target):
            self.critic_target = target
            soft_update(self.critic_target, self.critic, self.cfg.tau)
        for cls in (sac_lib.MTSAC, tsac_lib.TSAC):
            wrap_update(cls, swap_in, swap_back)
    elif change == "temp_skip":
        def temperatures(self):
            return [p for name, p in self.named_parameters() if name.startswith("log_alpha")]

        def keep(self):
            return [p[0].detach().clone() for p in temperatures(self)]

        def restore(self, kept):
            for p, value in zip(temperatures(self), kept):
                p.data[0] = value
        for cls in (sac_lib.MTSAC, tsac_lib.TSAC):
            wrap_update(cls, keep, restore)
    elif change == "detach":
        source = textwrap.dedent(inspect.getsource(tsac_lib.TSAC.policy_losses))
        if "fixed_hat = a_hat.detach()" not in source:
            raise SystemExit("TSAC.policy_losses holds no 'fixed_hat = a_hat.detach()' to take the detach from")
        namespace = dict(vars(tsac_lib))
        exec(compile(source.replace("fixed_hat = a_hat.detach()", "fixed_hat = a_hat"), "changed", "exec"), namespace)
        tsac_lib.TSAC.policy_losses = namespace["policy_losses"]
    else:
        assert change in ("none", "lr"), change


def train_set(change: str, names: list[str], out: Path) -> None:
    """In this process: train each golden run ``names`` with ``change`` and copy its metrics.csv to ``out``."""
    sys.path.insert(0, str(TESTS))
    import test_golden as tg

    from tsac_lite.run.training import train

    apply_change(change)
    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        cfg = (tg.table1_config(name.removeprefix(f"{tg.TABLE1_STUDY}-")) if name.startswith(tg.TABLE1_STUDY)
               else tg.golden_config(name))
        if change == "lr":
            assert cfg.sac.critic_lr == 3e-4
            cfg.sac.critic_lr = 3.01e-4
        with tempfile.TemporaryDirectory() as d:
            run = train(cfg, Path(d) / name, progress=False)
            shutil.copy(run / "metrics.csv", out / f"{name}.csv")


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def compare(folder: Path) -> dict[str, tuple[float, str, float]]:
    """Per run in ``folder``: (largest relative difference, its column, largest absolute difference) to the golden."""
    sys.path.insert(0, str(TESTS))
    from crossmachine import relative_difference

    found = {}
    for path in sorted(folder.glob("*.csv")):
        want, have = _rows(TESTS / "golden" / path.name), _rows(path)
        assert len(want) == len(have) and all(set(w) == set(h) for w, h in zip(want, have)), path
        rel, column, absolute = 0.0, "-", 0.0
        for w, h in zip(want, have):
            for k, a in w.items():
                if a == h[k]:
                    continue
                r = relative_difference(float(a), float(h[k]))
                if r > rel:
                    rel, column = r, k
                if not (math.isnan(float(a)) or math.isnan(float(h[k]))):
                    absolute = max(absolute, abs(float(a) - float(h[k])))
        found[path.stem] = (rel, column, absolute)
    return found


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--jobs", type=int, default=1, help="sets trained at once (one thread each)")
    p.add_argument("--sets", nargs="*", default=list(SETS), help="a subset of the sets, by name")
    p.add_argument("--runs", nargs="*", help="a subset of the golden runs (all twelve by default)")
    p.add_argument("--train", nargs=3, metavar=("CHANGE", "RUNS", "OUT"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.train:
        change, runs, out = args.train
        train_set(change, runs.split(","), Path(out))
        return

    import torch

    from tsac_lite.run.origin import provenance, source_state

    info = provenance()
    print(f"machine: {info['machine']}; torch {torch.__version__}"
          f", ATen dispatches {torch.backends.cpu.get_cpu_capability()}"
          f"; commit {source_state()['commit']}{' (with changes)' if source_state()['dirty'] else ''}")
    names = args.runs or golden_names()
    with tempfile.TemporaryDirectory() as tmp:
        def run_set(name):
            capability, change, runs = SETS[name]
            env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
            if capability is not None:
                env["ATEN_CPU_CAPABILITY"] = capability
            out = Path(tmp) / change / (capability or "native")
            chosen = [n for n in names if runs is None or n in runs]
            done = subprocess.run([sys.executable, __file__, "--train", change, ",".join(chosen), str(out)], env=env)
            return compare(out) if done.returncode == 0 else None

        with ThreadPoolExecutor(args.jobs) as pool:
            results = dict(zip(args.sets, pool.map(run_set, args.sets)))
    for name, found in results.items():
        drift = SETS[name][1] == "none"
        print(f"\n{name}: {'cross-machine drift' if drift else 'a real change'}")
        if found is None:
            print("  not measured: its training failed (its error is above)")
            continue
        for run, (rel, column, absolute) in found.items():
            print(f"  {run:32s} largest relative {rel:9.3g} ({column}), largest absolute {absolute:9.3g}")
        values = [rel for rel, _, _ in found.values()]
        print(f"  {'largest' if drift else 'smallest'} over the runs: {max(values) if drift else min(values):.3g}")


if __name__ == "__main__":
    main()
