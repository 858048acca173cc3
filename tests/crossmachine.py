"""Comparing a run's metrics with metrics committed from a run on another machine.

Float32 kernels (ATen's, oneDNN's, MKL's) choose their instructions and blocking by processor, so a fixed-seed run
repeats its metrics digit for digit only where the arithmetic is the one that wrote them. A committed file therefore
carries a record of what wrote it (:func:`this_machine`: CPU model, a digest of its feature flags, the instruction
set ATen dispatches to, torch's version, and the package's commit), kept in a ``written-by.json`` beside it:

* where this machine's arithmetic is the recorded one (:func:`same_arithmetic`), a run must repeat the file exactly;
* elsewhere every value must agree to :data:`RTOL` relative (:data:`ATOL` absolute near zero), and a mismatch
  prints the writer's record beside this machine's and how to regenerate the file on purpose.

How the tolerance was chosen (``docs/reliability.md`` has the commands): on the machine that wrote the goldens, an
Intel Xeon (lscpu: "Intel(R) Xeon(R) Processor", family 6 model 207, AVX-512 and AMX), the ten golden runs were
repeated under ``ATEN_CPU_CAPABILITY=default`` (four also under ``=avx2``), which make ATen's own kernels compute as
on a CPU without AVX2 (or without AVX-512: ``=avx2`` changed no value), and compared with the committed files;
then with four real changes to an update, applied by monkeypatching in ``benchmarks/golden_margins.py``: the
critic's learning rate changed in its third digit (3.00e-4 to 3.01e-4), the TD target computed with the online
critic, TSAC's SP action fed to the ACP's loss without ``detach`` (TSAC runs only), and the first task's
temperature held fixed. :data:`MEASURED` holds the figures, relative differences as :func:`relative_difference`
takes them (the difference over the larger magnitude, floored at :data:`ATOL`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from pathlib import Path

import torch

RTOL = 1e-4
"""Largest relative difference allowed between a value here and the committed one, on another machine's arithmetic."""

ATOL = 1e-6
"""Absolute slack for values near zero (a relative difference is measured against at least this magnitude)."""

MEASURED = {
    "drift: ATEN_CPU_CAPABILITY=default, largest over all ten golden runs": 8.87e-6,
    "drift: ATEN_CPU_CAPABILITY=avx2, largest over mtsac, care, tsac, table1-mt10-cpu-tsac": 0.0,
    "change: critic_lr 3.00e-4 -> 3.01e-4, smallest over nine runs (all but tsac-care)": 3.31e-3,
    "change: TD target from the online critic, smallest over nine runs": 1.99e-2,
    "change: TSAC's SP action not detached in the ACP loss, smallest over tsac, table1-mt10-cpu-tsac": 8.12e-2,
    "change: first task's temperature update skipped, smallest over nine runs": 6.12e-3,
}
"""The figures :data:`RTOL` sits between: the largest relative difference of any value of a run from its golden file
(per set, the largest over the runs for drift, the smallest for a change). ``benchmarks/golden_margins.py`` measures
them; ``benchmarks/results/golden_margins.txt`` holds its printouts. RTOL is 11 times the largest drift and 1/33 of
the smallest change."""

WRITTEN_BY = "written-by.json"
"""The file beside committed metrics that records, per file name, what wrote it."""

ISA_SETTINGS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS", "MKL_CBWR")
"""Environment variables that may change which instructions the kernels use; a set one is part of the record."""


def _cpuinfo() -> tuple[str, list[str]]:
    """The CPU model and its feature flags, from Linux's /proc/cpuinfo (what ``platform`` knows elsewhere)."""
    import platform

    model, flags = None, []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            key = key.strip()
            if key == "model name" and model is None:
                model = value.strip()
            elif key in ("flags", "Features") and not flags:
                flags = sorted(value.split())
    except OSError:
        pass
    return model or platform.processor() or platform.machine() or "unknown CPU", flags


def this_machine() -> dict:
    """What decides this process's float32 arithmetic: CPU model, a digest of its flags, ATen's instruction set,
    torch's version and any of :data:`ISA_SETTINGS` that is set."""
    model, flags = _cpuinfo()
    return {"cpu": model, "cpu_flags_sha256": hashlib.sha256(" ".join(flags).encode()).hexdigest()[:16],
            "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(), "torch": torch.__version__,
            "isa_settings": {k: os.environ[k] for k in ISA_SETTINGS if k in os.environ}}


def writer_record() -> dict:
    """:func:`this_machine` and the package's commit: what a file written now records."""
    from tsac_lite.run.origin import source_state

    state = source_state()
    return {**this_machine(), "commit": state["commit"], "dirty": state["dirty"]}


def same_arithmetic(record: dict) -> bool:
    """Whether this process computes as the machine of ``record`` did (all but the commit equal)."""
    here = this_machine()
    return all(record.get(k) == v for k, v in here.items())


def written_by(folder: Path) -> dict[str, dict]:
    path = folder / WRITTEN_BY
    return json.loads(path.read_text()) if path.exists() else {}


def record_writer(folder: Path, name: str) -> None:
    """Record this machine and commit as the writer of ``folder/name``."""
    records = written_by(folder)
    records[name] = writer_record()
    (folder / WRITTEN_BY).write_text(json.dumps(dict(sorted(records.items())), indent=2) + "\n")


def relative_difference(a: float, b: float) -> float:
    """|a - b| over the larger magnitude, floored at :data:`ATOL` (0 where equal, inf where only one is NaN)."""
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if math.isnan(a) or math.isnan(b):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b), ATOL)


def differences(want: list[dict[str, str]], have: list[dict[str, str]], exact: bool) -> list[str]:
    """Each value of rows ``have`` that differs from ``want`` (exactly, or beyond :data:`RTOL`), as text."""
    if len(want) != len(have):
        return [f"{len(have)} rows where the committed file has {len(want)}"]
    found = []
    for w, h in zip(want, have):
        step = w.get("env_steps")
        if set(w) != set(h):
            found.append(f"step {step}: columns {sorted(set(w) ^ set(h))} in one file only")
            continue
        for k, a in w.items():
            b = h[k]
            if a == b:
                continue
            try:
                rel = relative_difference(float(a), float(b))
            except ValueError:
                rel = math.inf
            if exact or rel > RTOL:
                found.append(f"step {step} {k}: committed {a}, now {b} (relative difference {rel:.3g})")
    return found


def largest_difference(want: list[dict[str, str]], have: list[dict[str, str]]) -> float:
    """The largest :func:`relative_difference` over the values of two files of the same rows and columns."""
    worst = 0.0
    for w, h in zip(want, have, strict=True):
        for k, a in w.items():
            if a != h[k]:
                worst = max(worst, relative_difference(float(a), float(h[k])))
    return worst


def assert_matches(want: list[dict[str, str]], have: list[dict[str, str]], record: dict | None, what: str,
                   regenerate: str) -> None:
    """Assert that rows ``have`` repeat the committed ``want`` of ``what``: exactly where this machine computes as
    ``record``'s did, to :data:`RTOL` elsewhere (and where the file records no writer). ``regenerate`` is the
    sentence a failure ends with: how to write the file anew on purpose, or why it cannot be."""
    exact = record is not None and same_arithmetic(record)
    found = differences(want, have, exact)
    if not found:
        return
    mode = "exactly (this machine computes as the writer did)" if exact else f"to a relative {RTOL:g}"
    lines = [f"{what} differs from the committed file, compared {mode}:", *found[:12]]
    if len(found) > 12:
        lines.append(f"... and {len(found) - 12} more")
    lines += [f"written by:   {json.dumps(record)}", f"this machine: {json.dumps(writer_record())}",
              regenerate]
    raise AssertionError("\n".join(lines))
