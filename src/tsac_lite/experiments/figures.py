"""The README's figures, drawn from the committed studies in ``data/results`` (``make figures``).

    python -m tsac_lite.experiments.figures                # all of them into docs/figures/
    python -m tsac_lite.experiments.figures --no-frame     # the plots only (the frame renders a rollout, ~1 min)

Each figure shows what the studies hold now; a group with fewer seeds than its study plans is labelled partial, and a
method with no run yet is named as not yet run. ``tests/test_figures.py`` redraws the plots and compares them with the
committed files.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from tsac_lite.experiments import plotting, statistics, study_curves, styles, tables
from tsac_lite.experiments.catalogue import STUDIES

RESULTS = Path("data/results")
OUT = Path("docs/figures")
TABLE1_STUDY = "table1-mt10-cpu"
FIG6_STUDY = "fig6-mt10-cpu"
GAP_STUDY = "mtsac-gap-mt10"
HORIZON = 150_000
WINDOW = 5
"""Evaluations in the trailing mean that smooths each curve (as the Table I cells' 'last five')."""
PLOTS = ("table1_curves.png", "fig6_curves.png", "task_success.png", "mtsac_gap.png", "correction.png")
FRAME = "tsac_policy.png"
_SAVE = {"dpi": 110, "metadata": {"Software": None}}
PAPER_RUNS = {"TSAC": ("tsac-care", True), "CARE": ("care", True), "MT-SAC": ("mtsac", False),
              "Soft-Mod": ("softmod", True), "PCGrad": ("pcgrad", True)}
"""Each of the paper's Table I methods as the (algo, one_hot_input) of the runs that stand for it here: its TSAC
builds on CARE, its MT-SAC is mtrl's, without the task id."""


def _planned(study: str) -> int:
    return len(STUDIES[study].seeds)


def _band(ax: plt.Axes, c: study_curves.Curves, label: str, planned: int, **style) -> str:
    """The seed mean of ``c``'s smoothed success with its standard-error band, in the method's colour
    (:mod:`tsac_lite.experiments.styles`) unless ``style`` gives one; returns the line's colour."""
    y = statistics.smooth(c.success, WINDOW)
    mean, stderr = statistics.mean_and_stderr(y)
    seeds = len(c.seeds)
    partial = f", partial: {seeds} of {planned} seeds" if seeds < planned else f", {seeds} seeds"
    style.setdefault("color", styles.colour(label))
    (line,) = ax.plot(c.steps, mean, lw=1.6, label=f"{styles.name(label)}{partial}", **style)
    if seeds > 1:
        ax.fill_between(c.steps, mean - stderr, mean + stderr, color=line.get_color(), alpha=0.18, lw=0)
    return line.get_color()


def _axes(ax: plt.Axes, title: str, horizon: int = HORIZON) -> None:
    ax.set(title=title, xlabel="steps per task", ylabel=f"success (trailing mean of {WINDOW} evaluations)",
           xlim=(0, horizon * 1.04), ylim=(-0.02, 1.0))
    ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x / 1000:.0f}k"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")


def table1_curves(root: Path = RESULTS) -> plt.Figure:
    """Table I at CPU scale: every method's curve to 150k, the paper's 150k cell (mean ± s.e.) marked beside it."""
    curves = study_curves.load_curves(root / TABLE1_STUDY, furthest=True)
    paper = tables.table1_paper_cells("MT10")
    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    ran = set()
    for c in curves.values():
        _band(ax, c, c.label, _planned(TABLE1_STUDY))
        ran.add(c.paper_method)
    for k, (method, cell) in enumerate(paper.items()):
        x = HORIZON * (1.005 + 0.006 * k)
        note = "" if method in ran else " (not yet run here)"
        colour = styles.method_style(*PAPER_RUNS[method]).colour
        ax.errorbar(x, float(cell["mean"]), yerr=float(cell["stderr"]), fmt="D", ms=4, capsize=2, color=colour,
                    label=f"{styles.PAPER}: {method} at 150k{note}")
    _axes(ax, "Table I on MT10 at CPU scale (3 x 256, 64 per task); bands: s.e. over seeds")
    return fig


def fig6_curves(root: Path = RESULTS) -> plt.Figure:
    """Fig. 6 at CPU scale: TSAC (on CARE) with each editing function; sp_dominated is the Table I study's TSAC."""
    groups = study_curves.fig6_groups(root / TABLE1_STUDY, root / FIG6_STUDY, furthest=True)
    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    for name in study_curves.FIG6_EDITINGS:
        if name in groups:
            _band(ax, groups[name], name, _planned(FIG6_STUDY))
        else:
            ax.plot([], [], ls="none", label=f"{name}: not yet run")
    _axes(ax, "Fig. 6 on MT10 at CPU scale: TSAC on CARE by editing function")
    return fig


def mtsac_gap(root: Path = RESULTS) -> plt.Figure:
    """The MT-SAC gap study: MT-SAC without the task id with one change each, beside the Table I study's MT-SAC to
    the same horizon, the window the reading uses (:func:`tables.gap_reading`) shaded."""
    study = STUDIES[GAP_STUDY]
    base = study_curves.load_curves(root / TABLE1_STUDY, furthest=True)["mtsac", "MT10"]
    keep = base.steps <= study.steps
    base = dataclasses.replace(base, method="Table I's MT-SAC (baseline)", steps=base.steps[keep],
                               success=base.success[:, keep], per_task=base.per_task[:, keep])
    variants = study_curves.load_curves(root / GAP_STUDY, furthest=True) if (root / GAP_STUDY).exists() else {}
    fig, ax = plt.subplots(figsize=(7.5, 4.2), constrained_layout=True)
    ax.axvspan(*tables.GAP_WINDOW, color="0.92", lw=0, label="the window the reading uses")
    _band(ax, base, base.method, _planned(TABLE1_STUDY), color="black")
    for name in study.methods:
        if (name, "MT10") in variants:
            _band(ax, variants[name, "MT10"], name, len(study.seeds))
        else:
            ax.plot([], [], ls="none", label=f"{name}: not yet run")
    _axes(ax, "MT-SAC without the task id, one change each from Table I's setting", study.steps)
    return fig


def task_success(root: Path = RESULTS) -> plt.Figure:
    """Per-task success at 150k, methods by tasks: the protocol's (mean of the last five evaluations) and, where the
    final policies are scored, the robust score (:mod:`tsac_lite.run.evaluation`), each the mean over seeds."""
    folder = root / TABLE1_STUDY
    grids = {"protocol: mean of the last 5 evaluations to 150k":
             {c.label: (statistics.task_success(c, HORIZON, WINDOW).mean(0), c.tasks, len(c.seeds))
              for c in study_curves.load_curves(folder, reached=HORIZON).values()}}
    robust = study_curves.load_robust_curves(folder) if any(folder.glob("*/*/seed*/robust_score.json")) else {}
    if robust:
        grids["robust: 10 perturbed episodes per task (noise 1e-4)"] = {
            c.label: (c.per_task[:, 0].mean(0), c.tasks, len(c.seeds)) for c in robust.values()}
    fig, axes = plt.subplots(1, len(grids), figsize=(6.2 * len(grids), 3.4), squeeze=False, constrained_layout=True)
    for ax, (title, grid) in zip(axes[0], grids.items()):
        labels = list(grid)
        tasks = next(iter(grid.values()))[1]
        values = np.array([grid[m][0] for m in labels])
        image = ax.imshow(values, vmin=0, vmax=1, cmap="viridis", aspect="auto")
        ax.set_yticks(range(len(labels)), [f"{styles.name(m)} ({grid[m][2]} seeds)" for m in labels], fontsize=8)
        ax.set_xticks(range(len(tasks)), [t.removesuffix("-v3") for t in tasks], rotation=50, ha="right",
                      fontsize=8)
        for i, j in np.ndindex(values.shape):
            ax.text(j, i, f"{values[i, j]:.2f}", ha="center", va="center", fontsize=7,
                    color="black" if values[i, j] > 0.6 else "white")
        ax.set_title(title, fontsize=9)
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.8, label="success, mean over seeds")
    fig.suptitle("MT10 at 150k steps per task: success per task", fontsize=10)
    return fig


def correction(root: Path = RESULTS) -> plt.Figure:
    """What TSAC's correction adds: the Table I study's TSAC on CARE, its composed policy against its SP alone on the
    same evaluation episodes, to 150k (:func:`tables.correction_reading`, :func:`plotting.plot_correction`)."""
    reading = tables.correction_reading(root / TABLE1_STUDY, "tsac", step=HORIZON, last=WINDOW)
    return plotting.plot_correction(reading, window=WINDOW, title="TSAC on CARE, MT10 at CPU scale: the composed "
                                    "policy against its SP alone, same episodes")


def tsac_frame(root: Path = RESULTS, seed: int = 1, size: int = 200) -> np.ndarray:
    """The last frame of one episode of the Table I study's trained TSAC policy (seed ``seed``) on each task, as
    its run was evaluated, tiled and labelled with the task and whether the episode succeeded."""
    from tsac_lite.experiments.video import policy_frames
    from tsac_lite.run.policy import load_policy

    policy = load_policy(root / TABLE1_STUDY / "MT10" / "tsac" / f"seed{seed}")
    names = [t.removesuffix("-v3") for t in policy.task_names]
    frames, _ = policy_frames(policy.agent, policy.config, names, size=size, columns=5)
    return frames[-1]


def draw(out: Path = OUT, root: Path = RESULTS, frame: bool = True) -> list[Path]:
    """Draw every figure into ``out``; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in zip(PLOTS, (table1_curves, fig6_curves, task_success, mtsac_gap, correction), strict=True):
        fig = make(root)
        fig.savefig(out / name, **_SAVE)
        plt.close(fig)
        written.append(out / name)
    if frame:
        plt.imsave(out / FRAME, tsac_frame(root), metadata={"Software": None})
        written.append(out / FRAME)
    return written


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--results", type=Path, default=RESULTS)
    p.add_argument("--no-frame", action="store_true", help="leave out the policy frame (it renders a rollout)")
    args = p.parse_args(argv)
    for path in draw(args.out, args.results, frame=not args.no_frame):
        print(f"{path} ({path.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    main()
