"""Figures from run directories: one run's training curves, and several runs' success side by side.

Every method is drawn in its colour and under its name from :mod:`tsac_lite.experiments.styles`, the package's one
table of them; seeds drawn one by one are told apart by their markers, and the paper's cells are dotted lines in
their method's colour with a legend entry of their own."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from tsac_lite.experiments import reference_runs, statistics, study_curves, styles
from tsac_lite.run.metrics import load_metrics

_PANELS = (
    ("Evaluation success", ["eval_success", "eval_success_sp"], "success rate"),
    ("Returns", ["eval_return", "train_return"], "episode return"),
    ("Critic loss", ["critic_loss"], "loss"),
    ("Actor loss", ["actor_loss"], "loss"),
    ("Policy entropy", ["entropy", "sp_entropy", "acp_entropy"], "-log pi"),
    ("Speed", ["steps_per_second"], "steps/s (per task)"),
)


_LABELS = {"eval_success_sp": "eval_success_sp (SP alone, delta = 0)", "sp_entropy": "SP", "acp_entropy": "ACP"}
TEMPERATURE_PREFIX = "alpha"
"""Per-task temperature columns are ``alpha/<task>`` (SAC) and ``alpha_sp/<task>``, ``alpha_acp/<task>`` (TSAC)."""


def _prefixed(metrics: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in metrics.items() if k.startswith(prefix)}


def temperature_sets(columns) -> list[str]:
    """The per-task temperature sets among metrics.csv ``columns`` (``alpha``, ``alpha_sp``, ``alpha_acp``); per-task
    success columns such as ``eval_success_sp/<task>`` are not temperatures."""
    return sorted({k.split("/")[0] for k in columns if "/" in k and k.split("/")[0].startswith(TEMPERATURE_PREFIX)})


REFERENCE_COLOURS = ("0.55", "#c9a26b", "#8fb3c9", "#b79fcb", "#9cc49c", "#d39a9a")
"""Muted colours of committed reference curves of no method in :mod:`styles` (a reference of a method is drawn in
its method's colour, muted), so that the short runs drawn over them stand out."""
REFERENCE_STYLES = ("-", "--", "-.", (0, (1, 1)))
"""Line styles of references, one per study in the order given, so that two studies' runs of one method differ."""
Line = float | tuple[np.ndarray, np.ndarray]
"""An expected value drawn across a panel: a constant, or a curve (steps, values)."""


def _expected_lines(ax: plt.Axes, lines: Mapping[str, Line], colours: Mapping[str, str] | None = None) -> None:
    """Expected values in black (or in ``colours[label]``, e.g. one per editing function), each in its own dash."""
    for k, (label, value) in enumerate(lines.items()):
        style = dict(color=(colours or {}).get(label, "black"), lw=1, ls=(":", "--", "-.")[k % 3], label=label,
                     zorder=1)
        if isinstance(value, tuple):
            ax.plot(*value, **style)
        else:
            ax.axhline(value, **style)



def plot_run(run_dir: str | Path, save: str | Path | None = None, title: str | None = None) -> plt.Figure:
    """A grid of a run's curves: mean and per-task success, returns, losses, entropy, temperatures, speed.

    Panels whose columns the run does not have are left out, so the same call serves every algorithm.
    """
    m = load_metrics(run_dir)
    x = m["env_steps"]
    panels = [p for p in _PANELS if any(c in m for c in p[1])]
    temperatures = temperature_sets(m)
    n = len(panels) + len(temperatures) + 1
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False, constrained_layout=True)
    axes = axes.ravel()
    i = 0
    for title_, columns, ylabel in panels:
        ax = axes[i]
        for c in columns:
            if c in m:
                ax.plot(x, m[c], marker="o", ms=3, label=_LABELS.get(c, c))
        if title_ == "Evaluation success":
            ax.set_ylim(-0.03, 1.03)
        if sum(c in m for c in columns) > 1:
            ax.legend(fontsize=7)
        ax.set(title=title_, ylabel=ylabel)
        i += 1
    per_task = _prefixed(m, "eval_success/")
    ax = axes[i]
    if len(per_task) <= 20:
        image = _per_task_heatmap(ax, x, per_task)
        bar = fig.colorbar(image, ax=ax, shrink=0.9, pad=0.02)
        bar.set_label("success", fontsize=7, labelpad=1)
        bar.ax.tick_params(labelsize=6)
    else:  # fifty rows are unreadable in one panel: the count of tasks solved (plot_task_evaluations: each task)
        solved = np.array([per_task[t] for t in per_task]) > 0
        ax.plot(x, solved.sum(0), marker="o", ms=3, color="black")
        ax.set(title=f"Tasks solved at each evaluation (of {len(per_task)})", ylabel="tasks with success > 0",
               ylim=(-0.5, len(per_task) + 0.5))
    i += 1
    for name in temperatures:
        ax = axes[i]
        for task, values in _prefixed(m, name + "/").items():
            ax.plot(x, values, lw=1, label=task)
        ax.set(title=f"Temperatures ({name}) per task", yscale="log", ylabel=f"{name} (log scale)")
        if len(per_task) <= 10:
            ax.legend(fontsize=6, ncol=2)
        i += 1
    for ax in axes[i:]:
        ax.axis("off")
    for ax in axes[:i]:
        ax.set_xlabel("steps per task")
        ax.grid(alpha=0.3)
        if ax is not axes[len(panels)]:  # the per-task panel labels its own evaluations
            _steps_in_thousands(ax, x)
    fig.suptitle(title or str(run_dir))
    if save is not None:
        fig.savefig(save, dpi=110)
    return fig


def _steps_in_thousands(ax: plt.Axes, x: np.ndarray) -> None:
    """Step ticks as '25k' where a run is long, so that the labels of a 150k axis do not run into each other."""
    if len(x) and np.nanmax(x) >= 10_000:
        ax.xaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v / 1000:g}k"))


def _per_task_heatmap(ax: plt.Axes, x: np.ndarray, per_task: dict[str, np.ndarray], fontsize: float | None = None):
    names = list(per_task)
    grid = np.array([per_task[t] for t in names]).reshape(len(names), len(x))
    image = ax.imshow(grid, aspect="auto", vmin=0, vmax=1, cmap="viridis", interpolation="nearest",
                      extent=(-0.5, len(x) - 0.5, len(names) - 0.5, -0.5))
    if fontsize is None:
        fontsize = 6 if len(names) <= 10 else 3
    ax.set_yticks(range(len(names)), [t.removesuffix("-v3") for t in names], fontsize=fontsize)
    ticks = np.linspace(0, len(x) - 1, min(len(x), 5)).round().astype(int)
    ax.set_xticks(ticks, [f"{int(x[t]):,}" for t in ticks])
    ax.set_title("Success per task (evaluations)")
    ax.grid(False)
    return image


def plot_task_evaluations(run_dir: str | Path, column: str = "eval_success", title: str | None = None) -> plt.Figure:
    """Every task's success at every evaluation of one run, as a heatmap with tasks down (one readable row each,
    also at MT50's 50) and evaluations across, with a colour bar from 0 to 1; ``column`` picks the per-task columns
    (``eval_success`` or, for TSAC, ``eval_success_sp``)."""
    m = load_metrics(run_dir)
    per_task = _prefixed(m, column + "/")
    if not per_task:
        raise ValueError(f"{run_dir} has no {column}/<task> columns")
    fig, ax = plt.subplots(figsize=(max(5.0, 0.25 * len(m["env_steps"]) + 3.5), 0.17 * len(per_task) + 1.6),
                           constrained_layout=True)
    image = _per_task_heatmap(ax, m["env_steps"], per_task, fontsize=7)
    ax.set(xlabel="steps per task (evaluation)", title=title or f"{column} per task")
    fig.colorbar(image, ax=ax, label="success rate (fraction of evaluation episodes)", shrink=0.6)
    return fig


def plot_success(runs: Mapping[str, str | Path | list[str | Path]], ax: plt.Axes | None = None,
                 column: str = "eval_success") -> plt.Axes:
    """Success curves of several labelled runs on one axis; a label with several runs (seeds) shows their mean
    and standard error."""
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    for label, dirs in runs.items():
        dirs = [dirs] if isinstance(dirs, (str, Path)) else list(dirs)
        curves = [load_metrics(d) for d in dirs]
        length = min(len(c["env_steps"]) for c in curves)
        x = curves[0]["env_steps"][:length]
        _mean_band(ax, x, np.array([c[column][:length] for c in curves]), styles.name(label))
    ax.set(xlabel="steps per task", ylabel=column.replace("_", " "), ylim=(-0.03, 1.03))
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


def _mean_band(ax: plt.Axes, x: np.ndarray, y: np.ndarray, label: str, **kwargs) -> str:
    """The mean over rows of ``y`` as a line labelled with their number (one row: no band, so no error is drawn
    that there is none of), the standard error as a band, in ``label``'s colour (:mod:`styles`) unless one is
    given; returns the line's colour."""
    mean, stderr = statistics.mean_and_stderr(y)
    n = len(y)
    kwargs.setdefault("color", styles.colour(label))
    (line,) = ax.plot(x, mean, marker="o", ms=3, label=f"{label} (n={n})", **kwargs)
    if n > 1:
        ax.fill_between(x, mean - stderr, mean + stderr, color=line.get_color(), alpha=0.2)
    return line.get_color()


def plot_curves(curves: Mapping[tuple[str, str], study_curves.Curves], window: int = 5,
                title: str | None = None, lines: Mapping[str, Line] | None = None,
                references: Mapping[str, float] | None = None,
                partial: list[study_curves.Curves] | None = None) -> plt.Figure:
    """Fig. 5 of the paper for a study: one panel per benchmark, success smoothed (trailing mean over ``window``
    evaluations) with the mean over seeds and its standard error, one line per method; ``lines`` ({label: value})
    are drawn across every panel as reference values. ``partial`` (one-seed curves, :func:`study_curves.run_curves`) are
    runs still training, each drawn thin and dashed in its method's colour; ``references`` ({method: value}, a method
    named by its label or its paper name, e.g. the paper's cells) are dotted lines across, each in the colour of the
    method it belongs to."""
    partial = list(partial or [])
    benchmarks = list(dict.fromkeys([b for _, b in curves] + [c.benchmark for c in partial]))
    fig, axes = plt.subplots(1, len(benchmarks), figsize=(8.5 * len(benchmarks), 4), squeeze=False,
                             constrained_layout=True)
    for ax, benchmark in zip(axes[0], benchmarks):
        colours: dict[str, str] = {}
        for (_, b), c in curves.items():
            if b == benchmark:
                colours[c.label] = _mean_band(ax, c.steps, statistics.smooth(c.success, window), styles.curves_name(c),
                                              color=styles.curves_colour(c))
                colours.setdefault(c.paper_method, colours[c.label])
        for c in partial:
            if c.benchmark == benchmark:
                (line,) = ax.plot(c.steps, statistics.smooth(c.success, window)[0], ls="--", lw=1,
                                  marker=styles.seed_marker(c.seeds[0]), ms=3, markevery=max(1, len(c.steps) // 12),
                                  color=colours.get(c.label, styles.curves_colour(c)),
                                  label=f"{styles.curves_name(c)}, seed {c.seeds[0]} (training)")
                colours.setdefault(c.label, line.get_color())
                colours.setdefault(c.paper_method, line.get_color())
        for label, value in (references or {}).items():
            if label in colours and np.isfinite(value):
                ax.axhline(value, color=colours[label], ls=":", lw=1.2,
                           label=f"{styles.PAPER}: {label} {value:.3f}")
        _expected_lines(ax, lines or {})
        ax.set(title=benchmark, xlabel="steps per task", ylabel=f"success (smoothed over {window} evaluations)",
               ylim=(-0.03, 1.03))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    if title:
        fig.suptitle(title)
    return fig


def plot_correction(reading: dict, window: int = 5, title: str | None = None) -> plt.Figure:
    """The composed policy against the SP alone over training (:func:`tables.correction_reading`'s ``curve``): each
    smoothed (trailing mean over ``window`` evaluations), the mean over seeds with its standard error, and below it
    the difference, composed minus SP alone, seed by seed and as their mean."""
    curve = reading["curve"]
    steps, composed, alone = curve["steps"], curve["composed"], curve["sp_alone"]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(8.5, 5.5), sharex=True, height_ratios=(2, 1),
                                      constrained_layout=True)
    colour = styles.method_style("tsac-care").colour
    if len(steps):
        _mean_band(top, steps, statistics.smooth(composed, window), "composed policy", color=colour)
        _mean_band(top, steps, statistics.smooth(alone, window), "SP alone (delta = 0)", color="0.45", ls="--")
        difference = statistics.smooth(composed - alone, window)
        for seed, row in zip([r["seed"] for r in reading["seeds"]], difference):
            bottom.plot(steps, row, lw=0.8, color=colour, alpha=0.5, marker=styles.seed_marker(seed), ms=2.5,
                        markevery=max(1, len(steps) // 12), label=f"seed {seed}")
        bottom.plot(steps, difference.mean(0), lw=2, color=colour, label="mean over seeds")
    bottom.axhline(0.0, color="black", lw=0.8)
    _steps_in_thousands(bottom, steps)
    top.set(ylabel=f"success (smoothed over {window})", ylim=(-0.03, 1.03))
    bottom.set(xlabel="steps per task", ylabel="composed - SP alone")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    top.set_title(title or "What the correction adds: the composed policy against the SP alone, same episodes")
    return fig


def plot_variants(rows: list[dict], references: tuple[str, ...] = ("mtsac", "tsac"), title: str | None = None,
                  labels: Mapping[str, str] | None = None) -> plt.Figure:
    """The rows of :func:`tables.variant_table` side by side: for each method, its mean success over the last third
    of the horizon as a bar with its standard error, and each seed's value as a dot named by its seed, with the means of
    the ``references`` (those present) as dashed lines across; ``labels`` renames methods on the axis."""
    labels = labels or {}
    fig, ax = plt.subplots(figsize=(7, 0.45 * len(rows) + 1.4), constrained_layout=True)
    y = np.arange(len(rows))[::-1]
    means = [r["late_mean"] for r in rows]
    errors = [0.0 if np.isnan(r["late_stderr"]) else r["late_stderr"] for r in rows]
    ax.barh(y, means, xerr=errors, color="#c6d5e8", edgecolor="#4c72b0", capsize=3, height=0.6)
    for yi, r in zip(y, rows):
        seeds = r["late_by_seed"]
        for k, (seed, value) in enumerate(seeds.items()):  # seeds one above another, so equal values stay apart
            at = yi + 0.18 * (k - (len(seeds) - 1) / 2)
            ax.scatter(value, at, color="black", s=14, zorder=3)
            ax.annotate(str(seed), (value, at), xytext=(4, 0), textcoords="offset points", va="center", fontsize=6)
    fallback = iter(["#dd8452", "#55a868", "#c44e52", "#8172b3"])
    for name in references:
        for r in rows:
            if r["method"] == name and not np.isnan(r["late_mean"]):
                colour = styles.colour(labels.get(name, name)) or next(fallback, "grey")
                ax.axvline(r["late_mean"], ls="--", lw=1, color=colour,
                           label=f"{labels.get(name, name)}: {r['late_mean']:.2f}")
    ax.set_yticks(y, [f"{labels.get(r['method'], r['method'])} (n={r['seeds']})" for r in rows])
    ax.set(xlim=(-0.03, 1.03), xlabel="success, mean over the last third of the horizon (dots: seeds)")
    ax.grid(axis="x", alpha=0.3)
    if references:
        ax.legend(loc="lower right", fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def plot_task_success(curves: Mapping[tuple[str, str], study_curves.Curves], benchmark: str,
                      step: int | None = None) -> plt.Figure:
    """Per-task success (mean over seeds) of every method on ``benchmark`` at ``step`` (default: the last
    evaluation of each), as an annotated heatmap: methods down and tasks across, or, beyond 20 tasks (MT50), tasks
    down and methods across, one readable row per task."""
    group = [c for (_, b), c in curves.items() if b == benchmark]
    if not group:
        raise ValueError(f"no runs on {benchmark!r}; benchmarks are {sorted({b for _, b in curves})}")
    tasks = group[0].tasks
    grid = np.array([statistics.task_success(c, step).mean(0) for c in group])
    methods = [f"{styles.curves_name(c)} (n={len(c.seeds)})" for c in group]
    names = [t.removesuffix("-v3") for t in tasks]
    tall = len(tasks) > 20
    if tall:
        grid = grid.T
        fig, ax = plt.subplots(figsize=(1.6 * len(group) + 3.5, 0.17 * len(tasks) + 1.8), constrained_layout=True)
    else:
        fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(tasks) + 2), 0.5 * len(group) + 1.8),
                               constrained_layout=True)
    image = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", aspect="auto")
    rows, columns = (names, methods) if tall else (methods, names)
    ax.set_yticks(range(len(rows)), rows, fontsize=7 if tall else None)
    ax.set_xticks(range(len(columns)), columns, rotation=30 if tall else 60, ha="right", fontsize=8)
    for i, j in np.ndindex(grid.shape):
        ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=6 if tall else 7,
                color="black" if grid[i, j] > 0.6 else "white")
    at = "the last evaluation" if step is None else f"step {step:,}"
    ax.set_title(f"{benchmark}: success per task at {at} (mean over seeds)")
    fig.colorbar(image, ax=ax, shrink=0.8 if not tall else 0.4, label="success rate")
    return fig


def plot_beside_paper(rows: list[dict], title: str = "") -> plt.Figure:
    """Grouped bars of a :func:`tables.beside_paper` table: the paper's mean ± standard error and ours, per cell.

    A cell without our number shows only the paper's bar, and why there is none (the row's ``ours_missing``: not
    run, not reached, not evaluated at the checkpoint; "no number" for a row that does not say)."""
    cells = [f"{r['method']}\n{r['benchmark']} {r['checkpoint']}" for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(rows) + 1), 3.8), constrained_layout=True)
    ax.bar(x - 0.2, [r["paper_mean"] for r in rows], 0.4, yerr=[r["paper_stderr"] for r in rows], capsize=3,
           label="paper (4 seeds)", color="0.65")
    ours = np.array([r["ours_mean"] for r in rows])
    ax.bar(x + 0.2, np.nan_to_num(ours), 0.4, yerr=np.nan_to_num([r["ours_stderr"] for r in rows]), capsize=3,
           label="ours", color="tab:blue")
    for i in np.flatnonzero(np.isnan(ours)):
        ax.text(x[i] + 0.2, 0.02, rows[i].get("ours_missing") or "no number", rotation=90, ha="center", va="bottom",
                fontsize=7, color="tab:blue")
    ax.set_xticks(x, cells, fontsize=7)
    ax.set(ylabel="success rate", ylim=(0, 1), title=title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    return fig


def plot_aggregates(rows: list[dict], title: str = "") -> plt.Figure:
    """Aggregate metrics (:func:`statistics.aggregate_metrics`) as points with their 95% bootstrap intervals."""
    metrics = list(dict.fromkeys(r["metric"] for r in rows))
    groups = list(dict.fromkeys(f"{r['method']} ({r['benchmark']})" for r in rows))
    shown = [f"{styles.name(g.rsplit(' (', 1)[0])} ({g.rsplit(' (', 1)[1]}" for g in groups]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics), 0.45 * len(groups) + 1.5),
                             squeeze=False, sharey=True, constrained_layout=True)
    for ax, metric in zip(axes[0], metrics):
        for i, group in enumerate(groups):
            for r in rows:
                if r["metric"] == metric and f"{r['method']} ({r['benchmark']})" == group:
                    interval = np.isfinite(r["low"]) and np.isfinite(r["high"])  # none for one run
                    ax.errorbar(r["value"], i, xerr=[[r["value"] - r["low"]], [r["high"] - r["value"]]]
                                if interval else None, fmt="o", capsize=4,
                                color=styles.colour(r["method"]) or f"C{i}")
        ax.set(title=metric, xlabel="success rate", xlim=(-0.02, 1.02))
        ax.set_yticks(range(len(groups)), shown)
        ax.grid(axis="x", alpha=0.3)
    fig.suptitle(title or "Aggregate success with 95% stratified-bootstrap intervals (rliable)")
    return fig


def _reference_band(ax: plt.Axes, steps: np.ndarray, values: np.ndarray, label: str, colour: str,
                    ls="-") -> None:
    """A reference's seed mean as a thin line, its standard error as a light band (NaNs, e.g. before the warm-up
    ends, are gaps)."""
    finite = np.isfinite(values).all(0)
    if not finite.any():
        return
    mean, stderr = statistics.mean_and_stderr(np.where(np.isfinite(values), values, 0.0))
    mean, stderr = np.where(finite, mean, np.nan), np.where(finite, stderr, np.nan)
    ax.plot(steps, mean, color=colour, lw=1.3, ls=ls, label=label, zorder=2)
    if len(values) > 1:
        ax.fill_between(steps, mean - stderr, mean + stderr, color=colour, alpha=0.25, lw=0, zorder=2)


def reference_label(ref: reference_runs.Reference) -> str:
    """A reference's legend entry: '<study>: <method name>, <n> seed(s), <steps> steps', the method named as in
    :mod:`styles` (``Reference.label`` with the figure's name of the method)."""
    return ref.label.replace(f"{ref.study}: {ref.curves.label},", f"{ref.study}: {styles.curves_name(ref.curves)},",
                             1)


def _reference_looks(references) -> list[tuple[str, object]]:
    """(colour, line style) of each reference: its method's colour muted (a grey or pastel where it has none), and
    a line style per study, in the order the studies first appear."""
    studies = list(dict.fromkeys(ref.study for ref in references))
    fallback = iter(REFERENCE_COLOURS * 4)
    looks = []
    for ref in references:
        colour = styles.muted(styles.curves_colour(ref.curves)) or next(fallback)
        looks.append((colour, REFERENCE_STYLES[studies.index(ref.study) % len(REFERENCE_STYLES)]))
    return looks


def plot_over_reference(runs: Mapping[str, str | Path], references: list[reference_runs.Reference] = (),
                        column: str = "eval_success", ax: plt.Axes | None = None, window: int = 1,
                        lines: Mapping[str, Line] | None = None, title: str | None = None,
                        ylabel: str | None = None, colours: Mapping[str, str] | None = None,
                        line_colours: Mapping[str, str] | None = None, mark_end: bool = True,
                        legend: bool = True) -> plt.Axes:
    """Short runs drawn over committed longer ones: each reference (:func:`reference_runs.committed_references`) as its
    mean over seeds with a standard-error band in its method's colour, muted (a line style per study), each run as a
    bold line with markers in its label's colour (:mod:`styles`, or ``colours[label]``), a dotted vertical line where
    the runs end (``mark_end``), and ``lines`` ({label: value or (steps, values)}) as expected values in black (or in
    ``line_colours[label]``). Values are smoothed by a trailing mean over ``window`` evaluations (1: none); success
    columns get the axis 0..1. The legend sits beside the axis, off the curves."""
    if ax is None:
        _, ax = plt.subplots(figsize=(9.5, 4), constrained_layout=True)
    for ref, (colour, ls) in zip(references, _reference_looks(references)):
        steps, values = ref.column(column)
        _reference_band(ax, steps, statistics.smooth(values, window) if window > 1 else values, reference_label(ref),
                        colour, ls)
    _expected_lines(ax, lines or {}, line_colours)
    end = 0
    for label, run_dir in runs.items():
        m = load_metrics(run_dir)
        if column not in m:
            continue
        values = statistics.smooth(m[column], window) if window > 1 else m[column]
        colour = (colours or {}).get(label) or styles.colour(label)
        ax.plot(m["env_steps"], values, marker="o", ms=4, lw=2.2, label=label, zorder=4, color=colour)
        end = max(end, int(m["env_steps"][-1]))
    if end and references and mark_end:
        ax.axvline(end, color="black", ls=":", lw=0.8, zorder=1)
        ax.annotate("short runs end", (end, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -10),
                    textcoords="offset points", fontsize=7)
    if column.startswith("eval_success") or column.startswith("train_success"):
        ax.set_ylim(-0.03, 1.03)
    smoothed = f" (trailing mean over {window} evaluations)" if window > 1 else ""
    ax.set(xlabel="steps per task", ylabel=(ylabel or column.replace("_", " ")) + smoothed, title=title or column)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    return ax


def run_end(runs: Mapping[str, str | Path]) -> int:
    """The last evaluated step of the longest of ``runs``."""
    return max(int(load_metrics(d)["env_steps"][-1]) for d in runs.values())


def plot_short_over_long(runs: Mapping[str, str | Path], references: list[reference_runs.Reference] = (),
                         column: str = "eval_success", title: str | None = None, ylabel: str | None = None,
                         window: int = 1, colours: Mapping[str, str] | None = None,
                         lines: Mapping[str, Line] | None = None) -> plt.Figure:
    """Short runs on an axis of their own, beside committed longer references: the left panel spans the runs'
    steps (the references drawn over the same steps, so that both are read at equal steps), the right one the
    references' whole horizon with the runs' span shaded. Without references, the runs alone in one panel."""
    if not references:
        fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
        plot_over_reference(runs, (), column, ax=ax, window=window, title=title, ylabel=ylabel, colours=colours,
                            lines=lines)
        return fig
    end = run_end(runs)
    fig, (short, long) = plt.subplots(1, 2, figsize=(15, 4.2), constrained_layout=True,
                                      gridspec_kw={"width_ratios": (1, 1.25)})
    plot_over_reference(runs, references, column, ax=short, window=window, ylabel=ylabel, colours=colours,
                        lines=lines, title=f"{title or column}: the runs' {end:,} steps", mark_end=False,
                        legend=False)
    short.set_xlim(0, end * 1.04)
    plot_over_reference({}, references, column, ax=long, window=window, ylabel=ylabel, lines=lines,
                        title="the committed references over their whole horizon", mark_end=False, legend=False)
    long.axvspan(0, end, color="0.85", zorder=0, label=f"the runs' span (0 to {end:,})")
    handles, labels = short.get_legend_handles_labels()
    more, more_labels = long.get_legend_handles_labels()
    for handle, label in zip(more, more_labels):
        if label not in labels:
            handles.append(handle)
            labels.append(label)
    long.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    return fig


def plot_columns(run_dir: str | Path, columns: Mapping[str, str], ncols: int = 3,
                 references: list[reference_runs.Reference] = (),
                 lines: Mapping[str, Mapping[str, Line]] | None = None, colour: str | None = None) -> plt.Figure:
    """One panel per metrics.csv column of a run, titled by ``columns`` ({column: title}), drawn over the same
    column of committed ``references`` (where they log it) and with the expected values of ``lines`` ({column:
    {label: value or (steps, values)}}). The run and the references are named once, in a legend above the panels;
    each panel's expected values in a small legend of its own."""
    m = load_metrics(run_dir)
    lines = lines or {}
    rows = int(np.ceil(len(columns) / ncols))
    fig, axes = plt.subplots(rows, ncols, figsize=(4.2 * ncols, 3.0 * rows + 0.6), squeeze=False,
                             constrained_layout=True)
    looks = _reference_looks(references)
    shared: dict[str, object] = {}
    for ax, (column, title) in zip(axes.ravel(), columns.items()):
        for ref, (ref_colour, ls) in zip(references, looks):
            _reference_band(ax, *ref.column(column), reference_label(ref), ref_colour, ls)
        _expected_lines(ax, lines.get(column, {}))
        ax.plot(m["env_steps"], m[column], marker="o", ms=3, color=colour or "C0", label="this run", zorder=4)
        ax.set(title=title, xlabel="steps per task")
        ax.grid(alpha=0.3)
        _steps_in_thousands(ax, np.r_[m["env_steps"], *[ref.curves.steps for ref in references]])
        handles, labels = ax.get_legend_handles_labels()
        expected = [(h, lab) for h, lab in zip(handles, labels) if lab in lines.get(column, {})]
        for h, lab in zip(handles, labels):
            if lab not in lines.get(column, {}):
                shared.setdefault(lab, h)
        if expected:  # under the panel, off its curves
            ax.legend(*zip(*expected), fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncols=2,
                      frameon=False)
    for ax in axes.ravel()[len(columns):]:
        ax.axis("off")
    if references:
        fig.legend(list(shared.values()), list(shared), loc="outside upper center", ncols=min(3, len(shared)),
                   fontsize=7)
    return fig


def success_table(runs: Mapping[str, str | Path]) -> str:
    """A text table: per run, final and best mean eval success, and the final success of every task."""
    loaded = {label: load_metrics(d) for label, d in runs.items()}
    tasks = [k.removeprefix("eval_success/") for k in next(iter(loaded.values())) if k.startswith("eval_success/")]
    short = [t.removesuffix("-v3")[:12] for t in tasks]
    width = max(len(label) for label in loaded) + 2
    lines = [f"{'':<{width}}{'final':>7}{'best':>7}  " + " ".join(f"{s:>12}" for s in short)]
    for label, m in loaded.items():
        per_task = " ".join(f"{m['eval_success/' + t][-1]:>12.2f}" for t in tasks)
        lines.append(f"{label:<{width}}{m['eval_success'][-1]:>7.2f}{np.nanmax(m['eval_success']):>7.2f}  {per_task}")
    return "\n".join(lines)
