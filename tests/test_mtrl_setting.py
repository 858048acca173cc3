"""The benchmark as mtrl ran it (fixed goals, running-std reward scaling, V1 rewards, 150-step episodes) and TSAC's
options for the ACP temperature, the hinge reference and the SP-alone evaluation."""

import dataclasses

import numpy as np
import pytest
import torch
from conftest import TIMING_COLUMNS

from tsac_lite.algos.tsac import DENSE, TSAC
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.config import ConfigError, SACConfig, TrainConfig, TSACConfig, with_overrides
from tsac_lite.run.envs import MultiTaskEnv, RunningRewardNormalizer
from tsac_lite.run.training import train


def _goal(obs):
    return obs[:, 36:39].copy()  # Meta-World's goal position in the observation


@pytest.mark.parametrize("benchmark", ["reach-v3", "MT10"])
def test_fixed_goals_stay_over_resets_and_are_shared_with_an_evaluation_env(benchmark):
    env = MultiTaskEnv(benchmark, 4, goals="fixed", max_episode_steps=10)
    first = _goal(env.reset())
    for _ in range(3):
        np.testing.assert_array_equal(_goal(env.reset()), first)
    other = MultiTaskEnv(benchmark, 10_004, goals="fixed", max_episode_steps=10)
    assert not np.array_equal(_goal(other.reset()), first)
    other.set_goals(env.fixed_goals())
    np.testing.assert_array_equal(_goal(other.reset()), first)
    if benchmark == "MT10":
        for e in (env, other):
            e.close()
        return
    again = MultiTaskEnv(benchmark, 4, goals="fixed", max_episode_steps=10)  # a resumed run rebuilds the same goals
    np.testing.assert_array_equal(_goal(again.reset()), first)
    random = MultiTaskEnv(benchmark, 4, max_episode_steps=10)
    assert not np.array_equal(_goal(random.reset()), _goal(random.reset()))
    with pytest.raises(ValueError, match="goals='fixed'"):
        random.fixed_goals()
    with pytest.raises(ValueError, match="goals: 'fixed_once' is not one of"):
        MultiTaskEnv("reach-v3", 0, goals="fixed_once")
    with pytest.raises(ValueError, match="1 goals for 1 tasks|goals are for tasks"):
        random.set_goals([MultiTaskEnv("push-v3", 0, goals="fixed").fixed_goals()[0]])
    for e in (env, again, other, random):
        e.close()


def test_running_std_normaliser_by_hand():
    norm = RunningRewardNormalizer(2, rate=0.5)
    out = norm(np.array([2.0, 0.0]))
    # m = 0.5 * 0 + 0.5 * 2 = 1; v = 0.5 * 1 + 0.5 * (2 - 1)^2 = 1  -> 2 / 1; task 2: m = 0, v = 0.5 -> 0
    np.testing.assert_allclose(out, [2.0, 0.0], rtol=1e-6)
    out = norm(np.array([4.0, 1.0]))
    # task 1: m = 0.5 + 2 = 2.5, v = 0.5 + 0.5 * 1.5^2 = 1.625; task 2: m = 0.5, v = 0.25 + 0.125 = 0.375
    np.testing.assert_allclose(out, [4.0 / np.sqrt(1.625), 1.0 / np.sqrt(0.375)], rtol=1e-6)
    state = norm.state_dict()
    copy = RunningRewardNormalizer(2)
    copy.load_state_dict(state)
    np.testing.assert_array_equal(copy(np.array([1.0, 1.0])), norm(np.array([1.0, 1.0])))
    with pytest.raises(ValueError, match="for 2 tasks, this run has 3"):
        RunningRewardNormalizer(3).load_state_dict(state)


def test_new_fields_are_validated():
    for changes, message in [(dict(goals="once"), "goals: 'once' is not one of"),
                             (dict(reward_normalization="zscore"), "reward_normalization: 'zscore'"),
                             (dict(tsac=TSACConfig(hinge_reference="delta")), "tsac.hinge_reference: 'delta'"),
                             (dict(tsac=TSACConfig(acp_init_temperature=0.0)), "tsac.acp_init_temperature: 0.0"),
                             (dict(tsac=TSACConfig(eval_sp_alone="yes")), "tsac.eval_sp_alone: 'yes'")]:
        with pytest.raises(ConfigError, match=message):
            TrainConfig(algo="tsac", **changes).validate()


def _mtrl(tiny, **kw):
    fields = dict(algo="tsac", benchmark="MT10", steps=100, warmup_steps=30, eval_every=25, checkpoint_every=40,
                  goals="fixed", reward_normalization="running_std", reward_version="v1")
    return tiny(**{**fields, **kw})


def _train_killed_after_evaluating(cfg, out, step, monkeypatch):
    """Train ``cfg`` into ``out``, killed (KeyboardInterrupt) right after its metrics row of ``step`` is written."""
    original = metrics_lib.MetricsLog.append

    def append_then_die(self, row):
        original(self, row)
        if row["env_steps"] == step:
            raise KeyboardInterrupt

    monkeypatch.setattr(metrics_lib.MetricsLog, "append", append_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, out, progress=False)
    monkeypatch.setattr(metrics_lib.MetricsLog, "append", original)


def test_mtrl_setting_resumes_exactly_with_the_normaliser_and_fixed_goals(tmp_path, tiny, monkeypatch):
    cfg = _mtrl(tiny, benchmark="reach-v3")
    train(cfg, tmp_path / "whole", progress=False)
    _train_killed_after_evaluating(cfg, tmp_path / "cut", 75, monkeypatch)
    saved = ckpt_lib.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["reward_normalizer"]
    assert saved["var"].shape == (1,) and not np.allclose(saved["var"], 1.0)
    train(None, tmp_path / "cut", resume=True, progress=False)

    def timeless(run):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in metrics_lib.MetricsLog(tmp_path / run / "metrics.csv").rows()]

    assert timeless("cut") == timeless("whole")
    rows = timeless("whole")
    assert {"eval_success_sp", "eval_success_sp/reach-v3", "delta_det_abs", "clip_saturation"} <= set(rows[-1])


def test_buffer_holds_normalised_dense_rewards_and_raw_sparse_ones(tmp_path, tiny):
    """Over the warm-up (the same random actions with and without normalisation) the stored dense rewards are the
    raw ones passed through the normaliser step by step; sparse rewards are stored as they are."""
    cfg = _mtrl(tiny, benchmark="reach-v3", steps=40, eval_every=40)
    stored = {}
    for mode in ("running_std", "none"):
        run = train(dataclasses.replace(cfg, reward_normalization=mode), tmp_path / mode, progress=False)
        stored[mode] = ckpt_lib.load_checkpoint(run / "checkpoint.pt")["buffer"]
    warm = cfg.warmup_steps
    raw = stored["none"]["reward"][:, :warm]
    norm = RunningRewardNormalizer(1)
    expected = np.stack([norm(raw[:, t]) for t in range(warm)], axis=1)
    np.testing.assert_allclose(stored["running_std"]["reward"][:, :warm], expected, rtol=1e-6)
    assert not np.allclose(expected, raw)  # V1 rewards are large: the scale moves within the warm-up
    np.testing.assert_array_equal(stored["running_std"]["sparse_reward"][:, :warm],
                                  stored["none"]["sparse_reward"][:, :warm])


def _agent(**tsac):
    torch.manual_seed(0)
    return TSAC(8, 4, 2, SACConfig(hidden_sizes=(16, 16)), TSACConfig(**tsac))


def test_acp_temperature_options():
    agent = _agent(acp_init_temperature=0.05, acp_temperature_fixed=True)
    np.testing.assert_allclose(agent.temperatures()["alpha_acp"], [0.05, 0.05], rtol=1e-6)
    np.testing.assert_allclose(agent.temperatures()["alpha_sp"], [1.0, 1.0], rtol=1e-6)
    from test_tsac import batch

    agent.update(batch())
    np.testing.assert_allclose(agent.temperatures()["alpha_acp"], [0.05, 0.05], rtol=1e-6)  # fixed
    assert not np.allclose(agent.temperatures()["alpha_sp"], 1.0)  # still tuned
    tuned = _agent(acp_init_temperature=0.05)
    tuned.update(batch())
    assert not np.allclose(tuned.temperatures()["alpha_acp"], 0.05)
    default = _agent()  # the default: alpha_acp from 0.05, alpha_sp from sac.init_temperature
    np.testing.assert_allclose(default.temperatures()["alpha_acp"], [0.05, 0.05], rtol=1e-6)
    np.testing.assert_allclose(default.temperatures()["alpha_sp"], [1.0, 1.0], rtol=1e-6)
    as_sp = _agent(acp_init_temperature=None)  # None: the SP's initial temperature
    np.testing.assert_allclose(as_sp.temperatures()["alpha_acp"], [1.0, 1.0], rtol=1e-6)


@pytest.mark.parametrize("reference", ["a_hat", "uncorrected"])
def test_hinge_reference_is_q_of_a_hat_or_of_the_uncorrected_action(reference, monkeypatch):
    from test_tsac import batch

    agent, b = _agent(hinge_reference=reference), batch()
    seen = []
    forward = agent.critic.forward

    def spy(obs, action, members=slice(None)):
        if members == DENSE:
            seen.append(action.clone())
        return forward(obs, action, members)

    monkeypatch.setattr(agent.critic, "forward", spy)
    torch.manual_seed(1)
    agent.policy_losses(b)
    torch.manual_seed(1)
    a_hat, _ = agent.sp.sample(b.obs)
    expected = a_hat if reference == "a_hat" else torch.clamp(2 * a_hat, -1, 1)
    torch.testing.assert_close(seen[-1], expected.detach())


def test_sp_alone_is_the_uncorrected_deterministic_proposal():
    agent = _agent()
    obs = torch.randn(5, 8)
    with torch.no_grad():
        expected = torch.clamp(2 * torch.tanh(agent.sp(obs)[0]), -1, 1)
    np.testing.assert_allclose(agent.act_sp_alone(obs.numpy()), expected.numpy(), rtol=1e-6)


def test_lambda_can_be_held_fixed_and_a_negative_step_is_named():
    from test_tsac import batch

    agent = _agent(lambda_init=0.0, lambda_lr=0.0, lambda_data="batch")
    agent.update(batch())
    assert agent.lagrange.value.item() == 0.0
    with pytest.raises(ConfigError, match="tsac.lambda_lr: -0.1 must be a number >= 0"):
        TrainConfig(algo="tsac", tsac=TSACConfig(lambda_lr=-0.1)).validate()


def test_diagnosis_study_changes_one_thing_per_variant():
    from tsac_lite.experiments.catalogue import STUDIES
    from tsac_lite.experiments.study import plan
    from tsac_lite.run.config import differences

    for name, benchmark in (("tsac-diagnosis", "reach-v3"), ("tsac-diagnosis-mt10", "MT10")):
        specs = {s.method: s.config for s in plan(STUDIES[name]) if s.seed == 1}
        assert {s.benchmark for s in plan(STUDIES[name])} == {benchmark}
        base = specs["tsac"]
        assert base.algo == "tsac-care" and (base.goals, base.max_episode_steps) == ("fixed", 150)
        assert specs["mtsac"].algo == "mtsac" and len(specs) == (10 if benchmark == "reach-v3" else 3)
        for method, cfg in specs.items():
            if method in ("tsac", "mtsac"):
                continue
            changed = {d.split(":")[0] for d in differences(base, cfg)}
            assert changed and all(c.startswith("tsac.") for c in changed), (method, changed)
        # 'tsac' is TSAC as it was before the study (alpha_acp from the SP's 1.0); 'acp-alpha-0.05' is today's default.
        assert base.tsac.acp_init_temperature is None and TrainConfig().sac.init_temperature == 1.0
        study = STUDIES[name]
        default = with_overrides(TrainConfig(), {**study.overrides, "algo": "tsac-care", "benchmark": benchmark,
                                                 "seed": 1, "steps": study.steps})
        assert differences(default, specs["acp-alpha-0.05"]) == []


def test_time_limit_next_obs_reset_stores_the_next_episodes_first_observation(tmp_path, tiny):
    """Over the warm-up both settings see the same data; they differ only in the next observation stored where the
    time limit ended an episode (slots 19 and 39 of 20-step episodes): 'final' keeps the episode's last observation,
    'reset' stores the observation the reset gave, the one the next transition starts from. Both stay bootstrapped."""
    cfg = tiny(steps=40, warmup_steps=39, eval_every=40, checkpoint_every=20, max_episode_steps=20)
    stored = {}
    for mode in ("final", "reset"):
        run = train(dataclasses.replace(cfg, time_limit_next_obs=mode), tmp_path / mode, progress=False)
        stored[mode] = ckpt_lib.load_checkpoint(run / "checkpoint.pt")["buffer"]
    final, reset = stored["final"], stored["reset"]
    for name in ("obs", "action", "reward", "sparse_reward", "terminal"):
        np.testing.assert_array_equal(final[name], reset[name])
    assert not final["terminal"].any()
    ends = [19, 39]
    inside = [t for t in range(40) if t not in ends]
    np.testing.assert_array_equal(final["next_obs"][:, inside], reset["next_obs"][:, inside])
    np.testing.assert_array_equal(reset["next_obs"][:, 19], reset["obs"][:, 20])  # the next episode's first
    np.testing.assert_array_equal(final["next_obs"][:, 18], final["obs"][:, 19])
    assert not np.allclose(final["next_obs"][:, 19], final["obs"][:, 20], atol=1e-3)  # the true last one
    for buffer in (final, reset):
        np.testing.assert_array_equal(buffer["next_obs"][:, 17], buffer["obs"][:, 18])
    assert not np.allclose(reset["next_obs"][:, 39], final["next_obs"][:, 39], atol=1e-3)


def test_v1_observation_and_reset_next_obs_resume_exactly(tmp_path, tiny, monkeypatch):
    """A run of both options cut after a checkpoint taken at a time-limit boundary (where the reset came before the
    checkpoint) and resumed writes the metrics and buffer of the run never cut; its networks read 12 + 1 entries."""
    cfg = tiny(algo="mtsac", steps=100, warmup_steps=30, eval_every=25, checkpoint_every=20,
               observation="v1", time_limit_next_obs="reset")
    train(cfg, tmp_path / "whole", progress=False)
    _train_killed_after_evaluating(cfg, tmp_path / "cut", 75, monkeypatch)
    assert ckpt_lib.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"] == 60
    train(None, tmp_path / "cut", resume=True, progress=False)

    def timeless(run):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in metrics_lib.MetricsLog(tmp_path / run / "metrics.csv").rows()]

    assert timeless("cut") == timeless("whole")
    whole, cut = (ckpt_lib.load_checkpoint(tmp_path / run / "checkpoint.pt") for run in ("whole", "cut"))
    assert whole["dims"]["obs_dim"] == 13
    for name in ("obs", "next_obs", "reward"):
        np.testing.assert_array_equal(whole["buffer"][name], cut["buffer"][name])
    np.testing.assert_array_equal(whole["buffer"]["next_obs"][:, 59], whole["buffer"]["obs"][:, 60])
