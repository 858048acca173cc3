import pytest
import torch

from tsac_lite.agents import make_agent
from tsac_lite.config import TrainConfig
from tsac_lite.softmod import SoftModularCritic, SoftModularNet


def _obs(num_tasks, per_task=2, state_dim=39, seed=0):
    g = torch.Generator().manual_seed(seed)
    tasks = torch.arange(num_tasks).repeat_interleave(per_task)
    return torch.cat([torch.randn(len(tasks), state_dim, generator=g), torch.eye(num_tasks)[tasks]], -1)


@pytest.mark.parametrize("num_tasks", [10, 50])
def test_shapes_and_valid_routing(num_tasks):
    torch.manual_seed(0)
    net = SoftModularNet(39 + num_tasks, 8, num_tasks, task_start=39, width=32, layers=3)
    obs = _obs(num_tasks)
    assert net(obs).shape == (len(obs), 8)
    weights = net.routing(obs)
    assert len(weights) == 2 and all(w.shape == (len(obs), 4, 4) for w in weights)
    for w in weights:
        torch.testing.assert_close(w.sum(-1), torch.ones(len(obs), 4))
        assert (w > 0).all()
    # The same state under another task id is routed differently.
    other = obs.clone()
    other[:, 39:] = torch.roll(other[:, 39:], 1, dims=1)
    assert not torch.allclose(net.routing(other)[0], weights[0])


def test_the_one_hot_is_removed_from_the_base_input_and_action_kept():
    net = SoftModularNet(39 + 10 + 4, 1, 10, task_start=39, width=16)
    x = torch.arange(53.0)[None]
    base, onehot = net.split(x)
    assert base.shape == (1, 43) and onehot.shape == (1, 10)
    torch.testing.assert_close(base[0, 39:], torch.arange(49.0, 53.0))


def test_critic_interface_and_gradients_reach_routing_and_task_embedding():
    torch.manual_seed(0)
    critic = SoftModularCritic(49, 4, 10, width=16)
    obs, act = _obs(10), torch.rand(20, 4)
    q = critic(obs, act)
    assert q.shape == (2, 20) and critic(obs, act, slice(0, 1)).shape == (1, 20)
    q.sum().backward()
    net = critic.nets[0]
    for module in (net.task_embedding, net.routing_logits[0], net.module_layers[1], net.base):
        assert module.weight.grad is not None and module.weight.grad.abs().sum() > 0


def test_softmod_agent_update_runs_and_acts():
    agent = make_agent(TrainConfig(algo="softmod", benchmark="MT10"), 49, 4, 10)
    from test_care import _batch

    metrics = agent.update(_batch())
    assert torch.isfinite(torch.stack(list(metrics.values()))).all()
    assert agent.act(_obs(10).numpy(), deterministic=True).shape == (20, 4)
