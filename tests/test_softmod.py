import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import field_docs

from tsac_lite.algos.precision import OutputLinear
from tsac_lite.algos.sac import MTSAC
from tsac_lite.algos.softmod import SoftModularCritic, SoftModularNet, loss_weights
from tsac_lite.run import config as config_lib
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import ConfigError, SoftModConfig, TrainConfig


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


def _tiny_net(learned_output_weights: bool) -> tuple[SoftModularNet, torch.Tensor]:
    """3 modules per layer, 3 layers, embed 5, the one-hot of 3 tasks between a 4-d state and a 2-d action (the
    critic's layout); every weight drawn N(0, 1), so that the routing is far from uniform. Its input: 6 rows."""
    torch.manual_seed(0)
    net = SoftModularNet(4 + 3 + 2, 2, num_tasks=3, task_start=4, modules=3, layers=3, width=6, embed=5,
                         learned_output_weights=learned_output_weights).double()
    with torch.no_grad():
        for p in net.parameters():
            p.normal_()
    g = torch.Generator().manual_seed(1)
    task = torch.tensor([0, 1, 2, 0, 1, 2])
    x = torch.cat([torch.randn(6, 4, generator=g, dtype=torch.float64), torch.eye(3, dtype=torch.float64)[task],
                   torch.randn(6, 2, generator=g, dtype=torch.float64)], -1)
    return net, x


def _np(layer):
    """(W, b) of an nn.Linear as numpy, b = 0 where it has none."""
    w = layer.weight.detach().numpy()
    return w, (layer.bias.detach().numpy() if layer.bias is not None else np.zeros(w.shape[0]))


def _softmax(z):
    e = np.exp(z - z.max(-1, keepdims=True))
    return e / e.sum(-1, keepdims=True)


def _route_by_hand(net, x, m=3):
    """The authors' routing in numpy, one sample at a time: e = W_e ReLU(ReLU(W_s s + b_s) * (W_z z)) + b_e (the task
    embedding a linear map of the one-hot z); the first step's weights p_1 = row-wise softmax of W_1 ReLU(e) + b
    reshaped (m, m), row = target module; step k > 1: p_k from ReLU((U_k [vec p_1, ..., vec p_{k-1}] + b) * e), the
    same e every step; with learned output weights, one more such step gives a softmax over the last layer's
    m modules."""
    relu = lambda v: np.maximum(v, 0)  # noqa: E731
    all_p, all_last = [], []
    for row in x.numpy():
        s, z = np.concatenate([row[:4], row[7:]]), row[4:7]
        (ws, bs), (wz, _), (we, be) = _np(net.state_embedding), _np(net.task_embedding), _np(net.routing_embedding)
        e = we @ relu(relu(ws @ s + bs) * (wz @ z)) + be
        ps, last = [], None
        for k in range(2 + int(net.output_logits is not None)):
            if k == 0:
                u = relu(e)
            else:
                wf, bf = _np(net.routing_feedback[k - 1])
                u = relu((wf @ np.concatenate([p.reshape(-1) for p in ps]) + bf) * e)
            if k < 2:
                wl, bl = _np(net.routing_logits[k])
                ps.append(_softmax((wl @ u + bl).reshape(m, m)))
            else:
                wo, bo = _np(net.output_logits)
                last = _softmax(wo @ u + bo)
        all_p.append(ps)
        all_last.append(last)
    return [np.stack([p[k] for p in all_p]) for k in range(len(all_p[0]))], all_last


@pytest.mark.parametrize("learned_output_weights", [True, False])
def test_routing_probabilities_match_the_equations_by_hand(learned_output_weights):
    net, x = _tiny_net(learned_output_weights)
    weights, last = net.route(x)
    expected, expected_last = _route_by_hand(net, x)
    assert len(weights) == len(expected) == 2
    for got, want in zip(weights, expected):
        np.testing.assert_allclose(got.detach().numpy(), want, rtol=1e-10, atol=1e-12)
        assert want.max() > 0.9 and want.min() < 0.05  # far from uniform: a wrong equation could not hide in it
    if learned_output_weights:
        np.testing.assert_allclose(last.detach().numpy(), np.stack(expected_last), rtol=1e-10, atol=1e-12)
    else:
        assert last is None and expected_last == [None] * 6


def test_forward_mixes_each_target_module_by_its_row_of_routing_weights_by_hand():
    # Module t of the next layer reads ReLU(sum_s p[t, s] out_s); the head reads ReLU(sum_t last_t out_t).
    net, x = _tiny_net(True)
    weights = [w.detach().numpy() for w in net.routing(x)]
    last = net.output_weights(x).detach().numpy()
    relu = lambda v: np.maximum(v, 0)  # noqa: E731
    wb, bb = _np(net.base)
    wh, bh = _np(net.head)
    layer = [(lay.weight.detach().numpy(), lay.bias.detach().numpy()[:, 0]) for lay in net.module_layers]
    for b, row in enumerate(x.numpy()):
        s = np.concatenate([row[:4], row[7:]])
        h = relu(wb @ s + bb)
        outs = [h @ layer[0][0][t] + layer[0][1][t] for t in range(3)]
        for k, p in enumerate(weights):
            outs = [relu(sum(p[b, t, src] * outs[src] for src in range(3))) @ layer[k + 1][0][t] + layer[k + 1][1][t]
                    for t in range(3)]
        y = wh @ relu(sum(last[b, t] * outs[t] for t in range(3))) + bh
        np.testing.assert_allclose(net(x)[b].detach().numpy(), y, rtol=1e-10, atol=1e-12)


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
    for module in (net.task_embedding, net.routing_logits[0], net.module_layers[1], net.base, net.output_logits,
                   net.routing_feedback[0]):
        assert module.weight.grad is not None and module.weight.grad.abs().sum() > 0


def test_softmod_agent_update_runs_and_acts():
    agent = make_agent(TrainConfig(algo="softmod", benchmark="MT10"), 49, 4, 10)
    from test_care import _batch

    metrics = agent.update(_batch())
    assert torch.isfinite(torch.stack(list(metrics.values()))).all()
    assert agent.act(_obs(10).numpy(), deterministic=True).shape == (20, 4)


SMALL = SoftModConfig(width=16, embed=8)


def _agent(softmod=SMALL, **changes):
    return make_agent(TrainConfig(algo="softmod", benchmark="MT10", softmod=softmod, **changes), 49, 4, 10)


def test_last_layer_is_combined_by_learned_weights_that_get_gradient():
    torch.manual_seed(0)
    net = SoftModularNet(49, 3, 10, task_start=39, width=16, embed=8)
    obs = _obs(10)
    weights, last = net.route(obs)
    assert last.shape == (20, 4) and (last > 0).all()
    torch.testing.assert_close(last.sum(-1), torch.ones(20))
    assert not torch.allclose(last[0], last[2])  # tasks 0 and 1 weigh the last modules differently
    torch.testing.assert_close(net.output_weights(obs), last)
    # By hand: the modules' outputs are mixed before their ReLU; the head reads ReLU(sum_i last_i m_i).
    base_in, _ = net.split(obs)
    m = net.module_layers[0](F.relu(net.base(base_in)))
    m = net.module_layers[1](F.relu(torch.einsum("bts,sbw->tbw", weights[0], m)))
    torch.testing.assert_close(net(obs), net.head(F.relu(torch.einsum("bs,sbw->bw", last, m))))
    net(obs).pow(2).sum().backward()
    for layer in (net.output_logits, net.routing_embedding, net.routing_feedback[0]):
        assert layer.weight.grad is not None and layer.weight.grad.abs().sum() > 0
    assert isinstance(net.head, OutputLinear)


def test_without_learned_output_weights_the_last_layer_is_averaged():
    torch.manual_seed(0)
    net = SoftModularNet(49, 3, 10, task_start=39, width=16, embed=8, learned_output_weights=False)
    assert net.output_logits is None and len(net.routing_feedback) == 0
    obs = _obs(10)
    (w,), last = net.route(obs)
    assert last is None
    torch.testing.assert_close(net.output_weights(obs), torch.full((20, 4), 0.25))
    base_in, _ = net.split(obs)
    m = net.module_layers[0](F.relu(net.base(base_in)))
    m = net.module_layers[1](F.relu(torch.einsum("bts,sbw->tbw", w, m)))
    torch.testing.assert_close(net(obs), net.head(F.relu(m.mean(0))))


def test_loss_weights_by_hand_and_without_gradient():
    log_alpha = torch.tensor([math.log(0.5), 0.0, math.log(2.0)], requires_grad=True)
    w = loss_weights(log_alpha)
    # softmax(-log alpha) = (1/alpha) / sum(1/alpha) = (2, 1, 0.5) / 3.5, times T = 3
    torch.testing.assert_close(w, torch.tensor([6 / 3.5, 3 / 3.5, 1.5 / 3.5]))
    assert not w.requires_grad and w.grad_fn is None
    torch.testing.assert_close(w.mean(), torch.tensor(1.0))


def test_reweighting_scales_actor_and_critic_terms_only_and_carries_no_gradient(monkeypatch):
    torch.manual_seed(0)
    agent = _agent()
    with torch.no_grad():
        agent.log_alpha.copy_(torch.linspace(-1.0, 1.0, 10))
    seen = {}

    def record(self, name, per_sample, task, params):
        seen[name] = per_sample
        return per_sample.mean().detach()

    monkeypatch.setattr(MTSAC, "apply_loss", record)  # what SoftModMTSAC hands to MT-SAC's optimiser step
    task = torch.arange(10).repeat_interleave(2)
    terms = torch.rand(20, requires_grad=True)
    by_hand = 10 * torch.softmax(-torch.linspace(-1.0, 1.0, 10), 0)[task]
    for name in ("critic", "actor"):
        got = agent.apply_loss(name, terms, task, [])
        torch.testing.assert_close(seen[name], by_hand * terms)
        torch.testing.assert_close(got, (by_hand * terms).mean())
        # The weights are constants: the weighted terms reach the loss terms, never the temperatures.
        assert torch.autograd.grad(seen[name].sum(), agent.log_alpha, allow_unused=True) == (None,)
        torch.testing.assert_close(torch.autograd.grad(seen[name].sum(), terms)[0], by_hand)
    agent.apply_loss("alpha", terms, task, [])
    assert seen["alpha"] is terms  # the temperature loss is not reweighted
    agent.softmod = dataclasses.replace(SMALL, temperature_reweight=False)
    agent.apply_loss("critic", terms, task, [])
    assert seen["critic"] is terms


def test_reweighting_is_neutral_while_all_temperatures_are_equal():
    from test_care import _batch

    metrics = {}
    for reweight in (True, False):
        torch.manual_seed(0)
        agent = _agent(dataclasses.replace(SMALL, temperature_reweight=reweight))
        metrics[reweight] = agent.update(_batch())
    for k in metrics[True]:
        torch.testing.assert_close(metrics[True][k], metrics[False][k])


def test_sizes_come_from_the_config():
    cfg = SoftModConfig(modules=3, layers=3, width=16, embed=8)
    agent = _agent(cfg)
    for net in (agent.actor.net, *agent.critic.nets):
        assert [tuple(m.weight.shape) for m in net.module_layers] == [(3, 16, 16)] * 3
        assert len(net.routing_logits) == 2 and len(net.routing_feedback) == 2
        # each later step reads the weights of every step before it
        assert [f.in_features for f in net.routing_feedback] == [9, 18]
        assert (net.output_logits.in_features, net.output_logits.out_features) == (8, 3)
        assert net.task_embedding.out_features == 8
    assert agent.softmod == cfg
    default = SoftModConfig()
    assert (default.modules, default.layers, default.width, default.embed) == (4, 2, 400, 50)
    assert default.learned_output_weights and default.temperature_reweight


@pytest.mark.parametrize("changes, message", [
    (dict(layers=1), "softmod.layers: 1 must be at least 2"),
    (dict(modules=0), "softmod.modules: 0 must be positive"),
    (dict(width=1.5), "softmod.width: 1.5 must be an int"),
    (dict(temperature_reweight="on"), "softmod.temperature_reweight: 'on' must be true or false"),
    (dict(learned_output_weights=None), "softmod.learned_output_weights: None must be true or false"),
])
def test_bad_softmod_values_are_named(changes, message):
    with pytest.raises(ConfigError, match=message):
        TrainConfig(algo="softmod", softmod=SoftModConfig(**changes)).validate()


def test_softmod_config_is_documented_and_round_trips():
    docs = field_docs(SoftModConfig)
    assert set(docs) == {f.name for f in dataclasses.fields(SoftModConfig)} and all(len(d) > 10 for d in docs.values())
    cfg = TrainConfig(algo="softmod", softmod=SoftModConfig(layers=3, temperature_reweight=False))
    assert config_lib.from_dict(TrainConfig, config_lib.to_dict(cfg)) == cfg


def test_reweighting_changes_the_update_once_temperatures_differ():
    from test_care import _batch

    params = {}
    for reweight in (True, False):
        torch.manual_seed(0)
        agent = _agent(dataclasses.replace(SMALL, temperature_reweight=reweight))
        with torch.no_grad():
            agent.log_alpha.copy_(torch.linspace(-1.0, 1.0, 10))
        agent.update(_batch())
        params[reweight] = [p.detach().clone() for p in agent.critic.parameters()]
    assert any(not torch.equal(a, b) for a, b in zip(params[True], params[False]))
