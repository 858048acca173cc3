"""A study folder's metrics read into curves: each method on each benchmark over its seeds (:class:`Curves`), on the
evaluation steps every seed has, and the labels that name each group of runs.

A study folder (or its export in ``data/results/``) holds ``<benchmark>/<method>/seed<k>/metrics.csv`` beside each
run's ``config.json``; :func:`load_curves` reads the groups of seeds, :func:`run_curves` each run on its own and
:func:`load_robust_curves` the robust scores of the final policies, and :func:`fig6_groups` Fig. 6's editing
functions from the Table I and Fig. 6 studies.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from tsac_lite.algos import registry
from tsac_lite.experiments.layout import run_path, study_runs
from tsac_lite.run.files import load_json
from tsac_lite.run.metrics import METRICS_FILE, load_metrics
from tsac_lite.run.rundir import CONFIG_FILE, ROBUST_SCORE_FILE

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


@dataclass
class Curves:
    """One method on one benchmark over seeds, on the evaluation steps every seed has (:func:`shared_steps`)."""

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
        """The group's name in tables and figures: :func:`label_of` its method, algorithm and input."""
        return label_of(self.method, self.algo, self.one_hot_input)

    @property
    def paper_method(self) -> str | None:
        """The paper's method these runs stand for in its tables, or None: :func:`paper_method_of`."""
        return paper_method_of(self.method, self.algo, self.one_hot_input)


def label_of(method: str, algo: str | None, one_hot_input: bool = True) -> str:
    """A study method's label: a paper method's runs are named by the algorithm they trained ('tsac' runs are not the
    paper's TSAC, and MT-SAC with and without the task id are told apart), and so are 'mtsac-one-hot' runs
    (:data:`NAMED_BY_ALGORITHM`); any other method (a study's variant) by its own name. ``algo`` is None for runs
    without a config.json."""
    if method in NAMED_BY_ALGORITHM and algo in registry.ALGORITHMS:
        if algo in MTSAC_LABELS:
            return MTSAC_LABELS[algo][one_hot_input]
        return registry.ALGORITHMS[algo].label
    return PAPER_LABELS.get(method, method)


def paper_method_of(method: str, algo: str | None, one_hot_input: bool = True) -> str | None:
    """The paper's method a study method's runs stand for in its tables, or None: the paper's MT-SAC is mtrl's,
    without the task id, so one-hot MT-SAC runs fill no paper cell; TSAC on the plain trunk is not the paper's TSAC.
    Runs without a config.json (``algo`` None) are taken for the paper method their study names."""
    if algo not in registry.ALGORITHMS:  # no config.json: the study's method name is all there is
        return PAPER_LABELS.get(method)
    label = label_of(method, algo, one_hot_input)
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


FIG6_EDITINGS = ("sp_dominated", "acp_dominated", "equal", "softclip")
"""The editing functions of the paper's Fig. 6 (Eq. 10), its own choice first."""


def fig6_sources(table1: str | Path, fig6: str | Path) -> dict[str, tuple[Path, str]]:
    """Where each editing function of Fig. 6 at CPU scale is read, as (study folder, method), in
    :data:`FIG6_EDITINGS`' order: ``sp_dominated`` is the Table I study's TSAC (TSAC on CARE with the paper's editing
    function, in the folder ``table1``), the others the runs of the Fig. 6 study (folder ``fig6``: the same settings,
    another editing function each, its method named by the function)."""
    return {name: (Path(table1), "tsac") if name == "sp_dominated" else (Path(fig6), name) for name in FIG6_EDITINGS}


def fig6_groups(table1: str | Path, fig6: str | Path, benchmark: str = "MT10", reached: int | None = None,
                furthest: bool = False) -> dict[str, Curves]:
    """Fig. 6 at CPU scale on ``benchmark``, by editing function, each read where :func:`fig6_sources` says. A
    function without runs, or a folder that does not exist, is left out; ``reached`` and ``furthest`` are
    :func:`load_curves`'."""
    groups, loaded = {}, {}
    for name, (folder, method) in fig6_sources(table1, fig6).items():
        if folder.exists():
            if folder not in loaded:
                loaded[folder] = load_curves(folder, reached=reached, furthest=furthest)
            curves = loaded[folder].get((method, benchmark))
            if curves is not None:
                groups[name] = replace(curves, method=name)
    return groups


def load_robust_curves(folder: str | Path, score: str = "perturbed") -> dict[tuple[str, str], Curves]:
    """The robust scores of a study's final policies (each run's ``robust_score.json``, written by
    ``evaluate --robust --save``; :mod:`tsac_lite.run.evaluation`), keyed as :func:`load_curves`: each group one
    evaluation at its policies' step holding ``score`` ('perturbed', 'protocol' or 'goals') per task, so that
    :mod:`tsac_lite.experiments.tables`' ``table1_cells`` and ``table1_outcome`` read them as they read evaluations
    (with ``last=1``)."""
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


def shared_steps(step_lists) -> np.ndarray:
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


def rows_at(steps: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Indices of the rows of a run evaluated at ``steps`` that hold the evaluations at ``wanted`` (all of which it
    has)."""
    return np.searchsorted(np.asarray(steps).astype(int), wanted)


def _curves(folder: Path, key: tuple[str, str], runs: list[tuple[int, dict[str, np.ndarray]]]) -> Curves:
    """One group's :class:`Curves`, its seeds cut to the evaluations they all have (:func:`shared_steps`)."""
    steps = shared_steps(m["env_steps"] for _, m in runs)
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
    rows = [rows_at(m["env_steps"], steps) for _, m in runs]
    tasks = [k.removeprefix("eval_success/") for k in runs[0][1] if k.startswith("eval_success/")]
    per_task = np.array([[m[f"eval_success/{t}"][r] for t in tasks] for (_, m), r in zip(runs, rows)]
                        ).transpose(0, 2, 1)
    success = np.array([m["eval_success"][r] for (_, m), r in zip(runs, rows)])
    saved = configs.get(runs[0][0], {})
    return Curves(key[0], key[1], [s for s, _ in runs], steps, success, tasks, per_task, saved.get("algo"),
                  saved.get("one_hot_input", True))

