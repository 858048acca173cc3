"""What the notebooks share: one run configuration from a notebook's parameters, the settings in which it differs
from the paper's, and the reference values their figures are read against (the entropy of a policy at its maximum).

Nothing here trains or changes a number of the training; it builds configs and states facts the notebooks print.
"""

from __future__ import annotations

import numpy as np

from tsac_lite.run import config as config_lib
from tsac_lite.run.config import SACConfig, TrainConfig, TSACConfig, checkpoint_interval

RUN_PARAMETERS = ("steps", "seed", "device", "warmup_steps", "max_episode_steps", "goals", "eval_every",
                  "eval_episodes", "batch_size_per_task", "utd_ratio", "hidden_sizes")
"""The notebooks' parameters that configure a run: ``TrainConfig`` fields of the same name, and ``hidden_sizes``
(``sac.hidden_sizes``)."""


def settings_from(namespace: dict) -> dict:
    """The :data:`RUN_PARAMETERS` a notebook defines (``settings_from(globals())``), for :func:`run_config`."""
    return {name: namespace[name] for name in RUN_PARAMETERS if name in namespace}


def run_config(algo: str, benchmark: str, *, hidden_sizes=None, tsac: dict | None = None,
               **fields) -> TrainConfig:
    """A validated ``TrainConfig`` from a notebook's parameters: ``fields`` are TrainConfig fields (steps, seed,
    eval_every, ...), ``hidden_sizes`` the networks' widths, ``tsac`` TSACConfig fields; checkpoints are written every
    :func:`config.checkpoint_interval` steps (the largest whole number of episodes not above ``eval_every``, at
    least one episode), and a re-executed notebook resumes from the last of them. Everything not given is the
    package's default."""
    sac = SACConfig() if hidden_sizes is None else SACConfig(hidden_sizes=tuple(hidden_sizes))
    cfg = TrainConfig(algo=algo, benchmark=benchmark, sac=sac, tsac=TSACConfig(**(tsac or {})), **fields)
    if "checkpoint_every" not in fields:
        cfg.checkpoint_every = checkpoint_interval(cfg.eval_every, cfg.max_episode_steps)
    return cfg.validate()


PAPER_COUNTERPART = {"mtsac": "mtsac", "care": "care", "softmod": "softmod", "pcgrad": "pcgrad", "tsac": "tsac",
                     "tsac-care": "tsac"}
"""Each algorithm's method in the paper's tables (``catalogue.PAPER_METHODS``): TSAC on either trunk stands beside the
paper's TSAC, which is built on CARE."""


def paper_setting(cfg: TrainConfig) -> TrainConfig:
    """``cfg``'s run as the paper trained it for Table I: the paper's method for ``cfg.algo``, on the same benchmark
    and seed, with the paper's settings (``study_record.paper_settings``: mtrl's networks and batch on mtrl's
    benchmark) and Table I's 150k steps per task."""
    from tsac_lite.experiments import catalogue, study_record

    method = catalogue.PAPER_METHODS[PAPER_COUNTERPART[cfg.algo]]
    overrides = {**method, "benchmark": cfg.benchmark, "seed": cfg.seed,
                 "steps": catalogue.STUDIES["paper-short"].steps, "device": cfg.device}
    return config_lib.with_overrides(study_record.paper_settings(), overrides)


def differences_from_paper(cfg: TrainConfig) -> list[str]:
    """Every setting of ``cfg`` unlike the paper's Table I runs (:func:`paper_setting`), as 'field: paper -> ours',
    leaving out what the paper gives no value for (the cadence of evaluations and checkpoints), thread count and
    device, and sections ``cfg.algo`` does not read."""
    return config_lib.compare(paper_setting(cfg), cfg, read_by=(cfg.algo,),
                              may_differ=("checkpoint_every", "eval_every", "torch_threads", "device"))


OUR_CHOICES = ("tsac.budget", "tsac.lambda_init", "tsac.lambda_lr", "tsac.lambda_data", "tsac.entropy_in_targets",
               "tsac.acp_init_temperature")
"""TSAC's settings the paper gives no value for, so that the package chose them (each field's docstring says why)."""


def our_choices(cfg: TrainConfig) -> dict[str, object]:
    """{'tsac.budget': -0.5, ...}: the values ``cfg`` takes for :data:`OUR_CHOICES`."""
    return {name: getattr(cfg.tsac, name.split(".")[1]) for name in OUR_CHOICES}


def squashed_gaussian_maximum(act_dim: int = 4, points: int = 201) -> dict[str, float]:
    """The largest entropy a tanh-squashed Gaussian policy can have over ``act_dim`` action dimensions, and where it
    is: zero mean and, per dimension, sigma ~ 0.87. Returns ``entropy`` (-E log pi, in nats; 4 dimensions: 2.73, just
    under the uniform box's 4 log 2 = 2.77), ``sigma`` and ``mean_abs_action`` (E|tanh u| there, 0.51).

    A policy at this entropy is as random as SAC's actors get: its sampled actions are spread over the whole box,
    whatever its mean has learned. Computed by Gauss-Hermite quadrature over u ~ N(0, sigma^2):
    H = 0.5 log(2 pi e sigma^2) + E[log(1 - tanh(u)^2)] per dimension."""
    nodes, weights = np.polynomial.hermite_e.hermegauss(points)
    weights = weights / weights.sum()
    best = (-np.inf, 0.0, 0.0)
    for log_sigma in np.linspace(-1.0, 1.0, 2001):
        u = np.exp(log_sigma) * nodes
        log_det = np.log(4.0) - 2.0 * np.abs(u) - 2.0 * np.log1p(np.exp(-2.0 * np.abs(u)))  # log(1 - tanh(u)^2)
        entropy = 0.5 * np.log(2 * np.pi * np.e) + log_sigma + weights @ log_det
        if entropy > best[0]:
            best = (entropy, float(np.exp(log_sigma)), float(weights @ np.abs(np.tanh(u))))
    return {"entropy": float(act_dim * best[0]), "sigma": best[1], "mean_abs_action": best[2]}


def run_times(runs: dict) -> str:
    """One line per labelled run directory: steps trained, wall time (evaluations included) and training speed
    (the median of metrics.csv's ``steps_per_second`` over the evaluation intervals after the warm-up, evaluations
    excluded). The progress bar's ``sps`` is a moving rate that an evaluation at the end of a run drags down; these
    are the run's own figures."""
    from tsac_lite.run.metrics import load_metrics

    width = max(len(label) for label in runs)
    lines = []
    for label, run_dir in runs.items():
        m = load_metrics(run_dir)
        learning = m["steps_per_second"][np.isfinite(m.get("critic_loss", m["steps_per_second"]))]
        speed = float(np.median(learning if learning.size else m["steps_per_second"]))
        lines.append(f"{label:<{width}}  {int(m['env_steps'][-1]):>7,} steps per task in {m['wall_time'][-1]:7.1f} s "
                     f"({m['wall_time'][-1] / 60:.1f} min), {speed:.1f} steps per task per second while learning")
    return "\n".join(lines)
