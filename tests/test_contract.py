"""The Agent contract (``tsac_lite.algos.contract``): what every registered algorithm gives the loop, and a loop that
names no algorithm. Also: a run directory written by the package before its sub-packages existed still resumes, to
the same metrics.

``tests/data/format3-run`` is a TSAC-on-CARE run (reach-v3 with V1 rewards, fixed goals, reward normalisation, Xavier
initialisation, a burst of 5 updates, 16 x 16 networks) trained to step 20 by the flat-layout package (one module per
concept directly under ``tsac_lite/``, checkpoint format 3); ``metrics-at-40.csv`` is what that package wrote for the
same run trained straight to step 40. Both were written on the machine that ``tests/data/written-by.json`` records:
there the resume must repeat ``metrics-at-40.csv`` exactly, elsewhere to ``crossmachine.RTOL``
(``tests/crossmachine.py``).
"""

import ast
import csv
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TIMING_COLUMNS, tiny_config
from crossmachine import assert_matches, written_by

from tsac_lite.algos import registry
from tsac_lite.algos.contract import Agent, Batch
from tsac_lite.algos.sac import apply_gradients, step_optimizer
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import SACConfig
from tsac_lite.run.rundir import RunDir
from tsac_lite.run.training import train

FORMAT3_RUN = Path(__file__).resolve().parent / "data" / "format3-run"
LOOP = [Path(__file__).resolve().parents[1] / "src" / "tsac_lite" / "run" / name
        for name in ("training.py", "evaluation.py")]
"""The training loop and the evaluation it calls: neither names an algorithm."""


def _agent(algo: str, **overrides) -> Agent:
    cfg = tiny_config(algo=algo, benchmark="MT10", **overrides)
    return make_agent(cfg, obs_dim=49, act_dim=4, num_tasks=10)


def _batch(n: int = 20) -> Batch:
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(n, 49, generator=g)
    obs[:, 39:] = torch.nn.functional.one_hot(torch.arange(n) % 10, 10).float()
    return Batch(obs=obs, action=torch.rand(n, 4, generator=g) * 2 - 1, reward=torch.rand(n, generator=g),
                 sparse_reward=(torch.rand(n, generator=g) > 0.5).float(), next_obs=obs.clone(),
                 terminal=torch.zeros(n), task=torch.arange(n) % 10)


@pytest.mark.parametrize("algo", sorted(registry.ALGORITHMS))
def test_every_algorithm_keeps_the_contract(algo):
    agent = _agent(algo)
    assert isinstance(agent, Agent)
    assert isinstance(agent.critic, torch.nn.Module) and isinstance(agent.critic_target, torch.nn.Module)
    metrics = agent.update(_batch())
    assert tuple(metrics) == agent.metric_names  # the names, in order, are what an update returns
    assert set(agent.watched) <= set(agent.metric_names) and agent.watched
    assert all(torch.is_tensor(v) and v.dim() == 0 for v in metrics.values())
    state = agent.state_dict()
    assert all(any(k.startswith(f"{m}.") for k in state) or m == "encoder" for m in agent.acting_modules)
    act = agent.act(_batch(3).obs.numpy(), deterministic=True)
    assert act.shape == (3, 4)
    for name, policy in agent.evaluation_policies().items():
        assert policy(_batch(3).obs.numpy()).shape == (3, 4), name


def test_tsac_metrics_name_the_multiplier_lambda_and_watch_its_losses():
    agent = _agent("tsac")
    assert "lambda" in agent.metric_names and "lambda_" not in agent.metric_names
    assert {"sp_loss", "acp_loss", "q_sparse"} <= set(agent.watched)
    assert "lagrange_gradient" not in agent.watched  # NaN before the first rollout step, by design


def test_a_watched_name_that_is_no_metric_is_refused_when_the_class_is_made():
    with pytest.raises(TypeError, match=r"watched names \['loss'\]"):
        type("Broken", (Agent,), {"watched": ("loss",)})


def test_only_tsac_evaluates_a_further_policy_and_only_when_asked():
    assert list(_agent("tsac-care").evaluation_policies()) == ["sp"]
    assert _agent("tsac", tsac=tiny_config().tsac.__class__(eval_sp_alone=False)).evaluation_policies() == {}
    for algo in ("mtsac", "care", "softmod", "pcgrad"):
        assert _agent(algo).evaluation_policies() == {}


@pytest.mark.parametrize("algo", ["mtsac", "tsac"])
def test_gradient_clipping_reaches_the_networks_and_never_the_temperatures(algo):
    agent = _agent(algo, sac=SACConfig(hidden_sizes=(16,), grad_clip=1.5))
    clips = {name: agent.grad_clip_of(name) for name in agent.optimizers}
    temperatures = {name for name in clips if name.startswith("alpha")}
    assert temperatures and all(clips[n] is None for n in temperatures)
    assert all(clips[n] == 1.5 for n in clips if n not in temperatures)


def _sgd_step(grads: list[list[float]], grad_clip: float | None) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Two parameters at 0 stepped once by SGD with lr 1 on ``grads``: (how far each moved, the .grad it stepped on)."""
    params = [torch.nn.Parameter(torch.zeros(len(g))) for g in grads]
    step_optimizer(torch.optim.SGD(params, lr=1.0), params, [torch.tensor(g) for g in grads], grad_clip)
    return [-p.detach() for p in params], [p.grad for p in params]


def test_a_clipped_step_moves_by_the_gradient_rescaled_to_the_clip_norm():
    # Global norm over both tensors: |(3, 0, 4)| = 5 (no single tensor exceeds 4), so with clip 1 the step is
    # (0.6, 0, 0.8): same direction, norm 1. A per-tensor clip would give (1, 0, 1) instead.
    moved, seen = _sgd_step([[3.0, 0.0], [4.0]], grad_clip=1.0)
    for got in (moved, seen):
        torch.testing.assert_close(torch.cat(got), torch.tensor([0.6, 0.0, 0.8]), atol=1e-6, rtol=0)
    assert torch.cat(moved).norm().item() == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("grad_clip", [1.0, None])
def test_a_gradient_within_the_clip_or_without_one_is_stepped_untouched(grad_clip):
    # |(0.3, 0, 0.4)| = 0.5 < 1: clipping must not rescale it up to the clip; and with no clip even norm 50 is kept.
    moved, _ = _sgd_step([[0.3, 0.0], [0.4]], grad_clip)
    torch.testing.assert_close(torch.cat(moved), torch.tensor([0.3, 0.0, 0.4]), atol=0, rtol=0)
    if grad_clip is None:
        moved, _ = _sgd_step([[30.0, 0.0], [40.0]], None)
        torch.testing.assert_close(torch.cat(moved), torch.tensor([30.0, 0.0, 40.0]), atol=0, rtol=0)


def test_apply_gradients_clips_the_gradient_of_its_loss():
    # loss = 3 a + 4 b: gradient (3, 4), norm 5, clipped to (0.6, 0.8) and applied by SGD with lr 1.
    a, b = torch.nn.Parameter(torch.tensor(1.0)), torch.nn.Parameter(torch.tensor(-1.0))
    apply_gradients(torch.optim.SGD([a, b], lr=1.0), 3 * a + 4 * b, [a, b], grad_clip=1.0)
    assert a.item() == pytest.approx(1.0 - 0.6, abs=1e-6) and b.item() == pytest.approx(-1.0 - 0.8, abs=1e-6)


@pytest.mark.parametrize("algo", ["mtsac", "tsac", "pcgrad"])
def test_an_update_clips_every_network_step_and_no_temperature_step(algo, monkeypatch):
    # A clip far below any real gradient norm, so every clipped step really is rescaled; the spy records which
    # parameters each clip saw and their global norm once clipped.
    clip = 1e-3
    agent = _agent(algo, sac=SACConfig(hidden_sizes=(16,), grad_clip=clip))
    real, calls = torch.nn.utils.clip_grad_norm_, []

    def spy(params, max_norm, *args, **kwargs):
        params = list(params)
        before = real(params, max_norm, *args, **kwargs)
        after = torch.cat([p.grad.reshape(-1) for p in params]).norm().item()
        calls.append(({id(p) for p in params}, max_norm, before.item(), after))
        return before

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy)
    agent.update(_batch())
    owner = {id(p): name for name, o in agent.optimizers.items() for g in o.param_groups for p in g["params"]}
    clipped = [{owner[i] for i in ids} for ids, *_ in calls]
    assert all(len(names) == 1 for names in clipped)  # each clip covers one optimiser's parameters
    clipped = [names.pop() for names in clipped]
    temperatures = {n for n in agent.optimizers if n.startswith("alpha")}
    assert temperatures and not temperatures & set(clipped)
    assert sorted(clipped) == sorted(set(agent.optimizers) - temperatures)  # every network, once
    for _, max_norm, before, after in calls:
        assert max_norm == clip and before > 10 * clip
        assert after == pytest.approx(clip, rel=1e-3)


@pytest.mark.parametrize("path", LOOP, ids=[p.name for p in LOOP])
def test_the_loop_names_no_algorithm(path):
    tree = ast.parse(path.read_text())
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert not set(registry.ALGORITHMS) & strings
    assert not {"tsac", "act_sp_alone", "sp", "TSAC", "MTSAC", "registry"} & names


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


def test_a_run_of_the_flat_layout_resumes_to_the_metrics_that_layout_wrote(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(FORMAT3_RUN, run)
    (run / "metrics-at-40.csv").unlink()
    assert RunDir(run).trained_steps() == 20
    cfg = RunDir(run).config()
    cfg.steps = 40
    train(cfg, run, resume=True, progress=False)
    got, expected = _rows(run / "metrics.csv"), _rows(FORMAT3_RUN / "metrics-at-40.csv")
    assert [r["env_steps"] for r in got] == ["20", "40"]
    assert_matches(expected, got, written_by(FORMAT3_RUN.parent).get(FORMAT3_RUN.name), "the resumed flat-layout run",
                   "The flat-layout package that wrote this folder is gone, so it cannot be regenerated: a difference "
                   "beyond the tolerance means that resuming its checkpoint now computes something else.")
    assert np.isfinite(float(got[-1]["critic_loss"]))
