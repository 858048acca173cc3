"""Aggregating runs the way the paper reports them, and the paper's own numbers beside ours.

The paper (Fig. 5, Tables I-III) reports the mean over seeds (4 runs) with the standard error, on smoothed curves,
at fixed checkpoints (150k, 0.8M, 1M steps per task) and at the best point of the curve. It does not say how it
smooths; we use a trailing moving average over ``window`` evaluations (no value depends on a later evaluation, so
the "best" column cannot peek ahead), and say so wherever a smoothed number is shown.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path

import numpy as np

from tsac_lite.algos import registry
from tsac_lite.experiments import catalogue
from tsac_lite.experiments.study import STUDY_FILE, Study, plan
from tsac_lite.run import config as config_lib
from tsac_lite.run.checkpoint import CONFIG_FILE, METRICS_FILE, load_json, load_metrics, run_path, study_runs
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.rundir import ROBUST_SCORE_FILE, RunDir

PAPER_RESULTS = Path(str(resources.files("tsac_lite") / "data" / "paper_results.csv"))
"""The paper's published numbers, shipped with the package."""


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
    gives none (:func:`format_table` then prints the mean alone)."""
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


def paper_results(path: str | Path = PAPER_RESULTS) -> list[dict[str, str]]:
    """The published numbers of Tables I-III, one dict per cell (see tsac_lite/data/paper_results.csv)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


# ----------------------------------------------------------------------------------------------------------------
# Studies: curves over seeds, the paper's tables, per-task success and aggregate metrics with confidence intervals.

PAPER_LABELS = {"tsac": "TSAC", "care": "CARE", "mtsac": "MT-SAC", "softmod": "Soft-Mod", "pcgrad": "PCGrad"}
"""The paper studies' method names -> the paper's method names (as in paper_results.csv)."""
MTSAC_LABELS = {"mtsac": {False: "MT-SAC, no task id, as in mtrl", True: "MT-SAC with one-hot task id"}}
"""MT-SAC's labels by whether its input carries the task id (``one_hot_input``)."""
NAMED_BY_ALGORITHM = {*PAPER_LABELS, "mtsac-one-hot"}
"""The study method names whose runs are labelled by the algorithm they trained: the paper's methods, and one-hot
MT-SAC where a study trains it beside the paper's MT-SAC (``table1-mt10-cpu``). A study that trains one-hot MT-SAC
under both names gets two groups of one label."""
PLAIN_TRUNK_LABEL = registry.ALGORITHMS["tsac"].label
"""The label of runs of algorithm 'tsac' (TSAC without CARE's encoder): not the paper's TSAC, which builds upon CARE."""
CHECKPOINT_STEPS = {"150k": 150_000, "0.8M": 800_000, "1M": 1_000_000}
"""The paper's table columns, in steps per task ("best" is the fourth)."""


@dataclass
class Curves:
    """One method on one benchmark over seeds, on the evaluation steps every seed has (:func:`_shared_steps`)."""

    method: str
    benchmark: str
    seeds: list[int]
    steps: np.ndarray
    """(E,) steps per task of the evaluations."""
    success: np.ndarray
    """(S, E) mean success over tasks, one row per seed."""
    tasks: list[str]
    per_task: np.ndarray
    """(S, E, T) success of each task."""
    algo: str | None = None
    """The algorithm the runs trained (from their config.json; None where it is missing)."""
    one_hot_input: bool = True
    """Whether the runs' networks read the one-hot task id (their config.json's ``one_hot_input``)."""

    @property
    def label(self) -> str:
        """A paper method's runs are named by the algorithm they trained ('tsac' runs are not the paper's TSAC, and
        MT-SAC with and without the task id are told apart), and so are 'mtsac-one-hot' runs
        (:data:`NAMED_BY_ALGORITHM`); any other method (a study's variant) by its own name."""
        if self.method in NAMED_BY_ALGORITHM and self.algo in registry.ALGORITHMS:
            if self.algo in MTSAC_LABELS:
                return MTSAC_LABELS[self.algo][self.one_hot_input]
            return registry.ALGORITHMS[self.algo].label
        return PAPER_LABELS.get(self.method, self.method)

    @property
    def paper_method(self) -> str | None:
        """The paper's method these runs stand for in its tables, or None: the paper's MT-SAC is mtrl's, without the
        task id, so one-hot MT-SAC runs fill no paper cell; TSAC on the plain trunk is not the paper's TSAC. Runs
        without a config.json are taken for the paper method their study names."""
        if self.algo not in registry.ALGORITHMS:  # no config.json: the study's method name is all there is
            return PAPER_LABELS.get(self.method)
        label = self.label
        if label == MTSAC_LABELS["mtsac"][False]:
            return PAPER_LABELS["mtsac"]
        return label if label in PAPER_LABELS.values() else None


def load_curves(folder: str | Path, reached: int | None = None, furthest: bool = False
                ) -> dict[tuple[str, str], Curves]:
    """The runs of a study folder (or its export in data/results/), keyed by (method, benchmark).

    Reads ``<benchmark>/<method>/seed<k>/metrics.csv``. Seeds are cut to the evaluations they all have, so a run
    still training shortens its group's curve rather than averaging unequal horizons. With ``reached``, only the runs
    evaluated at that step or later are read (a study still growing: its finished seeds, which a seed just started
    would otherwise cut back); a group none of whose runs has got there is left out. With ``furthest``, each group
    keeps the seeds evaluated as far as its furthest one (the longest curve a growing study has, on fewer seeds).
    """
    folder = Path(folder)
    groups = _metrics_by_group(folder)
    out = {}
    for key, runs in groups.items():
        runs = [(seed, m) for seed, m in runs if len(m["env_steps"])]
        last = {seed: m["env_steps"][-1] for seed, m in runs}
        if reached is not None:
            runs = [(seed, m) for seed, m in runs if last[seed] >= reached]
        if furthest and runs:
            runs = [(seed, m) for seed, m in runs if last[seed] == max(last[s] for s, _ in runs)]
        if runs:
            out[key] = _curves(folder, key, runs)
    return out


def load_robust_curves(folder: str | Path, score: str = "perturbed") -> dict[tuple[str, str], Curves]:
    """The robust scores of a study's final policies (each run's ``robust_score.json``, written by
    ``evaluate --robust --save``; :mod:`tsac_lite.run.evaluation`), keyed as :func:`load_curves`: each group one
    evaluation at its policies' step holding ``score`` ('perturbed', 'protocol' or 'goals') per task, so that
    :func:`table1_cells` and :func:`table1_outcome` read them as they read evaluations (with ``last=1``)."""
    folder = Path(folder)
    groups: dict[tuple[str, str], list[tuple[int, dict]]] = {}
    for run in study_runs(folder, ROBUST_SCORE_FILE):
        groups.setdefault((run.method, run.benchmark), []).append((run.seed, load_json(run.path / ROBUST_SCORE_FILE)))
    out = {}
    for (method, benchmark), runs in groups.items():
        runs.sort(key=lambda r: r[0])
        steps = sorted({r["step"] for _, r in runs})
        if len(steps) > 1:
            raise ValueError(f"{method} on {benchmark}: robust scores of policies at different steps {steps}")
        missing = [seed for seed, r in runs if score not in r["scores"]]
        if missing:
            raise ValueError(f"{method} on {benchmark}: seeds {missing} have no {score!r} score")
        tasks = list(runs[0][1]["scores"][score])
        per_task = np.array([[r["scores"][score][t] for t in tasks] for _, r in runs])[:, None, :]
        config_path = folder / run_path(benchmark, method, runs[0][0]) / CONFIG_FILE
        saved = load_json(config_path) if config_path.exists() else {}
        out[method, benchmark] = Curves(method, benchmark, [s for s, _ in runs], np.array(steps), per_task.mean(-1),
                                        tasks, per_task, saved.get("algo"), saved.get("one_hot_input", True))
    return out


def run_curves(folder: str | Path, short_of: int | None = None) -> list[Curves]:
    """Each run of a study folder on its own (a one-seed :class:`Curves`, as far as it has been evaluated), in the
    order of :func:`load_curves`; with ``short_of``, only the runs whose last evaluation is before that step (the
    ones still training toward it)."""
    folder = Path(folder)
    out = []
    for key, runs in _metrics_by_group(folder).items():
        for seed, m in runs:
            if len(m["env_steps"]) and (short_of is None or m["env_steps"][-1] < short_of):
                out.append(_curves(folder, key, [(seed, m)]))
    return out


def _metrics_by_group(folder: Path) -> dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]]:
    """Every run's metrics, grouped by (method, benchmark), seeds in order; a FileNotFoundError if there are none."""
    groups: dict[tuple[str, str], list[tuple[int, dict[str, np.ndarray]]]] = {}
    for run in study_runs(folder, METRICS_FILE):
        groups.setdefault((run.method, run.benchmark), []).append((run.seed, load_metrics(run.path)))
    if not groups:
        raise FileNotFoundError(f"no <benchmark>/<method>/seed<k>/metrics.csv under {folder}")
    for runs in groups.values():
        runs.sort(key=lambda r: r[0])
    return groups


def _shared_steps(step_lists) -> np.ndarray:
    """The evaluation steps that every one of ``step_lists`` (each run's ``env_steps``) holds, in order.

    Runs on one evaluation grid share the steps of the shortest. A run evaluated off the grid also shares the rest:
    a run evaluates every ``eval_every`` steps and at its last step, so one whose horizon was not a multiple of
    ``eval_every`` and was then trained on (a study grown longer) holds one evaluation the others lack (e.g. 20, 40,
    50, 60, 80 beside 20, 40, 60, 80), which is left out rather than put beside another step."""
    lists = [np.asarray(steps).astype(int) for steps in step_lists]
    common = lists[0]
    for steps in lists[1:]:
        common = np.intersect1d(common, steps)
    return np.unique(common)


def _rows_at(steps: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Indices of the rows of a run evaluated at ``steps`` that hold the evaluations at ``wanted`` (all of which it
    has)."""
    return np.searchsorted(np.asarray(steps).astype(int), wanted)


def _curves(folder: Path, key: tuple[str, str], runs: list[tuple[int, dict[str, np.ndarray]]]) -> Curves:
    """One group's :class:`Curves`, its seeds cut to the evaluations they all have (:func:`_shared_steps`)."""
    steps = _shared_steps(m["env_steps"] for _, m in runs)
    if not len(steps):
        listed = "; ".join(f"seed {seed} at {m['env_steps'][:3].astype(int).tolist()}..." for seed, m in runs)
        raise ValueError(f"{key[0]} on {key[1]}: the seeds share no evaluation step ({listed}): they were "
                         "evaluated on different grids (eval_every); read each on its own with run_curves")
    configs = {seed: folder / run_path(key[1], key[0], seed) / CONFIG_FILE for seed, _ in runs}
    configs = {seed: json.loads(path.read_text()) for seed, path in configs.items() if path.exists()}
    every = {seed: c["eval_every"] for seed, c in configs.items() if "eval_every" in c}
    if len(set(every.values())) > 1:
        listed = ", ".join(f"seed {seed} every {n:,}" for seed, n in every.items())
        raise ValueError(f"{key[0]} on {key[1]}: the seeds were evaluated at other steps ({listed}); runs of one "
                         "group must share eval_every")
    rows = [_rows_at(m["env_steps"], steps) for _, m in runs]
    tasks = [k.removeprefix("eval_success/") for k in runs[0][1] if k.startswith("eval_success/")]
    per_task = np.array([[m[f"eval_success/{t}"][r] for t in tasks] for (_, m), r in zip(runs, rows)]
                        ).transpose(0, 2, 1)
    success = np.array([m["eval_success"][r] for (_, m), r in zip(runs, rows)])
    saved = configs.get(runs[0][0], {})
    return Curves(key[0], key[1], [s for s, _ in runs], steps, success, tasks, per_task, saved.get("algo"),
                  saved.get("one_hot_input", True))


def table(curves: dict[tuple[str, str], Curves], checkpoints=("150k", "0.8M", "1M", "best"),
          window: int = 5) -> list[dict]:
    """One row per (method, benchmark, checkpoint): the mean and standard error over seeds of the smoothed success.

    A checkpoint is a paper column name, a step count, or ``"final"`` (the last evaluation every seed has).
    Checkpoints past a group's last evaluation get ``mean = stderr = nan`` and ``reached = False``.
    """
    rows = []
    for c in curves.values():
        smoothed = smooth(c.success, window)
        for checkpoint in checkpoints:
            if checkpoint == "best":
                s, reached = best(c.steps, smoothed), True
            else:
                step = int(c.steps[-1]) if checkpoint == "final" else CHECKPOINT_STEPS.get(checkpoint, checkpoint)
                reached = int(step) <= int(c.steps[-1])
                s = at_step(c.steps, smoothed, int(step)) if reached else Summary(np.nan, np.nan, int(c.steps[-1]))
            rows.append({"method": c.label, "benchmark": c.benchmark, "checkpoint": str(checkpoint), "mean": s.mean,
                         "stderr": s.stderr, "step": s.step, "seeds": len(c.seeds), "reached": reached})
    return rows


def beside_paper(curves: dict[tuple[str, str], Curves], table_id: str, window: int = 5,
                 path: str | Path = PAPER_RESULTS) -> list[dict]:
    """The paper's Table ``table_id`` (I, II or III) cell by cell, with our number for the same cell where we have it.

    Our cell is the same method on the same benchmark, read from the smoothed curves as :func:`table` reads them,
    and only where our runs reached the table's horizon (its last checkpoint: 150k for Table I, 1M for Tables II and
    III) and were evaluated exactly at the cell's checkpoint; "best" is the best of the curve up to that horizon, so
    neither a shorter run nor the later part of a longer one fills a cell. A cell we have no number for has
    ``ours_mean = nan`` and ``ours_missing`` says why: "not run" (no runs of the method on the benchmark), "not
    reached" (runs shorter than the table's horizon), "not evaluated at <checkpoint>" (no evaluation at that exact
    step), "no value up to <horizon>" (a "best" with no evaluation, or only NaN, up to the horizon), "NaN" (the
    smoothed success is NaN there); it is "" where the cell is filled. ``ours_step`` is the evaluation our number was
    read at.
    """
    published = [r for r in paper_results(path) if r["table"] == table_id]
    if not published:
        raise ValueError(f"table {table_id!r} is not in {path}; tables are "
                         f"{sorted({r['table'] for r in paper_results(path)})}")
    horizon = max(CHECKPOINT_STEPS[r["checkpoint"]] for r in published if r["checkpoint"] in CHECKPOINT_STEPS)
    by_label = {(c.paper_method, c.benchmark): c for c in curves.values() if c.paper_method is not None}
    rows = []
    for p in published:
        c = by_label.get((p["method"], p["benchmark"]))
        mine, seeds = Summary(np.nan, np.nan, 0), 0
        missing = "not run" if c is None else "not reached" if int(c.steps[-1]) < horizon else ""
        if not missing:
            smoothed = smooth(c.success, window)
            if p["checkpoint"] == "best":
                upto = int(np.searchsorted(c.steps, horizon, side="right"))
                if upto:
                    mine = best(c.steps[:upto], smoothed[:, :upto])
            elif CHECKPOINT_STEPS[p["checkpoint"]] in c.steps:
                mine = at_step(c.steps, smoothed, CHECKPOINT_STEPS[p["checkpoint"]])
            else:
                missing = f"not evaluated at {p['checkpoint']}"
            seeds = len(c.seeds) if not np.isnan(mine.mean) else 0
            if not missing and np.isnan(mine.mean):
                missing = f"no value up to {horizon:,}" if p["checkpoint"] == "best" else "NaN"
        rows.append({"method": p["method"], "benchmark": p["benchmark"], "checkpoint": p["checkpoint"],
                     "paper_mean": float(p["mean"]), "paper_stderr": float(p["stderr"]),
                     "ours_mean": mine.mean, "ours_stderr": mine.stderr, "ours_seeds": seeds,
                     "ours_step": mine.step, "ours_missing": missing})
    return rows


DIAGNOSTICS = ("eval_success_sp", "delta_det_abs", "clip_saturation", "hinge_active", "acp_entropy", "alpha_acp",
               "lambda")
"""TSAC's diagnostics that :func:`variant_table` reports at the last evaluation (docs/metrics.md)."""


def variant_table(folder: str | Path, steps: int, diagnostics: tuple[str, ...] = DIAGNOSTICS) -> list[dict]:
    """One row per (method, benchmark) of a study folder: over the runs that reached ``steps``, the mean and
    standard error over seeds of each run's best evaluation success, of its success at the last evaluation
    (unsmoothed) and of its mean success over the evaluations of the last third of the horizon ('late': steadier
    than the other two when evaluations are all-or-nothing, as on one task with a fixed goal; also per seed,
    ``late_by_seed``, for comparisons seed by seed: under fixed goals a seed draws the same goal for every method), the
    first evaluated step at which the seed mean, over the evaluations every seed has, reached 0.8 (NaN if never), and
    each diagnostic's seed mean at the last evaluation (NaN where a method does not log it). Runs short of ``steps``
    are left out and counted; with one seed the standard errors are NaN."""
    groups: dict[tuple[str, str], list[dict[str, np.ndarray]]] = {}
    seeds: dict[tuple[str, str], list[int]] = {}
    short: dict[tuple[str, str], int] = {}
    for run in sorted(study_runs(folder, METRICS_FILE), key=lambda r: r.seed):
        m = load_metrics(run.path)
        key = (run.method, run.benchmark)
        if m["env_steps"][-1] >= steps:
            groups.setdefault(key, []).append(m)
            seeds.setdefault(key, []).append(run.seed)
        else:
            short[key] = short.get(key, 0) + 1
    rows = []
    for (method, benchmark) in sorted(set(groups) | set(short)):
        runs = groups.get((method, benchmark), [])
        row: dict = {"method": method, "benchmark": benchmark, "seeds": len(runs),
                     "short_runs": short.get((method, benchmark), 0)}
        cut = [m["env_steps"] <= steps for m in runs]
        best_values = np.array([m["eval_success"][c].max() for m, c in zip(runs, cut)])[:, None]  # (seeds, 1)
        final_values = np.array([m["eval_success"][c][-1] for m, c in zip(runs, cut)])[:, None]
        late = [c & (m["env_steps"] > steps * 2 / 3) for m, c in zip(runs, cut)]
        late_values = np.array([m["eval_success"][k].mean() for m, k in zip(runs, late)])[:, None]
        row["late_by_seed"] = dict(zip(seeds.get((method, benchmark), []), late_values[:, 0].tolist()))
        for name, values in (("best", best_values), ("final", final_values), ("late", late_values)):
            mean, stderr = mean_and_stderr(values) if runs else (np.array([np.nan]), np.array([np.nan]))
            row[f"{name}_mean"] = float(mean[0])
            row[f"{name}_stderr"] = float(stderr[0]) if len(runs) > 1 else np.nan  # one seed: no error to give
        first = np.nan
        if runs:  # the seed mean on the evaluations up to ``steps`` that every seed has
            common = _shared_steps(m["env_steps"][c] for m, c in zip(runs, cut))
            curve = np.mean([m["eval_success"][_rows_at(m["env_steps"], common)] for m in runs], axis=0)
            reached = np.flatnonzero(curve >= 0.8 - 1e-9)  # success rates are multiples of 1/episodes
            first = int(common[reached[0]]) if reached.size else np.nan
        row["first_0.8"] = first
        for name in diagnostics:
            values = [m[name][c][-1] for m, c in zip(runs, cut) if name in m]
            row[name] = float(np.mean(values)) if values else np.nan
        rows.append(row)
    return rows


GAP_WINDOW = (45_000, 60_000)
"""The evaluations the MT-SAC gap study is read on: from 45k to 60k steps per task, its horizon's last quarter."""


def gap_reading(folder: str | Path, baseline: str | Path, baseline_method: str = "mtsac",
                window: tuple[int, int] = GAP_WINDOW, benchmark: str = "MT10") -> list[dict]:
    """The MT-SAC gap study read against its baseline: one row per variant of ``folder`` (and one for the baseline,
    ``baseline_method`` of the study in ``baseline``, read on its own first evaluations), each seed scored by its mean
    success over the evaluations in ``window`` (both ends included), with the mean and standard error over the seeds
    that reached the window's end. A variant ``explains`` the gap when it lowers MT-SAC there by more than the two
    standard errors combined (``baseline - variant > se_baseline + se_variant``); a variant with fewer than two seeds
    there, or none, explains nothing yet (None)."""
    low, high = window

    def scores(study: Path, method: str) -> dict[int, float]:
        out = {}
        for run in study_runs(study, METRICS_FILE):
            if run.method == method and run.benchmark == benchmark:
                m = load_metrics(run.path)
                if len(m["env_steps"]) and m["env_steps"][-1] >= high:
                    inside = (m["env_steps"] >= low) & (m["env_steps"] <= high)
                    out[run.seed] = float(m["eval_success"][inside].mean())
        return dict(sorted(out.items()))

    def row(method: str, by_seed: dict[int, float]) -> dict:
        values = np.array(list(by_seed.values()))
        mean = float(values.mean()) if len(values) else np.nan
        stderr = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else np.nan
        return {"method": method, "seeds": len(values), "by_seed": by_seed, "mean": mean, "stderr": stderr}

    base = row(f"baseline ({baseline_method})", scores(Path(baseline), baseline_method))
    rows = [{**base, "difference": 0.0, "explains": None}]
    variants = sorted({r.method for r in study_runs(folder, METRICS_FILE) if r.benchmark == benchmark})
    for method in variants:
        r = row(method, scores(Path(folder), method))
        difference = base["mean"] - r["mean"]
        ready = r["seeds"] >= 2 and base["seeds"] >= 2
        r.update(difference=difference,
                 explains=bool(difference > base["stderr"] + r["stderr"]) if ready else None)
        rows.append(r)
    return rows


def format_table(rows: list[dict], columns: dict[str, str], *, markdown: bool = False, digits: int = 3) -> str:
    """A plain-text table of ``rows`` with ``columns`` ({key: header}); ``x_mean`` with ``x_stderr`` prints as
    'mean ± se' under the header given for ``x_mean`` (the mean alone where the stderr is NaN: one seed), and NaN
    (not run, or not reached) as '—'. ``markdown`` writes a Markdown table instead; ``digits`` after the point."""
    def cell(row: dict, key: str) -> str:
        value = row[key]
        if key.endswith("_mean") or key == "mean":
            err = row[key.removesuffix("mean") + "stderr"]
            if np.isnan(value):
                return "—"
            return f"{value:.{digits}f}" if np.isnan(err) else f"{value:.{digits}f} ± {err:.{digits}f}"
        if isinstance(value, float):
            return "—" if np.isnan(value) else f"{value:.{digits}f}"
        return f"{value:,}" if isinstance(value, int) and not isinstance(value, bool) else str(value)

    body = [[cell(r, k) for k in columns] for r in rows]
    if markdown:
        lines = ["| " + " | ".join(columns.values()) + " |", "|" + "---|" * len(columns)]
        return "\n".join(lines + ["| " + " | ".join(b) + " |" for b in body])
    widths = [max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(columns.values())]
    lines = ["  ".join(h.ljust(w) for h, w in zip(columns.values(), widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths)) for b in body]
    return "\n".join(lines)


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


# ----------------------------------------------------------------------------------------------------------------
# Table I's MT10 cells from a study at CPU scale, as far as it has come, and what they say about the paper's claim.

TABLE1_PAPER_METHODS = ("TSAC", "CARE", "MT-SAC")
"""The paper methods of Table I that the CPU study trains, by their paper names."""


def table1_paper_cells(benchmark: str = "MT10", path: str | Path = PAPER_RESULTS) -> dict[str, dict[str, str]]:
    """The paper's Table I rows at 150k on ``benchmark``, by method name."""
    return {r["method"]: r for r in paper_results(path)
            if r["table"] == "I" and r["checkpoint"] == "150k" and r["benchmark"] == benchmark}


def table1_cells(curves: dict[tuple[str, str], Curves], benchmark: str = "MT10", last: int = 5,
                 planned: int | None = None, path: str | Path = PAPER_RESULTS) -> list[dict]:
    """One row per Table I method and per other group of runs on ``benchmark``: the paper's cell (150k) beside ours.

    Ours, each as mean and standard error over seeds (no error for one seed): the success of the single evaluation at
    150k (nan until the group is there), and the mean of the success over the ``last`` evaluations up to 150k (or up
    to the last evaluation every seed has, while the runs are short of it); ``step`` is where the latter ends. The
    paper reads its cells off smoothed curves without saying how; a trailing mean over ``last`` evaluations is such a
    reading, and the single evaluation shows how much one evaluation moves it. ``seeds_of`` says how many seeds the
    row holds of the ``planned`` ones. Read a study still growing with ``load_curves(folder, reached=150_000)``, so
    the rows hold the seeds at 150k. A Table I method without runs gets a row with the paper's numbers alone; groups
    that stand for no paper method (MT-SAC with the one-hot id, a variant) get no paper numbers.
    """
    horizon = CHECKPOINT_STEPS["150k"]
    published = {(method, benchmark): r for method, r in table1_paper_cells(benchmark, path).items()}
    of = f" of {planned}" if planned is not None else ""
    rows = []
    for c in curves.values():
        if c.benchmark != benchmark:
            continue
        paper = published.get((c.paper_method, benchmark))
        reached = horizon in c.steps
        at = at_step(c.steps, c.success, horizon) if reached else Summary(np.nan, np.nan, 0)
        end = int(np.searchsorted(c.steps, horizon, side="right"))
        tail = c.success[:, max(0, end - last):end].mean(axis=1)
        tail_mean, tail_stderr = mean_and_stderr(tail[:, None])
        rows.append({"method": c.label, "paper_method": c.paper_method, "seeds": len(c.seeds),
                     "seeds_of": f"{len(c.seeds)}{of}", "step": int(c.steps[end - 1]), "reached": reached,
                     "paper_mean": float(paper["mean"]) if paper else np.nan,
                     "paper_stderr": float(paper["stderr"]) if paper else np.nan,
                     "at_150k_mean": at.mean, "at_150k_stderr": at.stderr,
                     "last_mean": float(tail_mean[0]), "last_stderr": float(tail_stderr[0])})
    present = {r["paper_method"] for r in rows}
    for method in TABLE1_PAPER_METHODS:
        if method not in present and (method, benchmark) in published:
            paper = published[method, benchmark]
            rows.append({"method": method, "paper_method": method, "seeds": 0, "seeds_of": f"0{of}", "step": 0,
                         "reached": False, "paper_mean": float(paper["mean"]), "paper_stderr": float(paper["stderr"]),
                         "at_150k_mean": np.nan, "at_150k_stderr": np.nan, "last_mean": np.nan,
                         "last_stderr": np.nan})
    order = {m: i for i, m in enumerate(TABLE1_PAPER_METHODS)}
    return sorted(rows, key=lambda r: (order.get(r["paper_method"], len(order)), r["method"]))


def table1_outcome(curves: dict[tuple[str, str], Curves], benchmark: str = "MT10", reps: int = 10_000,
                   planned: int | None = None, last: int = 5, path: str | Path = PAPER_RESULTS) -> dict:
    """Whether our runs bear out Table I's ordering at 150k steps per task (TSAC above CARE and MT-SAC), in one line.

    The scores are the cells' own: each seed's per-task success averaged over the ``last`` evaluations up to 150k,
    as in :func:`table1_cells`' ``last`` column. The test is P(TSAC > baseline) over tasks
    (:func:`probability_of_improvement`) with its 95% interval from a bootstrap over whole seeds: a baseline is beaten
    where the interval lies above 0.5 and beats TSAC where it lies below. "confirms": both baselines beaten;
    "contradicts": a baseline beats TSAC; "partly confirms": one beaten, the other not; otherwise the intervals span
    0.5 and the runs "neither confirm nor contradict" it. It judges the ordering only, at CPU scale; the text gives
    each method's mean beside the paper's cell, so that a level far from the paper's shows too.

    The outcome is "not yet" until every method has its ``planned`` seeds (and at least two, for an interval)
    evaluated at 150k, the same seeds for every method (under fixed goals a seed draws the tasks' goals); pass curves
    read with ``load_curves(folder, reached=150_000)``. A group trained past 150k without an evaluation there is an
    error: its cell cannot be read.
    """
    horizon = CHECKPOINT_STEPS["150k"]
    needed = max(2, planned or 0)
    groups = {c.paper_method: c for c in curves.values() if c.benchmark == benchmark and c.paper_method}
    for m, c in groups.items():
        if m in TABLE1_PAPER_METHODS and c.steps[-1] >= horizon and horizon not in c.steps:
            raise ValueError(f"{c.label} on {benchmark} is evaluated to {int(c.steps[-1]):,} steps but not at "
                             f"{horizon:,}: Table I's cell needs the evaluation at 150k")
    at_horizon = {m: groups[m].seeds if m in groups and horizon in groups[m].steps else []
                  for m in TABLE1_PAPER_METHODS}
    if any(len(seeds) < needed for seeds in at_horizon.values()):
        counts = "; ".join(f"{m} {len(seeds)} of {needed}" for m, seeds in at_horizon.items())
        # Curves hold the steps all their seeds have: in a group of several seeds read short of 150k, a seed at 150k
        # is hidden by a shorter one, and only curves read with reached= count it.
        cut = [f"{m}'s {len(groups[m].seeds)} seeds to {int(groups[m].steps[-1]):,}" for m in TABLE1_PAPER_METHODS
               if m in groups and len(groups[m].seeds) > 1 and groups[m].steps[-1] < horizon]
        hidden = (f" (these curves hold {', '.join(cut)} steps, the steps all of a group's seeds have: a seed at "
                  "150k is counted in curves read with load_curves(folder, reached=150_000))") if cut else ""
        return {"outcome": "not yet", "comparisons": [],
                "text": f"not yet: seeds at 150k steps per task: {counts}; nothing to state about Table I{hidden}"}
    if len({tuple(sorted(seeds)) for seeds in at_horizon.values()}) > 1:
        listed = "; ".join(f"{m} {sorted(seeds)}" for m, seeds in at_horizon.items())
        return {"outcome": "not yet", "comparisons": [],
                "text": f"not yet: the methods' seeds at 150k differ ({listed}); the same seeds must be compared"}
    tsac = groups["TSAC"]
    comparisons = [probability_of_improvement(tsac, groups[m], step=horizon, reps=reps, last=last)
                   for m in TABLE1_PAPER_METHODS[1:]]
    beaten = [p["low"] > 0.5 for p in comparisons]
    beats_tsac = [p["high"] < 0.5 for p in comparisons]
    if all(beaten):
        outcome = "confirms"
    elif any(beats_tsac):
        outcome = "contradicts"
    elif any(beaten):
        outcome = "partly confirms"
    else:
        outcome = "neither confirms nor contradicts"
    paper = {m: float(r["mean"]) for m, r in table1_paper_cells(benchmark, path).items()}
    mean = {m: float(task_success(groups[m], horizon, last).mean()) for m in TABLE1_PAPER_METHODS}
    means = ", ".join(f"{m} {mean[m]:.2f} (paper {paper[m]:.3f})" if m in paper else f"{m} {mean[m]:.2f}"
                      for m in sorted(TABLE1_PAPER_METHODS, key=lambda m: -mean[m]))
    detail = "; ".join(f"P(TSAC > {p['y']}) = {p['value']:.2f} [{p['low']:.2f}, {p['high']:.2f}]" for p in comparisons)
    seeds = len(tsac.seeds)
    return {"outcome": outcome, "comparisons": comparisons,
            "text": f"{outcome} Table I's ordering (TSAC above CARE and MT-SAC) at 150k steps per task, at CPU scale: "
                    f"mean success over the last {last} evaluations {means}; {detail} (95% bootstrap intervals over "
                    f"seeds, {seeds} a side)"}


def progress_table(folder: str | Path, last: int = 5, study: Study | None = None) -> list[dict]:
    """Where each planned run of a study folder (or its export) stands: every run of ``study`` (default: the one its
    study.json records), in plan order,
    with its state (not started: nothing evaluated; complete: done training to the study's horizon, as
    :meth:`tsac_lite.run.rundir.RunDir.finished` has it, so a run whose last session never finished is partial and
    is resumed; partial otherwise), the steps evaluated so far, the success of its last evaluation
    and the mean over its ``last`` evaluations so far (each run on its own: no seed waits for another), the sessions
    that trained it and the commit of the last (:func:`provenance_table` lists them all)."""
    folder = Path(folder)
    study = study or read_study(folder)
    rows = []
    for spec in plan(study):
        run_dir = folder / spec.path
        run = RunDir(run_dir)
        sessions = run.sessions()
        metrics = load_metrics(run_dir) if (run_dir / METRICS_FILE).exists() else {"env_steps": np.array([])}
        steps = int(metrics["env_steps"][-1]) if len(metrics["env_steps"]) else 0
        success = metrics.get("eval_success", np.array([]))
        state = "not started" if not steps else "complete" if run.finished(spec.config.steps) else "partial"
        rows.append({"run": str(spec.path), "state": state, "steps": steps,
                     "last_eval": float(success[-1]) if len(success) else np.nan,
                     "last": float(success[-last:].mean()) if len(success) else np.nan,
                     "sessions": len(sessions), "commit": _commit(sessions[-1]) if sessions else ""})
    return rows


# ----------------------------------------------------------------------------------------------------------------
# A study folder (or its export): the study it records, how its runs differ from the paper's settings, where and
# when they were trained.

def read_study(folder: str | Path) -> Study:
    """The study recorded in a study folder (or its export)."""
    path = Path(folder) / STUDY_FILE
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: {folder} is not a study folder")
    return Study.from_dict(load_json(path))


def paper_settings() -> TrainConfig:
    """The paper's settings as far as they are known: TrainConfig's defaults (mtrl's networks, optimiser and batch)
    on the benchmark as mtrl ran it (:data:`tsac_lite.experiments.catalogue.MTRL_BENCHMARK`)."""
    return config_lib.with_overrides(TrainConfig(), catalogue.MTRL_BENCHMARK)


def reduced_settings(folder: str | Path) -> list[str]:
    """How a study's runs differ from the paper's settings (:func:`paper_settings`), beyond method, task, seed,
    horizon (``steps``, which the paper varies itself), the task id of MT-SAC (a method's own), device, and the
    cadence of checkpoints and evaluations (the paper gives none)."""
    spec = plan(read_study(folder))[0]
    return config_lib.compare(paper_settings(), spec.config,
                              may_differ=("algo", "benchmark", "seed", "steps", "device", "torch_threads",
                                          "checkpoint_every", "eval_every", "one_hot_input"))


def _commit(session: dict) -> str:
    """A training session's commit as the tables show it: its first 10 digits, '+changes' for uncommitted edits."""
    return (session.get("commit") or "unknown")[:10] + ("+changes" if session.get("dirty") else "")


def _session_end(session: dict) -> str:
    """How a training session ended, as :func:`provenance_table` shows it: the time it finished; 'stopped at step
    N, <time>' for one stopped on request (with a checkpoint, resumed next time); 'running or killed' for one that
    recorded neither."""
    if "finished" in session:
        return session["finished"]
    if "stopped" in session:
        at = f" at step {session['to_step']:,}" if session.get("to_step") is not None else ""
        return f"stopped{at}, {session['stopped']}"
    return "running or killed"


def provenance_table(folder: str | Path) -> list[dict]:
    """One row per run of a study folder (or its export): commit(s), machine, sessions and steps trained, when the
    first session started and how the last one ended (``finished``: :func:`_session_end`)."""
    rows = []
    for run in study_runs(folder):
        run_dir = RunDir(run.path)
        sessions = run_dir.sessions()
        commits = sorted({_commit(s) for s in sessions})
        rows.append({"run": str(run.path.relative_to(folder)), "steps": run_dir.trained_steps(),
                     "sessions": len(sessions), "commit": ", ".join(commits) or "unknown",
                     "machine": ", ".join(sorted({s["machine"] for s in sessions})) or "unknown",
                     "started": sessions[0]["started"] if sessions else "",
                     "finished": _session_end(sessions[-1]) if sessions else ""})
    return rows


# ----------------------------------------------------------------------------------------------------------------
# Committed studies as yardsticks for shorter runs (the notebooks draw their runs over them).

COMMITTED_STUDIES = ("table1-mt10-cpu", "tsac-diagnosis-mt10", "tsac-diagnosis", "cpu-mt10")
"""The committed study exports (folders of the repository's ``data/results/``) that a short run can be drawn over,
longest horizon first (a folder that is not there yet is skipped)."""
IGNORED_IN_COMPARISONS = ("seed", "steps", "device", "torch_threads", "checkpoint_every")
"""Config fields that never make two runs' curves incomparable: which seed, how far, where, and checkpoint cadence."""


@dataclass
class Reference:
    """One method of a committed study on one benchmark, over its seeds: what a shorter run is drawn over."""

    study: str
    folder: Path
    curves: Curves

    @property
    def label(self) -> str:
        """'<study>: <method label>, <n> seed(s), <steps> steps'."""
        c = self.curves
        seeds = f"{len(c.seeds)} seed{'s' if len(c.seeds) > 1 else ''}"
        return f"{self.study}: {c.label}, {seeds}, {int(c.steps[-1]):,} steps"

    def run_dirs(self) -> list[Path]:
        return [self.folder / run_path(self.curves.benchmark, self.curves.method, s) for s in self.curves.seeds]

    def column(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(steps, values) of one metrics.csv column: values (seeds, evaluations) on the evaluations every seed has,
        NaN where a run does not log the column."""
        steps = self.curves.steps
        rows = []
        for run_dir in self.run_dirs():
            m = load_metrics(run_dir)
            rows.append(m[name][_rows_at(m["env_steps"], steps)] if name in m else np.full(len(steps), np.nan))
        return steps, np.array(rows, dtype=float)

    def wall_time_at(self, step: int) -> float:
        """Seconds the reference's runs took to reach ``step`` (their mean over seeds, interpolated between
        evaluations; NaN past their horizon): the time a run of the same settings takes on the machine they ran on."""
        steps, seconds = self.column("wall_time")
        if step > steps[-1]:
            return float("nan")
        return float(np.mean([np.interp(step, np.r_[0, steps], np.r_[0.0, s]) for s in seconds]))

    def config(self) -> TrainConfig:
        """The TrainConfig its first seed trained with (fields saved before they existed read as they trained)."""
        return RunDir(self.run_dirs()[0]).config()

    def differences(self, cfg) -> list[str]:
        """How this reference's runs were configured unlike ``cfg`` (a TrainConfig), as 'field: ours -> theirs',
        leaving out :data:`IGNORED_IN_COMPARISONS`, config sections neither algorithm reads, and the success test
        under v2 rewards (where both tests are the same)."""
        theirs = self.config()
        return config_lib.compare(cfg, theirs, may_differ=IGNORED_IN_COMPARISONS, read_by=(cfg.algo, theirs.algo),
                                  success_alike=True)


def committed_references(benchmark: str, methods: dict[str, list[str]] | None = None, *,
                         root: str | Path) -> list[Reference]:
    """The committed runs on ``benchmark`` to draw a short run over: for each study of ``methods`` ({study folder
    name: [method, ...]}; default every method of every :data:`COMMITTED_STUDIES` folder), the methods it holds, in
    the order asked. ``root`` is the folder that holds the study exports (the repository's ``data/results``); studies
    or methods not (yet) in it are skipped. A study still growing gives each method's furthest seeds, so a seed just
    started does not cut a longer reference back to its first evaluations."""
    root = Path(root)
    wanted = methods if methods is not None else {s: None for s in COMMITTED_STUDIES}
    found = []
    for study, names in wanted.items():
        folder = root / study
        if not any(folder.glob(f"{benchmark}/*/seed*/{METRICS_FILE}")):
            continue
        curves = {m: c for (m, b), c in load_curves(folder, furthest=True).items() if b == benchmark}
        for name in (names if names is not None else sorted(curves)):
            if name in curves:
                found.append(Reference(study, folder, curves[name]))
    return found
