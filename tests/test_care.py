import dataclasses

import pytest
import torch
import torch.nn.functional as F
from conftest import field_docs

from tsac_lite.algos.care import CAREEncoder, task_metadata
from tsac_lite.algos.contract import Batch
from tsac_lite.algos.networks import EnsembleLinear
from tsac_lite.algos.precision import OutputLinear
from tsac_lite.run import config as config_lib
from tsac_lite.run import envs
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import CAREConfig, ConfigError, SACConfig, TrainConfig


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
    reps = enc.state_encoders(obs[:, :39])  # (k, B, d)
    assert reps.shape == (4, 10, 50)
    torch.testing.assert_close(out[:, :50], torch.einsum("bk,kbd->bd", w, reps))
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
    for part in ("context", "attention_net", "state_encoders"):
        assert any(not torch.equal(before[k], after[k]) for k in before if k.startswith(part)), part
    for j in range(4):  # every one of the k state encoders, not just some
        key = "state_encoders.layers.0.weight"
        assert not torch.equal(before[key][j], after[key][j]), j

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


def test_the_policy_losses_carry_no_gradient_to_the_encoder(monkeypatch):
    """The policies read CARE's features detached: their losses, as the update builds them, have no gradient path to
    any encoder parameter, while the critic's loss has."""
    cfg = TrainConfig(algo="care", benchmark="MT10", sac=SACConfig(hidden_sizes=(32, 32)))
    torch.manual_seed(0)
    agent = make_agent(cfg, 49, 4, 10)
    encoder = list(agent.encoder.parameters())
    reached = {}
    original = type(agent).apply_loss

    def recording(self, name, per_sample, task, params):
        grads = torch.autograd.grad(per_sample.mean(), encoder, allow_unused=True, retain_graph=True)
        reached[name] = [g is not None for g in grads]
        return original(self, name, per_sample, task, params)

    monkeypatch.setattr(type(agent), "apply_loss", recording)
    agent.update(_batch())
    assert all(reached["critic"]) and not any(reached["actor"]) and not any(reached["alpha"])
    torch.manual_seed(0)
    tsac = make_agent(dataclasses.replace(cfg, algo="tsac-care"), 49, 4, 10)
    losses = tsac.policy_losses(_batch())
    grads = torch.autograd.grad(losses["sp_loss"] + losses["acp_loss"], list(tsac.encoder.parameters()),
                                allow_unused=True)
    assert all(g is None for g in grads)


def test_target_encoder_follows_with_encoder_tau():
    cfg = TrainConfig(algo="care", benchmark="MT10", sac=SACConfig(hidden_sizes=(16,), encoder_tau=0.25))
    agent = make_agent(cfg, 49, 4, 10)
    old = {k: v.clone() for k, v in agent.encoder_target.named_parameters()}
    agent.update(_batch())
    for k, v in agent.encoder_target.named_parameters():
        torch.testing.assert_close(v, 0.75 * old[k] + 0.25 * dict(agent.encoder.named_parameters())[k].detach())


def _linears(seq):
    return [(m.in_features, m.out_features) for m in seq if isinstance(m, torch.nn.Linear)]


def test_depth_and_sizes_are_mtrls_by_default():
    # mtrl: ReLU(metadata) -> 2 x 50 -> 50 (projection), then a trunk with two 50-wide hidden layers -> 50; attention
    # z -> 50 -> 50 -> k; k = 4 state encoders state -> 50 -> 50. Our metadata are 384-d (mtrl's 768-d).
    enc = CAREEncoder(49, task_metadata(envs.task_names("MT10")))
    assert _linears(enc.context) == [(384, 100), (100, 50), (50, 50), (50, 50), (50, 50)]
    assert _linears(enc.attention_net) == [(50, 50), (50, 50), (50, 4)]
    assert [tuple(layer.weight.shape) for layer in enc.state_encoders.layers] == [(4, 39, 50), (4, 50, 50)]
    assert sum(isinstance(m, torch.nn.ReLU) for m in enc.context) == 4
    assert sum(isinstance(m, torch.nn.ReLU) for m in enc.attention_net) == 2
    assert enc.cfg == CAREConfig() and enc.out_dim == 100


def test_sizes_come_from_the_config():
    cfg = CAREConfig(num_encoders=3, encoder_hidden=(7, 6), representation_dim=5, context_hidden=(8,), context_dim=9,
                     attention_hidden=())
    enc = CAREEncoder(49, task_metadata(envs.task_names("MT10")), cfg)
    assert _linears(enc.context) == [(384, 8), (8, 9)]
    assert _linears(enc.attention_net) == [(9, 3)]
    assert [tuple(layer.weight.shape) for layer in enc.state_encoders.layers] == [(3, 39, 7), (3, 7, 6), (3, 6, 5)]
    obs, _ = _obs(10)
    assert enc(obs).shape == (30, 14) and enc.out_dim == 14 and enc.attention(obs).shape == (30, 3)
    agent = make_agent(TrainConfig(algo="care", benchmark="MT10", care=cfg, sac=SACConfig(hidden_sizes=(16,))),
                       49, 4, 10)
    assert agent.encoder.cfg == cfg and agent.encoder.out_dim == 14


def test_output_layers_compute_in_fp32():
    enc = CAREEncoder(49, task_metadata(envs.task_names("MT10")))
    assert isinstance(enc.context[-1], OutputLinear) and isinstance(enc.attention_net[-1], OutputLinear)
    assert [type(m) for m in enc.context[:-1] if isinstance(m, torch.nn.Linear)] == [torch.nn.Linear] * 4
    layers = enc.state_encoders.layers
    assert all(isinstance(m, EnsembleLinear) for m in layers) and [m.output for m in layers] == [False, True]


def test_context_reads_the_relu_of_the_metadata_and_attention_its_temperature():
    meta = task_metadata(envs.task_names("MT10"))
    assert (meta < 0).any()  # the ReLU matters for these embeddings
    torch.manual_seed(0)
    enc = CAREEncoder(49, meta, CAREConfig(attention_temperature=0.5))
    obs, tasks = _obs(10)
    with torch.no_grad():
        z = enc.context(F.relu(meta))
        torch.testing.assert_close(enc.task_context(obs), z[tasks])
        torch.testing.assert_close(enc.attention(obs), F.softmax(enc.attention_net(z) / 0.5, -1)[tasks])
        plain = CAREEncoder(49, meta, CAREConfig(metadata_relu=False))
        plain.load_state_dict(enc.state_dict())
        torch.testing.assert_close(plain.task_context(obs), plain.context(meta)[tasks])
        assert not torch.allclose(plain.task_context(obs), enc.task_context(obs))


@pytest.mark.parametrize("changes, message", [
    (dict(num_encoders=0), "care.num_encoders: 0 must be positive"),
    (dict(context_dim=2.5), "care.context_dim: 2.5 must be an int"),
    (dict(context_hidden=(100, 0)), "care.context_hidden: \\(100, 0\\) must be a sequence of positive ints"),
    (dict(attention_hidden=50), "care.attention_hidden: 50 must be a list of ints"),
    (dict(attention_temperature=0.0), "care.attention_temperature: 0.0 must be a positive number"),
    (dict(metadata_relu="yes"), "care.metadata_relu: 'yes' must be true or false"),
])
def test_bad_care_values_are_named(changes, message):
    cfg = TrainConfig(algo="care", care=CAREConfig(**changes))
    with pytest.raises(ConfigError, match=message):
        cfg.validate()


def test_care_config_is_documented_round_trips_and_takes_overrides():
    docs = field_docs(CAREConfig)
    assert set(docs) == {f.name for f in dataclasses.fields(CAREConfig)} and all(len(d) > 10 for d in docs.values())
    cfg = TrainConfig(algo="care", care=CAREConfig(context_hidden=(8, 8), attention_hidden=()))
    assert config_lib.from_dict(TrainConfig, config_lib.to_dict(cfg)) == cfg
    changed = config_lib.with_overrides(cfg, {"care.num_encoders": 2})
    assert changed.care.num_encoders == 2 and config_lib.differences(cfg, changed) == ["care.num_encoders: 4 -> 2"]
