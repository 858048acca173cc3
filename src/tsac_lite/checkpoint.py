"""Run directories: config.json, metrics.csv and checkpoint.pt, each written so that a kill never corrupts them."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CHECKPOINT_FILE = "checkpoint.pt"


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_json(path: Path, data: dict) -> None:
    _atomic_write(path, lambda p: p.write_text(json.dumps(data, indent=2) + "\n"))


def load_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def save_checkpoint(path: Path, state: dict) -> None:
    """``torch.save`` to a temporary file, then rename: the previous checkpoint survives a kill mid-write."""
    _atomic_write(path, lambda p: torch.save(state, p))


def load_checkpoint(path: Path) -> dict:
    # The file is one this package wrote: it holds numpy arrays and RNG states besides tensors.
    return torch.load(path, map_location="cpu", weights_only=False)


class MetricsLog:
    """``metrics.csv``, one row per evaluation, appended and flushed row by row.

    The columns are fixed by the first row. ``truncate(env_steps)`` drops rows written after a checkpoint, so a resumed
    run does not repeat them.
    """

    def __init__(self, path: Path):
        self.path = Path(path)

    def rows(self) -> list[dict[str, str]]:
        if not self.path.exists():
            return []
        with self.path.open(newline="") as f:
            return list(csv.DictReader(f))

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists()
        if not new:
            with self.path.open(newline="") as f:
                header = next(csv.reader(f))
            if list(row) != header:
                raise ValueError(f"metrics row columns {sorted(set(row) ^ set(header))} differ from {self.path}'s")
        with self.path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(v) for k, v in row.items()})
            f.flush()

    def truncate(self, env_steps: int) -> None:
        rows = [r for r in self.rows() if int(r["env_steps"]) <= env_steps]
        if not self.path.exists():
            return

        def write(p: Path) -> None:
            with p.open("w", newline="") as f:
                if rows:
                    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                    writer.writeheader()
                    writer.writerows(rows)

        _atomic_write(self.path, write)
        if not rows:
            self.path.unlink()


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def load_metrics(run_dir: str | Path) -> dict[str, np.ndarray]:
    """A run's metrics.csv as one float array per column (empty cells become NaN)."""
    rows = MetricsLog(Path(run_dir) / METRICS_FILE).rows()
    if not rows:
        raise FileNotFoundError(f"no metrics rows in {Path(run_dir) / METRICS_FILE}")
    return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0]}
