import dataclasses

import pytest
import torch

from tsac_lite import envs
from tsac_lite.agents import make_agent
from tsac_lite.care import CAREEncoder, task_metadata
from tsac_lite.config import SACConfig, TrainConfig
from tsac_lite.replay import Batch


def test_metadata_in_benchmark_order_for_mt10_and_mt50():
    mt10 = task_metadata(envs.task_names("MT10"))
    mt50 = task_metadata(envs.task_names("MT50"))
    assert mt10.shape == (10, 384) and mt50.shape == (50, 384)
    torch.testing.assert_close(mt10[0], mt50[envs.task_names("MT50").index("reach-v3")])
    torch.testing.assert_close(mt10.norm(dim=1), torch.ones(10))
    with pytest.raises(ValueError, match="no metadata for tasks \\['fly-v3'\\]"):
        task_metadata(["fly-v3"])


def _obs(num_tasks, state_dim=39, per_task=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    tasks = torch.arange(num_tasks).repeat_interleave(per_task)
    return torch.cat([torch.randn(len(tasks), state_dim, generator=g), torch.eye(num_tasks)[tasks]], -1), tasks


@pytest.mark.parametrize("benchmark", ["MT10", "MT50"])
def test_shapes_and_attention(benchmark):
    names = envs.task_names(benchmark)
    n = len(names)
    torch.manual_seed(0)
    enc = CAREEncoder(39 + n, task_metadata(names))
    obs, tasks = _obs(n)
    assert enc(obs).shape == (len(obs), 100) and enc.out_dim == 100
    w = enc.attention(obs)
    assert w.shape == (len(obs), 4)
    torch.testing.assert_close(w.sum(-1), torch.ones(len(obs)))
    assert (w > 0).all()
    # Rows of the same task share weights; different tasks get different ones.
    torch.testing.assert_close(w[0], w[1])
    assert not torch.allclose(w[0], w[3])
    torch.testing.assert_close(enc.task_ids(obs), tasks)


def test_mixture_is_the_attention_weighted_sum_of_state_encoders():
    names = envs.task_names("MT10")
    enc = CAREEncoder(49, task_metadata(names))
    obs, _ = _obs(10, per_task=1)
    out = enc(obs)
    w = enc.attention(obs)
    reps = torch.stack([e(obs[:, :39]) for e in enc.state_encoders], 1)
    torch.testing.assert_close(out[:, :50], (w[:, :, None] * reps).sum(1))
    torch.testing.assert_close(out[:, 50:], enc.task_context(obs))


def _batch(n_tasks=10, per_task=4):
    obs, tasks = _obs(n_tasks, per_task=per_task)
    nxt, _ = _obs(n_tasks, per_task=per_task, seed=1)
    b = len(tasks)
    return Batch(obs=obs, action=torch.rand(b, 4) * 2 - 1, reward=torch.rand(b), sparse_reward=torch.zeros(b),
                 next_obs=nxt, terminal=torch.zeros(b), task=tasks)


def _encoder_params(agent):
    return {k: v.detach().clone() for k, v in agent.encoder.named_parameters()}


@pytest.mark.parametrize("algo", ["care", "tsac-care"])
def test_critic_loss_trains_the_whole_encoder_and_nothing_else_does(algo):
    # Our rule: context encoder, attention and state encoders are trained by the critic loss only.
    base = TrainConfig(algo=algo, benchmark="MT10", sac=SACConfig(hidden_sizes=(32, 32)))
    torch.manual_seed(0)
    agent = make_agent(base, 49, 4, 10)
    before = _encoder_params(agent)
    agent.update(_batch())
    after = _encoder_params(agent)
    for part in ("context", "attention_logits", "state_encoders.0", "state_encoders.3"):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(part)), part

    frozen = dataclasses.replace(base, sac=dataclasses.replace(base.sac, critic_lr=1e-30))
    torch.manual_seed(0)
    agent = make_agent(frozen, 49, 4, 10)
    before = _encoder_params(agent)
    policy_before = [p.detach().clone() for n, p in agent.named_parameters() if n.startswith(("actor", "sp", "acp"))]
    agent.update(_batch())
    # With the critic step (nearly) switched off, the policy losses moved the policies but not the encoder.
    for k, v in _encoder_params(agent).items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=1e-20)
    after_policy = [p for n, p in agent.named_parameters() if n.startswith(("actor", "sp", "acp"))]
    assert any(not torch.equal(a, b) for a, b in zip(policy_before, after_policy))


def test_target_encoder_follows_with_encoder_tau():
    cfg = TrainConfig(algo="care", benchmark="MT10", sac=SACConfig(hidden_sizes=(16,), encoder_tau=0.25))
    agent = make_agent(cfg, 49, 4, 10)
    old = {k: v.clone() for k, v in agent.encoder_target.named_parameters()}
    agent.update(_batch())
    for k, v in agent.encoder_target.named_parameters():
        torch.testing.assert_close(v, 0.75 * old[k] + 0.25 * dict(agent.encoder.named_parameters())[k].detach())
