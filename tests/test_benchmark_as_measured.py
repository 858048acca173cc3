"""What the paper studies measure, as the paper's numbers measured it: v3's standard success under V1 rewards, MT-SAC
without the task id, mtrl's burst of updates at the end of the warm-up, mtrl's initialisation, and evaluation under
fixed goals (one episode per task is every episode)."""

import dataclasses
import math

import metaworld
import numpy as np
import pytest
import torch
from conftest import TIMING_COLUMNS
from gymnasium.vector import AutoresetMode

from tsac_lite.algos.contract import Batch
from tsac_lite.algos.networks import EnsembleLinear
from tsac_lite.experiments import study as study_lib
from tsac_lite.experiments.catalogue import STUDIES
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import ConfigError, SACConfig, TrainConfig, compare, from_dict, resume_differences
from tsac_lite.run.envs import MultiTaskEnv, ScriptedPolicy
from tsac_lite.run.evaluation import evaluate
from tsac_lite.run.training import Run, train


def _expert_rollout(env: MultiTaskEnv, steps: int = 150, noise_seed: int = 0):
    """The scripted experts with a little action noise (so that episodes pass near the success thresholds), stepped
    through ``env``; returns states, dense rewards and success, each (T, N, ...)."""
    expert, rng = ScriptedPolicy("MT10"), np.random.default_rng(noise_seed)
    obs, states, rewards, success = env.reset(), [], [], []
    for _ in range(steps):
        action = np.clip(expert.act(obs) + rng.normal(0.0, 0.3, (env.num_tasks, env.act_dim)), -1.0, 1.0)
        step = env.step(action.astype(np.float32))
        states.append(step.obs)
        rewards.append(step.reward)
        success.append(step.sparse_reward)
        obs = step.obs
    return np.stack(states), np.stack(rewards), np.stack(success)


def _plain_metaworld_v1_rewards(seed: int, goals: list, steps: int = 150, noise_seed: int = 0) -> np.ndarray:
    """Dense rewards of Meta-World's own V1 envs (nothing of ours inside them) on the same actions."""
    vec = metaworld.make_mt_envs("MT10", seed=seed, use_one_hot=True, max_episode_steps=150,
                                 reward_function_version="v1", autoreset_mode=AutoresetMode.DISABLED)
    vec.set_attr("tasks", [[g] for g in goals])
    expert, rng = ScriptedPolicy("MT10"), np.random.default_rng(noise_seed)
    obs, _ = vec.reset()
    rewards = []
    for _ in range(steps):
        action = np.clip(expert.act(obs) + rng.normal(0.0, 0.3, (10, 4)), -1.0, 1.0).astype(np.float32)
        obs, reward, *_ = vec.step(action)
        rewards.append(reward)
    vec.close()
    return np.stack(rewards)


def test_success_is_v3_standard_under_v1_rewards_and_the_dense_reward_stays_v1():
    seed = 5
    v1 = MultiTaskEnv("MT10", seed, max_episode_steps=150, reward_version="v1", goals="fixed")
    v2 = MultiTaskEnv("MT10", seed, max_episode_steps=150, reward_version="v2", goals="fixed")
    v1_own = MultiTaskEnv("MT10", seed, max_episode_steps=150, reward_version="v1", goals="fixed",
                          success="reward_version")
    goals = v1.fixed_goals()
    s1, r1, ok1 = _expert_rollout(v1)
    s2, r2, ok2 = _expert_rollout(v2)
    s_own, r_own, ok_own = _expert_rollout(v1_own)
    for env in (v1, v2, v1_own):
        env.close()
    np.testing.assert_array_equal(s1, s2)  # the same states whatever the reward version
    np.testing.assert_array_equal(s1, s_own)
    np.testing.assert_array_equal(ok1, ok2)  # success is v2's (v3's standard) on every task and step
    assert ok1.max(0).sum() >= 5, "the noisy experts should solve several tasks, or the test compares little"
    np.testing.assert_array_equal(r1, r_own)  # the dense reward is untouched by the second evaluation
    np.testing.assert_array_equal(r1, _plain_metaworld_v1_rewards(seed, goals).astype(np.float32))
    assert not np.array_equal(r1, r2)
    assert not np.array_equal(ok_own, ok2), "V1's own success test should differ on some task here"


def test_success_criterion_is_validated_and_old_runs_keep_theirs():
    with pytest.raises(ConfigError, match=r"success: 'v2' is not one of \['standard', 'reward_version'\]"):
        TrainConfig(success="v2").validate()
    with pytest.raises(ConfigError, match="needs vector_strategy 'sync'"):
        TrainConfig(reward_version="v1", vector_strategy="async").validate()
    with pytest.raises(ValueError, match="success: 'x' is not one of"):
        MultiTaskEnv("reach-v3", 1, success="x")
    TrainConfig(reward_version="v1", vector_strategy="async", success="reward_version").validate()
    # A config saved before the field existed trained with the reward version's test, and resumes so.
    old = from_dict(TrainConfig, {"reward_version": "v1"})
    assert old.success == "reward_version"
    assert resume_differences(old, TrainConfig(reward_version="v1")) == ["success: 'reward_version' -> 'standard'"]
    # Under v2 rewards both tests are v2's own: no difference that could stop a resume.
    assert resume_differences(from_dict(TrainConfig, {}), TrainConfig()) == []


def _batch(obs: torch.Tensor, num_tasks: int) -> Batch:
    n = obs.shape[0]
    task = torch.arange(n) % num_tasks
    return Batch(obs=obs, action=torch.zeros(n, 4), reward=torch.ones(n), sparse_reward=torch.zeros(n),
                 next_obs=obs.clone(), terminal=torch.zeros(n), task=task)


@pytest.mark.parametrize("algo", ["mtsac", "pcgrad"])
def test_without_the_task_id_no_network_reads_it_and_temperatures_stay_per_task(algo):
    cfg = TrainConfig(algo=algo, benchmark="MT10", one_hot_input=False, sac=SACConfig(hidden_sizes=(16,)))
    cfg.validate()
    torch.manual_seed(0)
    agent = make_agent(cfg, 49, 4, 10)
    assert agent.actor.net[0].in_features == 39 and agent.critic.layers[0].weight.shape[1] == 39 + 4
    state = torch.randn(20, 39)
    one_hot = torch.eye(10)[torch.arange(20) % 10]
    other = torch.eye(10)[(torch.arange(20) + 3) % 10]
    obs, moved = torch.cat([state, one_hot], 1), torch.cat([state, other], 1)
    with torch.no_grad():
        torch.testing.assert_close(agent.actor(agent.encoder(obs))[0], agent.actor(agent.encoder(moved))[0])
        assert torch.equal(agent.policy(obs, True), agent.policy(moved, True))
    alpha = agent.log_alpha.detach().clone()
    agent.update(_batch(obs, 10))
    moved_by = (agent.log_alpha.detach() - alpha).abs()
    assert (moved_by > 0).all()  # every task's temperature has its own update
    with_id = make_agent(TrainConfig(algo=algo, benchmark="MT10", sac=SACConfig(hidden_sizes=(16,))), 49, 4, 10)
    assert with_id.actor.net[0].in_features == 49


@pytest.mark.parametrize("algo", ["care", "tsac", "tsac-care", "softmod"])
def test_methods_that_need_the_task_id_refuse_to_go_without(algo):
    with pytest.raises(ConfigError, match=f"one_hot_input: False is only for .* algo '{algo}' needs the task id"):
        TrainConfig(algo=algo, one_hot_input=False).validate()


def _linear_layers(module):
    for sub in module.modules():
        if isinstance(sub, torch.nn.Linear):
            yield sub.weight, sub.bias, sub.in_features, sub.out_features
        elif isinstance(sub, EnsembleLinear):
            for k in range(sub.weight.shape[0]):
                yield sub.weight[k], sub.bias[k], sub.weight.shape[1], sub.weight.shape[2]


@pytest.mark.parametrize("algo", ["mtsac", "care", "softmod", "tsac-care"])
def test_xavier_initialisation_zero_biases_and_targets_equal_to_their_sources(algo):
    cfg = TrainConfig(algo=algo, benchmark="MT10", sac=SACConfig(hidden_sizes=(64, 64), init="xavier"))
    cfg.validate()
    torch.manual_seed(1)
    agent = make_agent(cfg, 49, 4, 10)
    layers = list(_linear_layers(agent))
    assert len(layers) > 6
    for weight, bias, fan_in, fan_out in layers:
        bound = math.sqrt(6.0 / (fan_in + fan_out))
        assert weight.abs().max() <= bound
        if weight.numel() >= 400:  # a uniform draw comes close to its bound, torch's default bound is larger
            assert weight.abs().max() > 0.9 * bound
        if bias is not None:
            assert torch.count_nonzero(bias) == 0
    for target, source in ((agent.critic_target, agent.critic), (agent.encoder_target, agent.encoder)):
        for (name, t), s in zip(target.state_dict().items(), source.state_dict().values()):
            assert torch.equal(t, s), name
    torch.manual_seed(1)
    default = make_agent(TrainConfig(algo=algo, benchmark="MT10", sac=SACConfig(hidden_sizes=(64, 64))), 49, 4, 10)
    assert any(torch.count_nonzero(b) for _, b, _, _ in _linear_layers(default) if b is not None)
    with pytest.raises(ConfigError, match=r"sac.init: 'orthogonal' is not one of \['torch', 'xavier'\]"):
        TrainConfig(sac=SACConfig(init="orthogonal")).validate()


def _counting_updates(monkeypatch, record: list):
    original = Run.learn

    def learn(self):
        before = len(record)
        calls = []
        update = self.agent.update

        def counted(batch):
            calls.append(1)
            return update(batch)

        self.agent.update = counted
        try:
            original(self)
        finally:
            self.agent.update = update
        record.append((self.step, len(calls)))
        assert len(record) == before + 1

    monkeypatch.setattr(Run, "learn", learn)


def test_the_warmup_burst_happens_once_and_a_resume_across_it_is_exact(tmp_path, tiny, monkeypatch):
    cfg = tiny(algo="mtsac", steps=100, warmup_steps=40, warmup_updates=25, checkpoint_every=20, eval_every=50)
    record: list = []
    _counting_updates(monkeypatch, record)
    train(cfg, tmp_path / "whole", progress=False)
    counts = dict(record)
    assert counts[40] == 0 and counts[41] == 25 and all(counts[s] == 1 for s in range(42, 101))
    assert sum(counts.values()) == 25 + 59
    monkeypatch.undo()

    original = ckpt_lib.save_checkpoint

    def save_then_die(path, state):
        original(path, state)
        if state["step"] in (40, 60):
            raise KeyboardInterrupt

    monkeypatch.setattr(ckpt_lib, "save_checkpoint", save_then_die)
    monkeypatch.setattr("tsac_lite.run.rundir.save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):  # killed at the checkpoint just before the burst
        train(cfg, tmp_path / "cut", progress=False)
    with pytest.raises(KeyboardInterrupt):  # and at the one after it
        train(None, tmp_path / "cut", resume=True, progress=False)
    monkeypatch.undo()
    train(None, tmp_path / "cut", resume=True, progress=False)

    def timeless(run):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS}
                for r in metrics_lib.MetricsLog(tmp_path / run / "metrics.csv").rows()]

    assert timeless("cut") == timeless("whole")
    with pytest.raises(ConfigError, match="warmup_updates: -1 is negative"):
        TrainConfig(warmup_updates=-1).validate()


@pytest.mark.parametrize("algo", ["mtsac", "tsac-care"])
def test_evaluation_under_fixed_goals_gives_the_same_episode_every_time(algo):
    """A deterministic policy, one goal per task and no observation noise: every evaluation episode of a task is the
    same episode, so one per task measures what five do."""
    cfg = TrainConfig(algo=algo, benchmark="MT10", sac=SACConfig(hidden_sizes=(32, 32)))
    env = MultiTaskEnv("MT10", 10_003, max_episode_steps=150, reward_version="v1", goals="fixed")
    torch.manual_seed(2)
    agent = make_agent(cfg, env.obs_dim, env.act_dim, env.num_tasks)
    episodes = []
    for _ in range(5):
        obs, returns, success = env.reset(), np.zeros(10), np.zeros(10, dtype=bool)
        for _ in range(150):
            step = env.step(agent.act(obs, deterministic=True))
            returns += step.reward
            success |= step.sparse_reward > 0
            obs = step.obs
        episodes.append((returns, success))
    for returns, success in episodes[1:]:
        np.testing.assert_array_equal(returns, episodes[0][0])
        np.testing.assert_array_equal(success, episodes[0][1])
    env.close()
    # The same holds through the evaluation loop itself (terminating on success): 5 episodes = 1 episode.
    with MultiTaskEnv("MT10", 10_003, max_episode_steps=150, reward_version="v1", goals="fixed",
                      terminate_on_success=True) as eval_env:
        five = evaluate(agent, eval_env, 5)
        one = evaluate(agent, eval_env, 1)
    np.testing.assert_array_equal(five["success"], one["success"])
    np.testing.assert_allclose(five["return"], one["return"], rtol=1e-6)


def test_paper_studies_and_the_table1_study_use_mtrls_values():
    for name in ("paper-short", "paper-long", "paper-editing", "table1-mt10-cpu"):
        specs = study_lib.plan(STUDIES[name])
        for spec in specs:
            c = spec.config
            assert (c.reward_version, c.success, c.goals, c.reward_normalization) == ("v1", "standard", "fixed",
                                                                                    "running_std")
            assert (c.warmup_steps, c.warmup_updates, c.sac.init, c.eval_episodes) == (1_500, 1_500, "xavier", 1)
            assert c.max_episode_steps == 150
            if spec.method == "mtsac":
                assert c.algo == "mtsac" and not c.one_hot_input
            else:
                assert c.one_hot_input
    table1 = study_lib.plan(STUDIES["table1-mt10-cpu"])
    assert [(s.method, s.seed) for s in table1] == [(m, k) for k in (1, 2, 3)
                                                    for m in ("tsac", "care", "mtsac", "mtsac-one-hot", "softmod",
                                                              "pcgrad")]
    assert {(s.config.algo, s.config.one_hot_input) for s in table1 if s.method == "mtsac-one-hot"} == {
        ("mtsac", True)}
    c = table1[0].config
    assert (c.algo, c.steps, c.eval_every, c.checkpoint_every, c.batch_size_per_task, c.sac.hidden_sizes) == (
        "tsac-care", 150_000, 3_000, 1_500, 64, (256, 256, 256))
    # Fig. 6 at CPU scale: the Table I study's TSAC but for the editing function.
    tsac = next(s.config for s in table1 if s.method == "tsac" and s.seed == 1)
    for spec in study_lib.plan(STUDIES["fig6-mt10-cpu"]):
        assert spec.config.tsac.editing == spec.method != tsac.tsac.editing
        if spec.seed == 1:
            assert compare(spec.config, tsac) == [f"tsac.editing: {spec.method!r} -> 'sp_dominated'"]
    # The MT-SAC gap study: the Table I study's MT-SAC with one change each, to 60k.
    mtsac = dataclasses.replace(next(s.config for s in table1 if s.method == "mtsac" and s.seed == 1), steps=60_000)
    changes = {spec.method: compare(spec.config, mtsac) for spec in study_lib.plan(STUDIES["mtsac-gap-mt10"])
               if spec.seed == 1}
    assert changes == {"v2-rewards": ["reward_version: 'v2' -> 'v1'"],
                       "v1-observation": ["observation: 'v1' -> 'v3'"],
                       "reset-next-obs": ["time_limit_next_obs: 'reset' -> 'final'"],
                       "width-batch": ["batch_size_per_task: 128 -> 64",
                                       "sac.hidden_sizes: (400, 400, 400) -> (256, 256, 256)"]}
    # Table I under V2 rewards: the Table I study's TSAC, MT-SAC, CARE and one-hot MT-SAC runs but for the
    # rewards, seed for seed.
    table1_runs = {(s.method, s.seed): s.config for s in table1}
    v2 = study_lib.plan(STUDIES["table1-v2-mt10-cpu"])
    assert [(s.method, s.seed) for s in v2] == [(m, seed) for seed in (1, 2, 3)
                                                for m in ("tsac", "mtsac", "care", "mtsac-one-hot")]
    for spec in v2:
        assert compare(spec.config, table1_runs[spec.method, spec.seed]) == ["reward_version: 'v2' -> 'v1'"]
    # The diagnosis studies stay what they trained: no burst, torch's initialisation, V1's own success, 5 episodes.
    for name in ("tsac-diagnosis", "tsac-diagnosis-mt10"):
        for spec in study_lib.plan(STUDIES[name]):
            c = spec.config
            assert (c.success, c.warmup_updates, c.sac.init, c.eval_episodes) == ("reward_version", 0, "torch", 5)
