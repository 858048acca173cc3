"""Tables of results as rows of dicts, and their text: the paper's published numbers (Tables I-III) with our cells
beside them, Table I's MT10 cells at CPU scale and what they say about its ordering, Fig. 6's ordering of the editing
functions by the same rule, a study's variants side by side, the MT-SAC gap study against its baseline, Table I's cells
as mtrl's evaluation cadence would read them (:func:`cadence_cells`), what TSAC's correction adds to its shared policy
(:func:`correction_reading`), how soon each method reaches a level of success (:func:`steps_to_levels`), and
:func:`format_table`, which prints any of them.

A cell is read from curves over seeds (:mod:`tsac_lite.experiments.study_curves`) with the statistics of
:mod:`tsac_lite.experiments.statistics`: smoothed curves at the paper's checkpoints, or, for Table I at CPU scale, the
single evaluation at 150k beside the mean of the last evaluations up to there.
"""

from __future__ import annotations

import csv
import math
from importlib import resources
from pathlib import Path

import numpy as np

from tsac_lite.experiments.catalogue import MTRL_BENCHMARK
from tsac_lite.experiments.layout import study_runs
from tsac_lite.experiments.statistics import (
    Summary,
    at_step,
    best,
    mean_and_stderr,
    probability_of_improvement,
    smooth,
    task_success,
)
from tsac_lite.experiments.study import Study, plan
from tsac_lite.experiments.study_curves import (
    FIG6_EDITINGS,
    Curves,
    fig6_sources,
    paper_method_of,
    rows_at,
    shared_steps,
)
from tsac_lite.run.files import load_json
from tsac_lite.run.metrics import METRICS_FILE, load_metrics
from tsac_lite.run.rundir import ROBUST_SCORE_FILE

PAPER_RESULTS = Path(str(resources.files("tsac_lite") / "data" / "paper_results.csv"))
"""The paper's published numbers, shipped with the package."""
CHECKPOINT_STEPS = {"150k": 150_000, "0.8M": 800_000, "1M": 1_000_000}
"""The paper's table columns, in steps per task ("best" is the fourth)."""


def paper_results(path: str | Path = PAPER_RESULTS) -> list[dict[str, str]]:
    """The published numbers of Tables I-III, one dict per cell (see tsac_lite/data/paper_results.csv)."""
    with Path(path).open(newline="") as f:
        return list(csv.DictReader(f))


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
            common = shared_steps(m["env_steps"][c] for m, c in zip(runs, cut))
            curve = np.mean([m["eval_success"][rows_at(m["env_steps"], common)] for m in runs], axis=0)
            first = _first_reaching(common, curve, 0.8)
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
    that reached the window's end. A variant ``explains`` the gap only if it lowers MT-SAC there by more than the two
    standard errors combined (``baseline - variant > se_baseline + se_variant``); a variant with fewer than two seeds
    there, or none, explains nothing yet (None). That test is necessary, not enough: ``ratio`` (variant / baseline)
    says how much of the gap a variant could account for, beside our MT-SAC's 2.5 times its paper cell. Each row's
    ``tasks`` holds each task's success in the window, the mean over the same seeds (:func:`gap_tasks` tabulates
    them: where a variant loses what it loses)."""
    low, high = window

    def scores(study: Path, method: str) -> dict[int, tuple[float, dict[str, float]]]:
        out = {}
        for run in study_runs(study, METRICS_FILE):
            if run.method == method and run.benchmark == benchmark:
                m = load_metrics(run.path)
                if len(m["env_steps"]) and m["env_steps"][-1] >= high:
                    inside = (m["env_steps"] >= low) & (m["env_steps"] <= high)
                    tasks = {k.removeprefix("eval_success/"): float(v[inside].mean()) for k, v in m.items()
                             if k.startswith("eval_success/")}
                    out[run.seed] = (float(m["eval_success"][inside].mean()), tasks)
        return dict(sorted(out.items()))

    def row(method: str, seeds: dict[int, tuple[float, dict[str, float]]]) -> dict:
        values = np.array([overall for overall, _ in seeds.values()])
        mean = float(values.mean()) if len(values) else np.nan
        stderr = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else np.nan
        names = list(dict.fromkeys(t for _, per_task in seeds.values() for t in per_task))
        tasks = {t: float(np.mean([per_task[t] for _, per_task in seeds.values() if t in per_task])) for t in names}
        return {"method": method, "seeds": len(values), "by_seed": {seed: v for seed, (v, _) in seeds.items()},
                "mean": mean, "stderr": stderr, "tasks": tasks}

    base = row(f"baseline ({baseline_method})", scores(Path(baseline), baseline_method))
    rows = [{**base, "difference": 0.0, "ratio": 1.0, "explains": None}]
    variants = sorted({r.method for r in study_runs(folder, METRICS_FILE) if r.benchmark == benchmark})
    for method in variants:
        r = row(method, scores(Path(folder), method))
        difference = base["mean"] - r["mean"]
        ready = r["seeds"] >= 2 and base["seeds"] >= 2
        r.update(difference=difference, ratio=r["mean"] / base["mean"] if base["mean"] > 0 else np.nan,
                 explains=bool(difference > base["stderr"] + r["stderr"]) if ready else None)
        rows.append(r)
    return rows


def gap_tasks(rows: list[dict]) -> list[dict]:
    """The rows of :func:`gap_reading` turned around: one row per task (in the baseline's order), one column per row
    of theirs (its ``method``) holding that task's success in the window, mean over its seeds; nan where a row has no
    seed there."""
    names = list(dict.fromkeys(t for r in rows for t in r["tasks"]))
    return [{"task": task, **{r["method"]: r["tasks"].get(task, np.nan) for r in rows}} for task in names]


def steps_to_levels(curves: dict[tuple[str, str], Curves], levels: tuple[float, ...] = (0.2, 0.3, 0.4),
                    window: int = 5, horizon: int | None = None) -> list[dict]:
    """How soon each group's success reaches each of ``levels``: the first evaluated step (up to ``horizon``, or the
    whole curve) at which its seed mean of the smoothed success (trailing mean over ``window`` evaluations, per seed,
    as the figures draw it) is at or above the level; NaN where it never is. The paper's "it takes around 1 million
    steps for the Multi-task SAC agent to reach the accuracy that our TSAC agent achieves around 300 thousand steps"
    is this reading at its horizon."""
    rows = []
    for c in curves.values():
        keep = c.steps <= horizon if horizon is not None else np.ones(len(c.steps), dtype=bool)
        mean = smooth(c.success[:, keep], window).mean(0)
        steps = c.steps[keep]
        row = {"method": c.label, "benchmark": c.benchmark, "seeds": len(c.seeds)}
        for level in levels:
            row[f"to_{level:g}"] = _first_reaching(steps, mean, level)
        rows.append(row)
    return rows


def _first_reaching(steps: np.ndarray, curve: np.ndarray, level: float) -> float:
    """The first of ``steps`` at which ``curve`` is at or above ``level`` (NaN if never); success rates are multiples
    of 1/(tasks x episodes), so a float a hair below the level counts."""
    reached = np.flatnonzero(curve >= level - 1e-9)
    return int(steps[reached[0]]) if reached.size else np.nan


CORRECTION_SCORES = ("composed", "sp_alone", "difference", "perturbed", "perturbed_sp", "perturbed_difference")
"""The per-seed numbers :func:`correction_reading` summarises over seeds."""


def correction_reading(folder: str | Path, method: str = "tsac", benchmark: str = "MT10",
                       step: int = CHECKPOINT_STEPS["150k"], last: int = 5) -> dict:
    """What TSAC's correction adds to its shared policy at ``step``, from a study's committed runs of ``method``.

    The paper evaluates the composed policy only. A TSAC run also evaluates the SP alone (delta = 0, the action
    h(a_hat, 0)) on the same episodes (``eval_success_sp``); the SP was trained with the correction applied, so this
    asks what the trained ACP adds to the trained SP, not what the SP would have learnt alone. Each seed that
    reached ``step`` is scored by its mean over its last ``last`` evaluations up to ``step`` (as Table I's cells
    are), composed and SP alone, and, where its ``robust_score.json`` is for ``step`` and holds the SP alone's, by
    the perturbed scores of both (NaN where it does not). ``summary`` has each score's mean and standard error over
    seeds (``difference``: composed minus SP alone, per seed); ``tasks`` the per-task means over seeds of both;
    ``curve`` both over the evaluation steps to ``step`` that every seed has (``steps``; ``composed`` and ``sp_alone``,
    seeds x steps, unsmoothed); ``text`` says it in a sentence."""
    seeds, tasks, curves = [], {}, []
    for run in study_runs(folder, METRICS_FILE):
        if (run.method, run.benchmark) != (method, benchmark):
            continue
        m = load_metrics(run.path)
        if not len(m["env_steps"]) or m["env_steps"][-1] < step:
            continue
        if "eval_success_sp" not in m:
            raise ValueError(f"{run.path}: its metrics.csv has no eval_success_sp (not a TSAC run, or run with "
                             "tsac.eval_sp_alone off)")
        upto = m["env_steps"] <= step
        window = np.flatnonzero(upto)[-last:]
        curves.append((m["env_steps"][upto], m["eval_success"][upto], m["eval_success_sp"][upto]))
        row = {"seed": run.seed, "composed": float(m["eval_success"][window].mean()),
               "sp_alone": float(m["eval_success_sp"][window].mean()),
               **{key: float(m[key][window].mean()) if key in m else np.nan
                  for key in ("delta_det_abs", "clip_saturation")}}
        row["difference"] = row["composed"] - row["sp_alone"]
        row.update(perturbed=np.nan, perturbed_sp=np.nan, perturbed_difference=np.nan)
        record = run.path / ROBUST_SCORE_FILE
        robust = load_json(record) if record.exists() else {}
        scores = robust.get("scores", {}) if robust.get("step") == step else {}
        if {"perturbed", "perturbed_sp"} <= set(scores):
            row["perturbed"] = float(np.mean(list(scores["perturbed"].values())))
            row["perturbed_sp"] = float(np.mean(list(scores["perturbed_sp"].values())))
            row["perturbed_difference"] = row["perturbed"] - row["perturbed_sp"]
        seeds.append(row)
        for key, value in m.items():
            if key.startswith("eval_success/"):
                name = key.removeprefix("eval_success/")
                tasks.setdefault(name, []).append((float(value[window].mean()),
                                                   float(m[f"eval_success_sp/{name}"][window].mean())))
    summary = {}
    for key in CORRECTION_SCORES:
        values = np.array([r[key] for r in seeds if np.isfinite(r[key])])
        mean, stderr = mean_and_stderr(values[:, None]) if len(values) else (np.array([np.nan]),) * 2
        summary[key] = {"mean": float(mean[0]), "stderr": float(stderr[0]), "seeds": len(values)}
    per_task = [{"task": name, "composed": float(np.mean([c for c, _ in v])),
                 "sp_alone": float(np.mean([a for _, a in v]))} for name, v in tasks.items()]
    shared = np.array(sorted(set.intersection(*(set(c[0].tolist()) for c in curves)))) if curves else np.array([])
    curve = {"steps": shared, "composed": np.array([c[np.isin(at, shared)] for at, c, _ in curves]),
             "sp_alone": np.array([a[np.isin(at, shared)] for at, _, a in curves])}
    return {"seeds": seeds, "summary": summary, "tasks": per_task, "curve": curve,
            "text": _correction_text(seeds, summary, step, last)}


def fig6_corrections(table1: str | Path, fig6: str | Path, benchmark: str = "MT10",
                     step: int = CHECKPOINT_STEPS["150k"], last: int = 5) -> dict[str, dict]:
    """:func:`correction_reading` of each editing function of Fig. 6 at CPU scale, read where
    :func:`study_curves.fig6_sources` says, for every function whose folder exists: what each function's correction
    adds to its SP."""
    return {name: correction_reading(folder, method, benchmark, step, last)
            for name, (folder, method) in fig6_sources(table1, fig6).items() if folder.exists()}


def _correction_text(seeds: list[dict], summary: dict, step: int, last: int) -> str:
    if not seeds:
        return f"no run has reached {step:,} steps yet"

    def pm(key: str) -> str:
        cell = summary[key]
        return f"{cell['mean']:.2f}" + ("" if np.isnan(cell["stderr"]) else f" ± {cell['stderr']:.2f}")

    above = sum(r["difference"] > 0 for r in seeds)
    below = sum(r["difference"] < 0 for r in seeds)
    text = (f"at {step:,} steps (last {last} evaluations, {len(seeds)} seed{'s' * (len(seeds) != 1)}) the composed "
            f"policy scores {pm('composed')} and the SP alone {pm('sp_alone')}: the correction adds "
            f"{pm('difference')}, above the SP alone on {above} of {len(seeds)} seeds and below it on {below}")
    robust = summary["perturbed_difference"]["seeds"]
    if robust:
        text += (f"; over perturbed episodes {pm('perturbed')} against {pm('perturbed_sp')} "
                 f"({robust} seed{'s' * (robust != 1)}; difference {pm('perturbed_difference')})")
    return text


MTRL_EVAL_FREQ = 10_000
"""mtrl's ``experiment.eval_freq`` for Meta-World (``config/experiment/metaworld.yaml``), in steps per task."""
MTRL_EVAL_EVERY = math.lcm(MTRL_BENCHMARK["max_episode_steps"], MTRL_EVAL_FREQ)
"""Where mtrl evaluates with its 150-step episodes (``catalogue.MTRL_BENCHMARK``): its ``multitask.Experiment.run``
tests ``step % eval_freq == 0`` only inside ``step % max_episode_steps == 0``, so an evaluation falls every
lcm(150, 10,000) = 30,000 steps per task (and at step 0)."""


def cadence_cells(curves: dict[tuple[str, str], Curves], every: int = MTRL_EVAL_EVERY,
                  windows: tuple[int, ...] = (1, 2, 3, 4, 5), benchmark: str = "MT10",
                  path: str | Path = PAPER_RESULTS) -> list[dict]:
    """Table I's cells as a run evaluated only every ``every`` steps would read them: for each group that reached
    150k on ``benchmark`` and each ``k`` in ``windows``, the mean over seeds (and its standard error) of each seed's
    mean success over the last ``k`` of those evaluations up to 150k, beside the paper's cell. ``from_step`` is the
    first evaluation in the window. A ValueError names the steps a group was not evaluated at."""
    horizon = CHECKPOINT_STEPS["150k"]
    if not (isinstance(every, int) and 1 <= every <= horizon):
        raise ValueError(f"every={every!r}: give a whole number of steps from 1 to {horizon:,}")
    wanted = np.arange(every, horizon + 1, every)
    for k in windows:
        if not (isinstance(k, int) and 1 <= k <= len(wanted)):
            raise ValueError(f"window {k!r}: from 1 to {len(wanted)} evaluations of every {every:,} steps")
    published = table1_paper_cells(benchmark, path)
    rows = []
    for c in curves.values():
        if c.benchmark != benchmark or horizon not in c.steps:
            continue
        missing = sorted(set(wanted.tolist()) - set(c.steps.tolist()))
        if missing:
            raise ValueError(f"{c.label}: no evaluation at steps {missing} (every {every:,} asked)")
        at = c.success[:, rows_at(c.steps, wanted)]
        paper = published.get(c.paper_method)
        for k in windows:
            mean, stderr = mean_and_stderr(at[:, -k:].mean(axis=1)[:, None])
            rows.append({"method": c.label, "paper_method": c.paper_method, "seeds": len(c.seeds), "window": k,
                         "from_step": int(wanted[-k]), "mean": float(mean[0]), "stderr": float(stderr[0]),
                         "paper_mean": float(paper["mean"]) if paper else np.nan,
                         "paper_stderr": float(paper["stderr"]) if paper else np.nan})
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


# ----------------------------------------------------------------------------------------------------------------
# Table I's MT10 cells from a study at CPU scale, as far as it has come, and what they say about the paper's claim.

TABLE1_PAPER_METHODS = ("TSAC", "CARE", "MT-SAC", "Soft-Mod", "PCGrad")
"""Table I's MT10 rows by their paper names (as in paper_results.csv): TSAC, then the baselines it is judged against."""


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


def table1_methods(study: Study) -> tuple[str, ...]:
    """The Table I methods (paper names, in Table I's order) that ``study`` trains runs of, as its runs' curves will
    be labelled (:func:`~tsac_lite.experiments.study_curves.paper_method_of`): the ``methods`` of
    :func:`table1_outcome` for a study that trains only some of them."""
    trained = {paper_method_of(s.method, s.config.algo, s.config.one_hot_input) for s in plan(study)}
    return tuple(m for m in TABLE1_PAPER_METHODS if m in trained)


def table1_two_settings(first: list[dict], second: list[dict]) -> list[dict]:
    """The ``last`` cells of two Table I studies in two settings (rows of :func:`table1_cells`), side by side, one row
    per group the second study has runs of, matched by label: the paper's cell (nan for a group that stands for no
    paper method, as one-hot MT-SAC), the first setting's (``first_mean``, with ``first_seeds_of``), the second's
    (``second_mean``, with ``seeds_of``), each with its standard error, and ``ratio`` (second / first; nan where the
    first has no runs or scores 0). Where the two hold different seeds, the ratio compares different seeds."""
    earlier = {r["method"]: r for r in first if r["seeds"]}
    rows = []
    for r in second:
        if not r["seeds"]:
            continue
        e = earlier.get(r["method"], {})
        before = e.get("last_mean", np.nan)
        rows.append({"method": r["method"], "paper_mean": r["paper_mean"], "paper_stderr": r["paper_stderr"],
                     "first_mean": before, "first_stderr": e.get("last_stderr", np.nan),
                     "first_seeds_of": e.get("seeds_of", "0"),
                     "second_mean": r["last_mean"], "second_stderr": r["last_stderr"],
                     "ratio": np.nan if np.isnan(before) or before == 0 else r["last_mean"] / before,
                     "seeds_of": r["seeds_of"]})
    return rows


def table1_outcome(curves: dict[tuple[str, str], Curves], benchmark: str = "MT10", reps: int = 10_000,
                   planned: int | None = None, last: int = 5, path: str | Path = PAPER_RESULTS,
                   methods: tuple[str, ...] = TABLE1_PAPER_METHODS) -> dict:
    """Whether our runs bear out Table I's ordering at 150k steps per task (TSAC above every baseline), in one line.

    The scores are the cells' own: each seed's per-task success averaged over the ``last`` evaluations up to 150k,
    as in :func:`table1_cells`' ``last`` column. The test is P(TSAC > baseline) over tasks
    (:func:`~tsac_lite.experiments.statistics.probability_of_improvement`) with its 95% interval from a bootstrap over
    whole seeds: a baseline is beaten where the interval lies above 0.5 and beats TSAC where it lies below.

    TSAC is judged against every baseline of ``methods`` (Table I's paper names in its order, TSAC first; default
    all of :data:`TABLE1_PAPER_METHODS`, :func:`table1_methods` for a study that trains only some) that has its
    ``planned`` seeds (and at least two, for an interval) evaluated at 150k: ``judged``. The Table I methods short
    of that are ``waiting``; while some baselines are, the text starts by saying that the verdict covers the judged
    baselines only and names the waiting ones. Over the judged baselines: "confirms": every one beaten;
    "contradicts": one beats TSAC; "partly confirms": some beaten, not all; otherwise the intervals span 0.5 and the
    runs "neither confirm nor contradict" it. It judges the ordering only, at CPU scale; the text gives each judged
    method's mean beside the paper's cell, so that a level far from the paper's shows too.

    The outcome is "not yet", with nothing judged, while TSAC or every baseline is short of its planned seeds at 150k,
    or while TSAC's seeds at 150k and the judged baselines' differ (under fixed goals a seed draws the tasks' goals,
    so the same seeds must be compared); pass curves read with ``load_curves(folder, reached=150_000)``. A group of a
    Table I method trained past 150k without an evaluation there is an error: its cell cannot be read.

    Returns ``outcome``, ``text``, ``comparisons`` (one probability of improvement per judged baseline), ``judged``
    and ``waiting`` (paper method names, in Table I's order).
    """
    horizon = CHECKPOINT_STEPS["150k"]
    groups = {c.paper_method: c for c in curves.values() if c.benchmark == benchmark and c.paper_method}
    paper = {m: float(r["mean"]) for m, r in table1_paper_cells(benchmark, path).items()}
    if not methods or methods[0] != "TSAC" or list(methods) != [m for m in TABLE1_PAPER_METHODS if m in methods]:
        raise ValueError(f"methods {list(methods)}: TSAC first, then baselines of {list(TABLE1_PAPER_METHODS[1:])} "
                         "in that order, each once")
    return ordering_outcome({m: groups.get(m) for m in methods}, horizon, "Table I", planned, reps, last, paper=paper)


def fig6_outcome(groups: dict[str, Curves], reps: int = 10_000, planned: int | None = None, last: int = 5) -> dict:
    """Whether our runs bear out Fig. 6's ordering at 150k steps per task (``sp_dominated`` above ``acp_dominated``,
    ``equal`` and ``softclip``), in one line, by the rule of :func:`ordering_outcome` on the curves of
    :func:`~tsac_lite.experiments.study_curves.fig6_groups` (read with ``reached=150_000``). The paper draws Fig. 6
    over 1M steps and states no horizon for its ordering; 150k is the Table I runs' horizon, which the
    ``sp_dominated`` curves are. The text gives each function's mean, so that "equal barely learns", the paper's
    other reading of Fig. 6, shows too."""
    horizon = CHECKPOINT_STEPS["150k"]
    return ordering_outcome({name: groups.get(name) for name in FIG6_EDITINGS}, horizon, "Fig. 6", planned, reps,
                            last)


def _listed(names: list[str]) -> str:
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} and {names[-1]}"


def ordering_outcome(groups: dict[str, Curves | None], step: int, what: str, planned: int | None = None,
                     reps: int = 10_000, last: int = 5, paper: dict[str, float] | None = None) -> dict:
    """Whether the first of ``groups`` (name -> curves, None for a group without runs) is above each of the others at
    ``step``: the rule of Table I's verdict (:func:`table1_outcome`) and Fig. 6's (:func:`fig6_outcome`).

    Each seed's score is its per-task success averaged over the ``last`` evaluations up to ``step``; the test is
    P(first > other) over tasks with its 95% interval from a bootstrap over whole seeds
    (:func:`~tsac_lite.experiments.statistics.probability_of_improvement`). A group is ``waiting`` while it has fewer
    than its ``planned`` seeds (and at least two, for an interval) evaluated at ``step``; the others are ``judged``.
    Over the judged: "confirms" where every one is beaten (the interval above 0.5), "contradicts" where one beats the
    first (below 0.5), "partly confirms" where some are beaten, otherwise "neither confirms nor contradicts". The
    outcome is "not yet", with nothing judged, while the first group or every other is waiting, or while their seeds
    at ``step`` differ (under fixed goals a seed draws the tasks' goals, so the same seeds must be compared). A group
    evaluated past ``step`` without an evaluation there is a ValueError: its score at ``step`` cannot be read.

    Returns ``outcome``, ``comparisons`` (one per judged group), ``judged``, ``waiting``, ``text`` and ``hidden`` (a
    note where curves read short of ``step`` hide a seed that has reached it). The text names ``what`` the ordering
    is of; for "not yet" it gives the reason, otherwise the verdict with each compared group's mean (beside its
    ``paper`` cell where given) and each P(first > other) with its interval, and, while some groups are waiting, it
    starts by saying that the verdict covers the judged ones only.
    """
    names = list(groups)
    needed = max(2, planned or 0)
    for c in groups.values():
        if c is not None and c.steps[-1] >= step and step not in c.steps:
            raise ValueError(f"{c.label} on {c.benchmark} is evaluated to {int(c.steps[-1]):,} steps but not at "
                             f"{step:,}: {what}'s reading needs the evaluation at {step // 1000}k")
    seeds_at = {m: c.seeds if c is not None and step in c.steps else [] for m, c in groups.items()}
    waiting = [m for m, seeds in seeds_at.items() if len(seeds) < needed]
    judged = [m for m in names[1:] if m not in waiting]
    # Curves hold the steps all their seeds have: in a group of several seeds read short of the step, a seed there is
    # hidden by a shorter one, and only curves read with reached= count it.
    cut = [f"{m}'s {len(c.seeds)} seeds to {int(c.steps[-1]):,}" for m, c in groups.items()
           if c is not None and len(c.seeds) > 1 and c.steps[-1] < step]
    hidden = (f" (these curves hold {', '.join(cut)} steps, the steps all of a group's seeds have: a seed at "
              f"{step // 1000}k is counted in curves read with load_curves(folder, reached={step:_}))") if cut else ""
    result = {"outcome": "not yet", "comparisons": [], "judged": [], "waiting": waiting, "hidden": hidden}
    if names[0] in waiting or not judged:
        counts = "; ".join(f"{m} {len(seeds)} of {needed}" for m, seeds in seeds_at.items())
        return {**result, "text": f"not yet: seeds at {step // 1000}k steps per task: {counts}; nothing to state "
                                  f"about {what}{hidden}"}
    compared = [names[0], *judged]
    if len({tuple(sorted(seeds_at[m])) for m in compared}) > 1:
        listed = "; ".join(f"{m} {sorted(seeds_at[m])}" for m in compared)
        return {**result, "text": f"not yet: the methods' seeds at {step // 1000}k differ ({listed}); the same seeds "
                                  "must be compared"}
    comparisons = [probability_of_improvement(groups[names[0]], groups[m], step=step, reps=reps, last=last)
                   for m in judged]
    beaten = [p["low"] > 0.5 for p in comparisons]
    beats_first = [p["high"] < 0.5 for p in comparisons]
    if all(beaten):
        outcome = "confirms"
    elif any(beats_first):
        outcome = "contradicts"
    elif any(beaten):
        outcome = "partly confirms"
    else:
        outcome = "neither confirms nor contradicts"
    paper = paper or {}
    mean = {m: float(task_success(groups[m], step, last).mean()) for m in compared}
    means = ", ".join(f"{m} {mean[m]:.2f} (paper {paper[m]:.3f})" if m in paper else f"{m} {mean[m]:.2f}"
                      for m in sorted(compared, key=lambda m: -mean[m]))
    detail = "; ".join(f"P({names[0]} > {p['y']}) = {p['value']:.2f} [{p['low']:.2f}, {p['high']:.2f}]"
                       for p in comparisons)
    others = _listed(judged)
    scope = f"on {others} only ({', '.join(waiting)} not yet at {step // 1000}k): " if waiting else ""
    text = (f"{scope}{outcome} {what}'s ordering ({names[0]} above {others}) at {step // 1000}k steps per task, at CPU "
            f"scale: mean success over the last {last} evaluations {means}; {detail} (95% bootstrap intervals over "
            f"seeds, {len(groups[names[0]].seeds)} a side){hidden}")
    return {**result, "outcome": outcome, "comparisons": comparisons, "judged": judged, "text": text}
