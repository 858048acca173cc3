import math

import torch
from torch import distributions as D

from tsac_lite.algos.networks import Critic, EnsembleLinear, SquashedGaussianActor, soft_update, tanh_log_det


def test_actor_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = SquashedGaussianActor(5, 3, (16,), log_std_min=-5.0, log_std_max=2.0)
    x = torch.randn(64, 5)
    torch.manual_seed(1)
    action, log_prob = actor.sample(x)
    mean, log_std = actor(x)
    dist = D.TransformedDistribution(D.Normal(mean, log_std.exp()), [D.TanhTransform(cache_size=1)])
    # Recover the pre-squash sample from the same noise to avoid atanh's round-off near +-1.
    torch.manual_seed(1)
    u = mean + log_std.exp() * torch.randn_like(mean)
    expected = dist.base_dist.log_prob(u).sum(-1) - torch.log1p(-torch.tanh(u) ** 2).sum(-1)
    torch.testing.assert_close(log_prob, expected, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(action, torch.tanh(u))
    assert action.abs().max() < 1


def test_tanh_log_det_is_stable_and_right():
    u = torch.tensor([-30.0, -2.0, 0.0, 0.7, 30.0])
    ref = torch.log(1 - torch.tanh(u[1:4]) ** 2)
    torch.testing.assert_close(tanh_log_det(u)[1:4], ref)
    assert torch.isfinite(tanh_log_det(u)).all()
    assert tanh_log_det(torch.tensor([0.0])).item() == 0.0


def test_log_std_is_bounded_and_deterministic_is_tanh_mean():
    actor = SquashedGaussianActor(2, 2, (8,), log_std_min=-3.0, log_std_max=1.0)
    with torch.no_grad():
        actor.net[-1].bias.copy_(torch.tensor([0.0, 0.0, 1e3, -1e3]))
    mean, log_std = actor(torch.zeros(1, 2))
    torch.testing.assert_close(log_std, torch.tensor([[1.0, -3.0]]))
    torch.testing.assert_close(actor.deterministic(torch.zeros(1, 2)), torch.tanh(mean))


def test_critic_ensemble_equals_members_computed_one_by_one():
    torch.manual_seed(0)
    critic = Critic(obs_dim=4, act_dim=2, hidden_sizes=(8, 8), members=3)
    obs, act = torch.randn(5, 4), torch.randn(5, 2)
    q = critic(obs, act)
    assert q.shape == (3, 5)
    x = torch.cat([obs, act], -1)
    for k in range(3):
        h = x
        for i, layer in enumerate(critic.layers):
            h = h @ layer.weight[k] + layer.bias[k]
            if i < len(critic.layers) - 1:
                h = torch.relu(h)
        torch.testing.assert_close(q[k], h.squeeze(-1))
    # Members are initialised independently.
    assert not torch.allclose(critic.layers[0].weight[0], critic.layers[0].weight[1])


def test_ensemble_linear_accepts_per_member_inputs():
    layer = EnsembleLinear(2, 3, 4)
    x = torch.randn(2, 5, 3)
    out = layer(x)
    torch.testing.assert_close(out[1], x[1] @ layer.weight[1] + layer.bias[1])
    bound = 1 / math.sqrt(3)
    assert layer.weight.abs().max() <= bound


def test_soft_update_moves_by_tau():
    a, b = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    before = a.weight.detach().clone()
    soft_update(a, b, 0.25)
    torch.testing.assert_close(a.weight, 0.75 * before + 0.25 * b.weight.detach())


def test_critic_member_slice_equals_the_full_ensemble_rows():
    torch.manual_seed(0)
    critic = Critic(obs_dim=3, act_dim=2, hidden_sizes=(8,), members=4)
    obs, act = torch.randn(6, 3), torch.randn(6, 2)
    torch.testing.assert_close(critic(obs, act, slice(2, 4)), critic(obs, act)[2:4])
