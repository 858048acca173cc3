"""Statistics over runs the way the paper reports them, and the comparisons it does not make.

The paper (Fig. 5, Tables I-III) reports the mean over seeds (4 runs) with the standard error, on smoothed curves,
at fixed checkpoints (150k, 0.8M, 1M steps per task) and at the best point of the curve. It does not say how it
smooths; we use a trailing moving average over ``window`` evaluations (no value depends on a later evaluation, so
the "best" column cannot peek ahead), and say so wherever a smoothed number is shown.

Over :class:`~tsac_lite.experiments.study_curves.Curves`: each seed's per-task success at a step, IQM, mean and
median over runs x tasks with rliable's bootstrap intervals, and the probability that one method beats another with an
interval over whole seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from tsac_lite.experiments.study_curves import Curves


def smooth(values: np.ndarray, window: int = 5) -> np.ndarray:
    """Trailing moving average: out[t] = mean(values[max(0, t - window + 1): t + 1]), along the last axis.

    A window holding a NaN (a loss not logged yet, as at a run's first evaluation) gives NaN, one holding an infinity
    gives what the mean of that window gives; every other window is the plain mean, whatever came before it."""
    if window < 1:
        raise ValueError(f"window={window} must be >= 1")
    values = np.asarray(values, dtype=float)
    finite = np.isfinite(values)
    # Running sums over the finite values only, and a running count of the others: a window's sum is a difference of
    # two running sums, which a NaN or infinity before the window would spoil.
    cumulative = np.cumsum(np.where(finite, values, 0.0), axis=-1)
    non_finite = np.cumsum(~finite, axis=-1)
    out = np.empty_like(values)
    for t in range(values.shape[-1]):
        lo = max(0, t - window + 1)
        total = cumulative[..., t] - (cumulative[..., lo - 1] if lo > 0 else 0.0)
        out[..., t] = total / (t - lo + 1)
        spoilt = non_finite[..., t] - (non_finite[..., lo - 1] if lo > 0 else 0) > 0
        if np.any(spoilt):  # these windows hold a NaN or an infinity: their mean as it is
            with np.errstate(invalid="ignore"):
                out[..., t] = np.where(spoilt, values[..., lo:t + 1].mean(axis=-1), out[..., t])
    return out


def mean_and_stderr(curves: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds (axis 0) and its standard error std(ddof=1) / sqrt(n); the error is NaN for one seed, which
    gives none (:func:`tsac_lite.experiments.tables.format_table` then prints the mean alone)."""
    curves = np.asarray(curves, dtype=float)
    n = curves.shape[0]
    mean = curves.mean(0)
    stderr = curves.std(0, ddof=1) / np.sqrt(n) if n > 1 else np.full_like(mean, np.nan)
    return mean, stderr


@dataclass
class Summary:
    mean: float
    stderr: float
    step: int
    """The evaluation step the numbers were read at."""


def _index_at(steps: np.ndarray, step: int) -> int:
    """Index of the last evaluation at or before ``step``; a ValueError if there is none."""
    steps = np.asarray(steps)
    index = int(np.searchsorted(steps, step, side="right")) - 1
    if index < 0:
        raise ValueError(f"no evaluation at or before step {step} (first at {steps[0]})")
    return index


def at_step(steps: np.ndarray, curves: np.ndarray, step: int) -> Summary:
    """Mean and standard error over seeds at the last evaluation at or before ``step``."""
    steps = np.asarray(steps)
    index = _index_at(steps, step)
    mean, stderr = mean_and_stderr(np.asarray(curves)[:, index])
    return Summary(float(mean), float(stderr), int(steps[index]))


def best(steps: np.ndarray, curves: np.ndarray) -> Summary:
    """The paper's "best" column: the maximum over time of the seed-mean curve, with the standard error there.

    Evaluations where the seed mean is NaN (a seed without a value there, or a smoothing window holding a NaN) are
    passed over; where every one is, the summary is NaN, read at the last evaluation."""
    mean, stderr = mean_and_stderr(curves)
    steps = np.asarray(steps)
    if np.isnan(mean).all():
        return Summary(np.nan, np.nan, int(steps[-1]))
    index = int(np.nanargmax(mean))
    return Summary(float(mean[index]), float(stderr[index]), int(steps[index]))


def task_success(c: Curves, step: int | None = None, last: int = 1) -> np.ndarray:
    """(S, T) per-task success of each seed at the last evaluation at or before ``step`` (default: the last), or its
    mean over the ``last`` evaluations up to that one (fewer where the curve has fewer)."""
    if last < 1:
        raise ValueError(f"last={last}: the mean needs at least one evaluation")
    end = (len(c.steps) - 1 if step is None else _index_at(c.steps, step)) + 1
    return c.per_task[:, max(0, end - last):end, :].mean(axis=1)


def aggregate_metrics(curves: dict[tuple[str, str], Curves], step: int | None = None, reps: int = 2000,
                      seed: int = 0, last: int = 1) -> list[dict]:
    """IQM, mean and median success over runs x tasks, with 95% stratified-bootstrap confidence intervals (rliable).

    Scores are each seed's per-task success at the last evaluation at or before ``step`` (unsmoothed), or its mean
    over the ``last`` evaluations up to there; the default step is the last evaluation that every group has reached,
    so groups are compared at one horizon. Each group's bootstrap starts from ``seed``, so its interval does not
    depend on which other groups are passed. A group of one run gets no interval (``low = high = nan``): resampling
    runs within a task has nothing to draw from. With one evaluation episode per task a single evaluation scores
    each task 0 or 1, and the IQM of such scores moves in jumps; ``last`` > 1 gives it more to work with.
    """
    from rliable import library as rly
    from rliable import metrics as rly_metrics

    names = ("IQM", "mean", "median")

    def aggregates(scores: np.ndarray) -> np.ndarray:
        return np.array([rly_metrics.aggregate_iqm(scores), rly_metrics.aggregate_mean(scores),
                         rly_metrics.aggregate_median(scores)])

    step = common_step(curves.values()) if step is None else step
    scores = {f"{c.label}|{b}": task_success(c, step, last) for (_, b), c in curves.items()}
    point, interval = {}, {}
    for key, group in scores.items():
        np.random.seed(seed)  # rliable's bootstrap draws from numpy's global generator
        one_point, one_interval = rly.get_interval_estimates({key: group}, aggregates, reps=reps)
        point[key], interval[key] = one_point[key], one_interval[key]
    rows = []
    for key in scores:
        method, benchmark = key.split("|")
        one_run = scores[key].shape[0] < 2
        for i, name in enumerate(names):
            rows.append({"method": method, "benchmark": benchmark, "metric": name, "value": float(point[key][i]),
                         "low": np.nan if one_run else float(interval[key][0, i]),
                         "high": np.nan if one_run else float(interval[key][1, i]),
                         "runs": scores[key].shape[0], "tasks": scores[key].shape[1], "step": step})
    return rows


def common_step(curves) -> int:
    """The last evaluation step that every group of ``curves`` has reached."""
    return min(int(c.steps[-1]) for c in curves)


def improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) of score matrices x (..., N, T) and y (..., M, T): for each task the chance that a run of x scores
    above a run of y, ties counting one half (the Mann-Whitney U statistic over N x M), averaged over the T tasks.
    rliable's ``probability_of_improvement`` for one pair; leading axes are batches (bootstrap replicates)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    above = x[..., :, None, :] > y[..., None, :, :]
    tied = x[..., :, None, :] == y[..., None, :, :]
    return (above + 0.5 * tied).mean(axis=(-3, -2)).mean(axis=-1)


def probability_of_improvement(x: Curves, y: Curves, step: int | None = None, reps: int = 10_000,
                               seed: int = 0, last: int = 1) -> dict:
    """P(X > Y) over tasks (rliable's probability of improvement, :func:`improvement`) with its 95% bootstrap
    interval, read at ``step`` (default: the last evaluation both have reached) from each seed's per-task success
    there, or its mean over the ``last`` evaluations up to there.

    The interval resamples whole seeds: each replicate draws N of x's seeds and M of y's with replacement, every
    drawn seed keeping its T task scores together. rliable's stratified bootstrap draws a run for each task on its
    own, as if a seed's tasks were independent; a seed that trains well tends to do so on many tasks, and drawing the
    tasks apart understates the spread between seeds. With few seeds a side the interval is still narrow for what
    they can show (three seeds give ten distinct resamples a side). No interval (nan) where either side has one run.
    """
    if x.tasks != y.tasks:
        raise ValueError(f"{x.label} on {x.benchmark} and {y.label} on {y.benchmark} have different tasks")
    step = common_step([x, y]) if step is None else step
    sx, sy = task_success(x, step, last), task_success(y, step, last)
    value = float(improvement(sx, sy))
    low = high = np.nan
    if min(len(sx), len(sy)) >= 2:
        rng = np.random.default_rng(seed)
        draws = improvement(sx[rng.integers(0, len(sx), (reps, len(sx)))],
                            sy[rng.integers(0, len(sy), (reps, len(sy)))])
        low, high = (float(q) for q in np.percentile(draws, [2.5, 97.5]))
    return {"x": x.label, "y": y.label, "step": step, "value": value, "low": low, "high": high}


def same_seeds(x: Curves, y: Curves) -> tuple[Curves, Curves]:
    """``x`` and ``y`` cut to the seeds both have, for a comparison paired by seed (under fixed goals a seed draws
    the same goals for every method); a ValueError if they share none."""
    shared = [s for s in x.seeds if s in y.seeds]
    if not shared:
        raise ValueError(f"{x.label} (seeds {x.seeds}) and {y.label} (seeds {y.seeds}) share no seed")

    def cut(c: Curves) -> Curves:
        rows = [c.seeds.index(s) for s in shared]
        return replace(c, seeds=shared, success=c.success[rows], per_task=c.per_task[rows])

    return cut(x), cut(y)
