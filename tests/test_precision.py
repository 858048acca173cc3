"""Precision of the updates (``TrainConfig.precision``): bf16 matmuls with fp32 weights, outputs and losses."""

import dataclasses
import io

import pytest
import torch

from tsac_lite.algos import precision
from tsac_lite.algos.contract import Batch
from tsac_lite.algos.networks import Critic, SquashedGaussianActor
from tsac_lite.algos.registry import ALGORITHMS
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import ConfigError, SACConfig, TrainConfig
from tsac_lite.run.files import load_json
from tsac_lite.run.metrics import load_metrics
from tsac_lite.run.training import train


def _batch(n=20, obs_dim=49, num_tasks=10, seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    task = torch.arange(n) % num_tasks
    obs[:, -num_tasks:] = torch.nn.functional.one_hot(task, num_tasks)
    return Batch(obs=obs, action=torch.rand(n, 4, generator=g) * 2 - 1, reward=torch.rand(n, generator=g) * 10,
                 sparse_reward=(torch.arange(n) % 3 == 0).float(), next_obs=obs.clone(),
                 terminal=torch.zeros(n), task=task)


def test_unknown_precision_is_named_with_the_valid_ones():
    with pytest.raises(ConfigError, match=r"precision: 'fp16' is not one of \['fp32', 'bf16'\]"):
        TrainConfig(precision="fp16").validate()


def test_outputs_are_fp32_under_bf16_autocast_and_hidden_products_are_bf16():
    torch.manual_seed(0)
    critic, actor = Critic(10, 4, (32, 32), members=4), SquashedGaussianActor(10, 4, (32, 32))
    obs, act = torch.randn(7, 10), torch.rand(7, 4)
    seen = []
    critic.layers[1].register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    with precision.autocast(torch.device("cpu"), "bf16"):
        q = critic(obs, act)
        mean, log_std = actor(obs)
        _, log_prob = actor.sample(obs)
    assert seen == [torch.bfloat16]  # a hidden layer's product
    assert q.dtype == mean.dtype == log_std.dtype == log_prob.dtype == torch.float32
    exact = critic(obs, act)
    assert (q - exact).abs().max() < 0.05 * exact.abs().max()  # close to fp32, not equal
    assert not torch.equal(q, exact)


def test_fp32_output_layer_is_exact_on_its_input():
    """The output layer adds no rounding of its own: under bf16 it equals fp32 applied to its (bf16) input."""
    layer = precision.OutputLinear(16, 3)
    x = torch.randn(5, 16).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y = layer(x)
    torch.testing.assert_close(y, torch.nn.functional.linear(x.float(), layer.weight, layer.bias), rtol=0, atol=0)


@pytest.mark.parametrize("algo", sorted(ALGORITHMS))
def test_bf16_update_keeps_fp32_state_and_finite_metrics(algo):
    cfg = TrainConfig(algo=algo, precision="bf16", sac=SACConfig(hidden_sizes=(32, 32)))
    torch.manual_seed(0)
    agent = make_agent(cfg, 49, 4, 10)
    before = {k: v.clone() for k, v in agent.state_dict().items()}
    metrics = agent.update(_batch())
    # (TSAC's lagrange_gradient is NaN until a rollout step has been observed: not a number of this update.)
    assert all(torch.isfinite(v).all() for k, v in metrics.items() if k != "lagrange_gradient")
    assert all(v.dtype == torch.float32 for v in metrics.values())
    state = agent.state_dict()
    assert all(v.dtype == before[k].dtype for k, v in state.items())
    assert any(not torch.equal(v, before[k]) for k, v in state.items() if v.is_floating_point())
    for opt in agent.optimizers.values():
        for s in opt.state.values():
            assert s["exp_avg"].dtype == torch.float32 and s["exp_avg_sq"].dtype == torch.float32


@pytest.mark.parametrize("algo", ["mtsac", "tsac"])
def test_bf16_is_close_to_fp32_over_a_few_updates(algo):
    """Same initial state, same batch, same random draws: bf16's losses track fp32's to within a few percent."""
    runs = {}
    for p in ("fp32", "bf16"):
        torch.manual_seed(0)
        agent = make_agent(TrainConfig(algo=algo, precision=p, sac=SACConfig(hidden_sizes=(64, 64))), 49, 4, 10)
        torch.manual_seed(1)
        runs[p] = [agent.update(_batch(64)) for _ in range(5)]
    for m32, m16 in zip(runs["fp32"], runs["bf16"]):
        for k in ("critic_loss", "q"):
            assert abs(float(m16[k]) - float(m32[k])) <= 0.05 * abs(float(m32[k])) + 1e-3, k


@pytest.mark.parametrize("prec", ["fp32", "bf16"])
def test_a_short_training_at_each_precision(tmp_path, tiny, prec):
    run = train(tiny(algo="tsac", precision=prec), tmp_path / prec, progress=False)
    assert load_json(run / "config.json")["precision"] == prec
    metrics = load_metrics(run)
    assert metrics["env_steps"][-1] == 120 and all(abs(v) < 1e9 for v in metrics["critic_loss"][1:])


def test_resuming_with_another_precision_is_the_config_error(tmp_path, tiny):
    cfg = tiny(steps=50, warmup_steps=10, checkpoint_every=20, eval_every=50)
    train(cfg, tmp_path / "r", progress=False)
    with pytest.raises(ConfigError, match="precision: 'fp32' -> 'bf16'"):
        train(dataclasses.replace(cfg, steps=60, precision="bf16"), tmp_path / "r", resume=True)


def test_bf16_support_is_reported_for_this_cpu():
    assert isinstance(precision.supports_bf16(torch.device("cpu")), bool)
    assert precision.supports_bf16(torch.device("meta")) is False


_CPUINFO = "processor\t: 0\nvendor_id\t: GenuineIntel\nflags\t\t: fpu sse2 avx2 avx512f {}\nvmx flags\t: ept\n\n"


@pytest.mark.parametrize("flags, expected", [
    ("amx_tile amx_bf16 amx_int8", True),
    ("avx512_bf16 avx512_vnni", True),
    ("avx512_vnni avx512_fp16 amx_int8", False),  # neither bf16 flag: fp16 or int8 support does not count
    ("", False),
])
def test_cpu_bf16_support_is_read_from_the_cpuinfo_flags(monkeypatch, flags, expected):
    opened = []

    def fake_open(path, *args, **kwargs):
        opened.append(path)
        return io.StringIO(_CPUINFO.format(flags))

    # The module's own global shadows the builtin, so only supports_bf16 reads the fake text.
    monkeypatch.setattr(precision, "open", fake_open, raising=False)
    assert precision.supports_bf16(torch.device("cpu")) is expected
    assert opened == ["/proc/cpuinfo"]


def test_a_bf16_flag_outside_the_flags_line_does_not_count(monkeypatch):
    # Only the "flags" line lists the CPU's features: a model name or the "vmx flags" line mentioning bf16 is no flag.
    text = "model name\t: amx_bf16 avx512_bf16\nvmx flags\t: amx_bf16\nflags\t\t: fpu sse2\n"
    monkeypatch.setattr(precision, "open", lambda *a, **k: io.StringIO(text), raising=False)
    assert precision.supports_bf16(torch.device("cpu")) is False


@pytest.mark.parametrize("error", [FileNotFoundError, PermissionError])
def test_cpu_bf16_support_is_false_where_cpuinfo_cannot_be_read(monkeypatch, error):
    def fake_open(path, *args, **kwargs):
        raise error(path)

    monkeypatch.setattr(precision, "open", fake_open, raising=False)
    assert precision.supports_bf16(torch.device("cpu")) is False


@pytest.mark.parametrize("available, bf16, expected", [(True, True, True), (True, False, False), (False, None, False)])
def test_cuda_bf16_support_asks_torch_only_when_cuda_is_available(monkeypatch, available, bf16, expected):
    def is_bf16_supported(*args, **kwargs):
        # torch raises here without a CUDA device: the check must not be reached then
        assert available, "is_bf16_supported asked without CUDA"
        return bf16

    def no_cpuinfo(*args, **kwargs):
        raise AssertionError("a CUDA device's support was read from /proc/cpuinfo")

    monkeypatch.setattr(torch.cuda, "is_available", lambda: available)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", is_bf16_supported)
    monkeypatch.setattr(precision, "open", no_cpuinfo, raising=False)
    assert precision.supports_bf16(torch.device("cuda")) is expected
