"""Aggregating runs the way the paper reports them, and the paper's own numbers beside ours.

The paper (Fig. 4, Tables I-III) reports the mean over seeds (4 runs) with the standard error, on smoothed curves,
at fixed checkpoints (150k, 0.8M, 1M steps per task) and at the best point of the curve. It does not say how it
smooths; we use a trailing moving average over ``window`` evaluations (no value depends on a later evaluation, so
the "best" column cannot peek ahead), and say so wherever a smoothed number is shown.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAPER_RESULTS = Path(__file__).resolve().parents[2] / "data" / "paper_results.csv"


def smooth(values: np.ndarray, window: int = 5) -> np.ndarray:
    """Trailing moving average: out[t] = mean(values[max(0, t - window + 1): t + 1]), along the last axis."""
    if window < 1:
        raise ValueError(f"window={window} must be >= 1")
    values = np.asarray(values, dtype=float)
    cumulative = np.cumsum(values, axis=-1)
    out = np.empty_like(values)
    for t in range(values.shape[-1]):
        lo = max(0, t - window + 1)
        total = cumulative[..., t] - (cumulative[..., lo - 1] if lo > 0 else 0.0)
        out[..., t] = total / (t - lo + 1)
    return out


def mean_and_stderr(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its standard error std(ddof=1) / sqrt(n); the error is 0 for one seed."""
    curves = np.asarray(curves, dtype=float)
    n = curves.shape[0]
    mean = curves.mean(0)
    stderr = curves.std(0, ddof=1) / np.sqrt(n) if n > 1 else np.zeros_like(mean)
    return mean, stderr


@dataclass
class Summary:
    mean: float
    stderr: float
    step: int
    """The evaluation step the numbers were read at."""


def at_step(steps: np.ndarray, curves: np.ndarray, step: int) -> Summary:
    """Mean and standard error over seeds at the last evaluation at or before ``step``."""
    steps = np.asarray(steps)
    index = np.searchsorted(steps, step, side="right") - 1
    if index < 0:
        raise ValueError(f"no evaluation at or before step {step} (first at {steps[0]})")
    mean, stderr = mean_and_stderr(np.asarray(curves)[:, index])
    return Summary(float(mean), float(stderr), int(steps[index]))


def best(steps: np.ndarray, curves: np.ndarray) -> Summary:
    """The paper's "best" column: the maximum over time of the seed-mean curve, with the standard error there."""
    mean, stderr = mean_and_stderr(curves)
    index = int(np.argmax(mean))
    return Summary(float(mean[index]), float(stderr[index]), int(np.asarray(steps)[index]))


def paper_results(path: str | Path = PAPER_RESULTS) -> list[dict[str, str]]:
    """The published numbers of Tables I-III, one dict per cell (see data/paper_results.csv)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))
