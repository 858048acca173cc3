import math

import numpy as np
import pytest
import torch

from tsac_lite.algos.contract import Batch
from tsac_lite.algos.sac import MTSAC, actor_loss, critic_loss, soft_td_target, temperature_loss
from tsac_lite.run.config import SACConfig


def synthetic_batch(n_tasks=3, per_task=8, obs_dim=6, act_dim=2, seed=0, tasks=None) -> Batch:
    g = torch.Generator().manual_seed(seed)
    task = torch.arange(n_tasks).repeat_interleave(per_task) if tasks is None else tasks
    b = len(task)
    return Batch(obs=torch.randn(b, obs_dim, generator=g), action=torch.rand(b, act_dim, generator=g) * 2 - 1,
                 reward=torch.rand(b, generator=g), sparse_reward=(torch.rand(b, generator=g) > 0.5).float(),
                 next_obs=torch.randn(b, obs_dim, generator=g), terminal=torch.zeros(b), task=task)


def small_agent(n_tasks=3, obs_dim=6, act_dim=2, **cfg):
    torch.manual_seed(0)
    return MTSAC(obs_dim, act_dim, n_tasks, SACConfig(hidden_sizes=(16, 16), **cfg))


def test_soft_td_target_by_hand():
    # y = r + gamma (1 - d) (Q' - alpha log pi')
    y = soft_td_target(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 1.0]), torch.tensor([10.0, 10.0]),
                       torch.tensor([-2.0, -2.0]), torch.tensor([0.5, 0.5]), gamma=0.9)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * (10.0 + 1.0), 2.0]))


def test_critic_loss_sums_members_and_averages_batch():
    q = torch.tensor([[1.0, 2.0], [0.0, 4.0]])
    y = torch.tensor([1.0, 1.0])
    # member 1: (0 + 1) / 2 = 0.5; member 2: (1 + 9) / 2 = 5
    assert critic_loss(q, y).item() == pytest.approx(5.5)


def test_actor_loss_by_hand():
    loss = actor_loss(torch.tensor([3.0, 1.0]), torch.tensor([-1.0, 2.0]), torch.tensor([0.5, 2.0]))
    assert loss.item() == pytest.approx(((0.5 * -1 - 3) + (2 * 2 - 1)) / 2)


@pytest.mark.parametrize("log_prob, direction", [(10.0, +1), (-1.0, -1)])
def test_temperature_moves_towards_the_entropy_target(log_prob, direction):
    """Entropy -log pi below the target (-4) must raise alpha; above it must lower alpha."""
    log_alpha = torch.zeros(1, requires_grad=True)
    loss = temperature_loss(log_alpha, torch.tensor([log_prob]), target_entropy=-4.0)
    loss.backward()
    expected_grad = math.exp(0.0) * (-log_prob + 4.0)
    assert log_alpha.grad.item() == pytest.approx(expected_grad)
    assert -np.sign(log_alpha.grad.item()) == direction  # gradient descent direction


def _grads(loss, module):
    grads = torch.autograd.grad(loss, list(module.parameters()), allow_unused=True, retain_graph=True)
    return [g for g in grads if g is not None and g.abs().sum() > 0]


def test_gradient_paths_critic_loss_reaches_no_actor_and_actor_loss_no_critic(monkeypatch):
    agent = small_agent()
    b = synthetic_batch()
    # The target built with gradients on: critic_loss itself must keep it out of the critic's gradient.
    na, nlp = agent.actor.sample(b.next_obs)
    y = soft_td_target(b.reward, b.terminal, agent.critic_target(b.next_obs, na).min(0).values, nlp,
                       agent.log_alpha.exp()[b.task], 0.99)
    assert y.requires_grad
    loss_q = critic_loss(agent.critic(b.obs, b.action), y)
    assert _grads(loss_q, agent.actor) == [] and _grads(loss_q, agent.critic)
    assert torch.autograd.grad(loss_q, agent.log_alpha, allow_unused=True, retain_graph=True)[0] is None
    # In the update, each loss steps its own parameters only: the actor's step holds no critic parameter.
    stepped = {}
    original = MTSAC.apply_loss

    def recording(self, name, per_sample, task, params):
        stepped[name] = {id(p) for p in params}
        return original(self, name, per_sample, task, params)

    monkeypatch.setattr(MTSAC, "apply_loss", recording)
    agent.update(b)
    critic, actor = {id(p) for p in agent.critic.parameters()}, {id(p) for p in agent.actor.parameters()}
    assert stepped["actor"] == actor and stepped["critic"] >= critic and not stepped["critic"] & actor
    assert stepped["alpha"] == {id(agent.log_alpha)}
    a, lp = agent.actor.sample(b.obs)
    loss_pi = actor_loss(agent.critic(b.obs, a).min(0).values, lp, agent.log_alpha.exp()[b.task])
    assert _grads(loss_pi, agent.actor)
    assert torch.autograd.grad(loss_pi, agent.log_alpha, allow_unused=True, retain_graph=True)[0] is None


def test_update_on_a_synthetic_batch_moves_only_what_it_should():
    agent = small_agent(tau=0.1)
    critic_before = [p.detach().clone() for p in agent.critic.parameters()]
    target_before = [p.detach().clone() for p in agent.critic_target.parameters()]
    actor_before = [p.detach().clone() for p in agent.actor.parameters()]
    # Only task 1 appears in the batch: only its temperature may change.
    metrics = agent.update(synthetic_batch(tasks=torch.ones(12, dtype=torch.long)))
    assert set(metrics) == set(agent.metric_names)
    alpha = agent.temperatures()["alpha"]
    assert alpha[0] == alpha[2] == pytest.approx(1.0) and alpha[1] != pytest.approx(1.0, abs=1e-6)
    assert all(not torch.equal(a, b) for a, b in zip(critic_before, agent.critic.parameters()))
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters()))
    for old, tgt, new in zip(target_before, agent.critic_target.parameters(), agent.critic.parameters()):
        torch.testing.assert_close(tgt, 0.9 * old + 0.1 * new.detach())
    assert all(not p.requires_grad for p in agent.critic_target.parameters())


def test_update_reduces_td_error_on_a_fixed_batch():
    agent = small_agent()
    b = synthetic_batch(seed=4)
    first = agent.update(b)["critic_loss"].item()
    for _ in range(50):
        last = agent.update(b)["critic_loss"].item()
    assert last < first


def test_full_state_round_trip_continues_identically():
    a, b = small_agent(), small_agent(n_tasks=3)
    batch = synthetic_batch()
    a.update(batch)
    b.load_full_state(a.full_state())
    torch.manual_seed(7)
    ma = a.update(batch)
    torch.manual_seed(7)
    mb = b.update(batch)
    assert all(ma[k].item() == mb[k].item() for k in ma)
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)


def test_act_shapes_and_determinism():
    agent = small_agent()
    obs = np.random.default_rng(0).normal(size=(3, 6)).astype(np.float32)
    a1, a2 = agent.act(obs, deterministic=True), agent.act(obs, deterministic=True)
    assert a1.shape == (3, 2) and np.array_equal(a1, a2) and np.abs(a1).max() < 1
    assert not np.array_equal(agent.act(obs), agent.act(obs))
