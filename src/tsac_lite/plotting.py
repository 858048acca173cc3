"""Figures from run directories: one run's training curves, and several runs' success side by side."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from tsac_lite.checkpoint import load_metrics

_PANELS = (
    ("Evaluation success", ["eval_success"], "success rate"),
    ("Returns", ["eval_return", "train_return"], "episode return"),
    ("Critic loss", ["critic_loss"], "loss"),
    ("Actor loss", ["actor_loss"], "loss"),
    ("Policy entropy", ["entropy"], "-log pi"),
    ("Speed", ["steps_per_second"], "steps/s (per task)"),
)


def _prefixed(metrics: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {k[len(prefix):]: v for k, v in metrics.items() if k.startswith(prefix)}


def plot_run(run_dir: str | Path, save: str | Path | None = None, title: str | None = None) -> plt.Figure:
    """A grid of a run's curves: mean and per-task success, returns, losses, entropy, temperatures, speed.

    Panels whose columns the run does not have are left out, so the same call serves every algorithm.
    """
    m = load_metrics(run_dir)
    x = m["env_steps"]
    panels = [p for p in _PANELS if any(c in m for c in p[1])]
    temperature_sets = sorted({k.split("/")[0] for k in m if "/" in k and not k.startswith("eval_success/")})
    n = len(panels) + len(temperature_sets) + 1
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False, constrained_layout=True)
    axes = axes.ravel()
    i = 0
    for title_, columns, ylabel in panels:
        ax = axes[i]
        for c in columns:
            if c in m:
                ax.plot(x, m[c], marker="o", ms=3, label=c)
        if title_ == "Evaluation success":
            ax.set_ylim(-0.03, 1.03)
        if len(columns) > 1:
            ax.legend(fontsize=7)
        ax.set(title=title_, ylabel=ylabel)
        i += 1
    per_task = _prefixed(m, "eval_success/")
    ax = axes[i]
    _per_task_heatmap(ax, x, per_task)
    i += 1
    for name in temperature_sets:
        ax = axes[i]
        for task, values in _prefixed(m, name + "/").items():
            ax.plot(x, values, lw=1, label=task)
        ax.set(title=f"Temperatures ({name}) per task", yscale="log", ylabel=name)
        if len(per_task) <= 10:
            ax.legend(fontsize=6, ncol=2)
        i += 1
    for ax in axes[i:]:
        ax.axis("off")
    for ax in axes[:i]:
        ax.set_xlabel("steps per task")
        ax.grid(alpha=0.3)
    fig.suptitle(title or str(run_dir))
    if save is not None:
        fig.savefig(save, dpi=110)
    return fig


def _per_task_heatmap(ax: plt.Axes, x: np.ndarray, per_task: dict[str, np.ndarray]) -> None:
    names = list(per_task)
    grid = np.array([per_task[t] for t in names])
    ax.imshow(grid, aspect="auto", vmin=0, vmax=1, cmap="viridis", interpolation="nearest",
              extent=(-0.5, len(x) - 0.5, len(names) - 0.5, -0.5))
    ax.set_yticks(range(len(names)), [t.removesuffix("-v3") for t in names], fontsize=6 if len(names) <= 10 else 3)
    ticks = np.linspace(0, len(x) - 1, min(len(x), 5)).round().astype(int)
    ax.set_xticks(ticks, [f"{int(x[t]):,}" for t in ticks])
    ax.set_title("Success per task (evaluations)")
    ax.grid(False)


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
        y = np.array([c[column][:length] for c in curves])
        mean = y.mean(0)
        (line,) = ax.plot(x, mean, marker="o", ms=3, label=f"{label} (n={len(dirs)})" if len(dirs) > 1 else label)
        if len(dirs) > 1:
            se = y.std(0, ddof=1) / np.sqrt(len(dirs))
            ax.fill_between(x, mean - se, mean + se, color=line.get_color(), alpha=0.2)
    ax.set(xlabel="steps per task", ylabel=column.replace("_", " "), ylim=(-0.03, 1.03))
    ax.grid(alpha=0.3)
    ax.legend()
    return ax


def plot_columns(run_dir: str | Path, columns: Mapping[str, str], ncols: int = 3) -> plt.Figure:
    """One panel per metrics.csv column of a run, titled by ``columns`` ({column: title})."""
    m = load_metrics(run_dir)
    rows = int(np.ceil(len(columns) / ncols))
    fig, axes = plt.subplots(rows, ncols, figsize=(4.2 * ncols, 3.0 * rows), squeeze=False, constrained_layout=True)
    for ax, (column, title) in zip(axes.ravel(), columns.items()):
        ax.plot(m["env_steps"], m[column], marker="o", ms=3)
        ax.set(title=title, xlabel="steps per task")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(columns):]:
        ax.axis("off")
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
