"""Training on an accelerator: run by ``benchmarks/gpu_check.sh`` with TSAC_LITE_TEST_DEVICE=cuda, skipped otherwise
(TSAC_LITE_TEST_DEVICE=cpu runs them here). Exact resume is a CPU guarantee; on a device a resume must continue, with
the device's random generators restored (its kernels need not be bitwise deterministic)."""

import dataclasses
import math
import os

import pytest
import torch

from tsac_lite.algos.contract import Batch
from tsac_lite.algos.precision import PRECISIONS, supports_bf16
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.training import load_run, train

DEVICE = os.environ.get("TSAC_LITE_TEST_DEVICE")
pytestmark = [pytest.mark.device,
              pytest.mark.skipif(not DEVICE, reason="set TSAC_LITE_TEST_DEVICE (cuda, or cpu) to run the device tests")]


def _batch(per_task=8, obs_dim=49, act_dim=4, num_tasks=10) -> Batch:
    g = torch.Generator().manual_seed(0)
    task = torch.arange(num_tasks).repeat_interleave(per_task)
    obs = torch.randn(len(task), obs_dim, generator=g)
    obs[:, -num_tasks:] = torch.nn.functional.one_hot(task, num_tasks)
    return Batch(obs=obs, action=torch.rand(len(task), act_dim, generator=g) * 2 - 1,
                 reward=torch.rand(len(task), generator=g), sparse_reward=torch.zeros(len(task)),
                 next_obs=obs, terminal=torch.zeros(len(task)), task=task)


def _precisions():
    return [p for p in PRECISIONS if p == "fp32" or (DEVICE and supports_bf16(torch.device(DEVICE)))]


@pytest.mark.parametrize("algo", ["mtsac", "tsac-care"])
def test_updates_keep_every_tensor_on_the_device_and_finite(algo):
    for precision in _precisions():
        agent = make_agent(TrainConfig(algo=algo, device=DEVICE, precision=precision), 49, 4, 10)
        batch = _batch().to(DEVICE)
        for _ in range(3):
            metrics = agent.update(batch)
        assert all(math.isfinite(float(v)) for k, v in metrics.items() if k.endswith("loss") or k == "q")
        device = torch.device(DEVICE).type
        assert {t.device.type for t in agent.state_dict().values()} == {device}
        for optimizer in agent.optimizers.values():
            assert all(s.device.type == device for state in optimizer.state.values() for s in state.values()
                       if torch.is_tensor(s) and s.dim() > 0)


@pytest.mark.parametrize("algo", ["mtsac", "tsac-care"])
def test_a_short_run_trains_and_resumes_on_the_device(tmp_path, tiny, algo):
    for precision in _precisions():
        cfg = tiny(algo=algo, benchmark="MT10", device=DEVICE, precision=precision, steps=60, warmup_steps=20,
                   eval_every=30, checkpoint_every=20, batch_size_per_task=8)
        run = tmp_path / precision
        train(cfg, run, progress=False)
        train(dataclasses.replace(cfg, steps=80), run, resume=True, progress=False)
        rows = metrics_lib.MetricsLog(run / "metrics.csv").rows()
        assert [int(r["env_steps"]) for r in rows] == [30, 60, 80]
        assert math.isfinite(float(rows[-1]["critic_loss"]))
        assert next(load_run(run).agent.parameters()).device.type == torch.device(DEVICE).type
        saved = ckpt_lib.find_checkpoint(run)[0]["device_rng"]  # the device's noise generators go on from here
        assert (saved is None) == (torch.device(DEVICE).type == "cpu")
