import dataclasses

import pytest
from conftest import field_docs

from tsac_lite.run import config as config_lib
from tsac_lite.run.config import ConfigError, SACConfig, TrainConfig


@pytest.mark.parametrize("changes, message", [
    (dict(steps=0), "steps: 0 must be positive"),
    (dict(steps=-5), "steps: -5 must be positive"),
    (dict(steps=2.5), "steps: 2.5 must be an int"),
    (dict(warmup_steps=20_000, steps=20_000), "warmup_steps: 20000 .* shorter than the run"),
    (dict(warmup_steps=-1), "warmup_steps: -1"),
    (dict(batch_size_per_task=128, buffer_capacity=1000), "a batch of 128 x 10 tasks = 1280 is larger than the buffer"),
    (dict(device="gpu"), "device: 'gpu' is not a torch device"),
    (dict(device="cuda"), "device: 'cuda' asked for CUDA"),
    (dict(algo="sac2"), "algo: 'sac2' is not one of \\['care', 'mtsac', 'pcgrad', 'softmod', 'tsac', 'tsac-care'\\]"),
    (dict(benchmark="MT20"), "benchmark: unknown benchmark 'MT20'; valid: \\['MT10', 'MT50'\\]"),
    (dict(sampling="stratified"), "sampling: 'stratified' is not one of \\['equal', 'uniform'\\]"),
    (dict(max_episode_steps=600, checkpoint_every=600), "max_episode_steps: 600 exceeds Meta-World's limit of 500"),
    (dict(checkpoint_every=750), "checkpoint_every: 750 is not a multiple of max_episode_steps \\(500\\)"),
    (dict(utd_ratio=0), "utd_ratio: 0 must be a positive number"),
    (dict(reward_version="v3"), "reward_version: 'v3' is not one of \\['v2', 'v1'\\]"),
    (dict(observation="v2"), "observation: 'v2' is not one of \\['v3', 'v1'\\]"),
    (dict(time_limit_next_obs="next"), "time_limit_next_obs: 'next' is not one of \\['final', 'reset'\\]"),
    (dict(sac=SACConfig(gamma=1.0)), "sac.gamma: 1.0 must lie in \\[0, 1\\)"),
    (dict(sac=SACConfig(hidden_sizes=())), "sac.hidden_sizes"),
    (dict(sac=SACConfig(actor_lr=-1e-3)), "sac.actor_lr: -0.001 must be a positive number"),
])
def test_bad_values_are_named(changes, message):
    cfg = dataclasses.replace(TrainConfig(), **changes)
    with pytest.raises(ConfigError, match=message):
        cfg.validate()


def test_defaults_are_valid_and_follow_mtrl():
    cfg = TrainConfig().validate()
    assert cfg.sac.hidden_sizes == (400, 400, 400) and cfg.sac.tau == 0.005 and cfg.sac.gamma == 0.99
    assert cfg.batch_size_per_task == 128 and cfg.sac.actor_lr == 3e-4 and cfg.sac.init_temperature == 1.0


def test_dict_round_trip_and_unknown_keys_are_rejected():
    cfg = TrainConfig(benchmark="reach-v3", sac=SACConfig(hidden_sizes=(64, 64)))
    back = config_lib.from_dict(TrainConfig, config_lib.to_dict(cfg))
    assert back == cfg and back.sac.hidden_sizes == (64, 64)
    data = config_lib.to_dict(cfg)
    data["sac"]["learning_rate"] = 1e-3
    with pytest.raises(ConfigError, match="unknown field\\(s\\) \\['learning_rate'\\]"):
        config_lib.from_dict(TrainConfig, data)


def test_every_field_has_a_docstring():
    for cls in (TrainConfig, SACConfig):
        docs = field_docs(cls)
        assert set(docs) == {f.name for f in dataclasses.fields(cls)}
        assert all(len(d) > 10 for d in docs.values())


def test_differences_lists_nested_fields():
    a, b = TrainConfig(), TrainConfig(seed=2, sac=SACConfig(tau=0.01))
    assert config_lib.differences(a, b) == ["seed: 1 -> 2", "sac.tau: 0.005 -> 0.01"]


def test_a_config_saved_before_a_field_existed_means_what_it_meant_then():
    data = config_lib.to_dict(TrainConfig(algo="tsac"))
    assert data["tsac"]["acp_init_temperature"] == 0.05  # today's default, written out in full
    del data["tsac"]["acp_init_temperature"], data["tsac"]["eval_sp_alone"]
    old = config_lib.from_dict(TrainConfig, data)
    # alpha_acp started at the SP's temperature, and the SP alone was not evaluated, before these fields existed
    assert (old.tsac.acp_init_temperature, old.tsac.eval_sp_alone) == (None, False)
    assert old.tsac.hinge_reference == "a_hat"  # a field whose default is what the code did before keeps it
    del data["tsac"]
    assert config_lib.from_dict(TrainConfig, data).tsac.acp_init_temperature is None  # a whole section left out
    full = config_lib.from_dict(TrainConfig, config_lib.to_dict(TrainConfig(algo="tsac")))
    assert (full.tsac.acp_init_temperature, full.tsac.eval_sp_alone) == (0.05, True)
    for key in config_lib.ABSENT_FIELDS:  # every entry names a real field
        cls, name = key.split(".")
        assert name in {f.name for f in dataclasses.fields(getattr(config_lib, cls))}, key


def test_resume_ignores_only_the_sections_an_algorithm_does_not_read():
    tsac_changed = dict(tsac=config_lib.TSACConfig(budget=-0.2))
    assert config_lib.resume_differences(TrainConfig(algo="mtsac"), TrainConfig(algo="mtsac", **tsac_changed)) == []
    assert config_lib.resume_differences(TrainConfig(algo="tsac"), TrainConfig(algo="tsac", **tsac_changed)) == [
        "tsac.budget: -0.5 -> -0.2"]
    care_changed = dict(care=config_lib.CAREConfig(num_encoders=6))
    assert config_lib.resume_differences(TrainConfig(algo="tsac"), TrainConfig(algo="tsac", **care_changed)) == []
    assert config_lib.resume_differences(TrainConfig(algo="tsac-care"),
                                         TrainConfig(algo="tsac-care", **care_changed)) == ["care.num_encoders: 4 -> 6"]
    # another algorithm is a difference in itself, and then every section counts
    assert len(config_lib.resume_differences(TrainConfig(algo="mtsac"), TrainConfig(algo="tsac", **tsac_changed))) == 2
    # steps may grow; sac is read by everyone
    assert config_lib.resume_differences(TrainConfig(algo="mtsac"), TrainConfig(algo="mtsac", steps=9)) == []
    sac_changed = TrainConfig(algo="mtsac", sac=SACConfig(tau=0.01))
    assert config_lib.resume_differences(TrainConfig(algo="mtsac"), sac_changed) == ["sac.tau: 0.005 -> 0.01"]


def test_a_config_saved_before_the_observation_options_is_v3_with_final_next_observations():
    data = config_lib.to_dict(TrainConfig())
    assert (data["observation"], data["time_limit_next_obs"]) == ("v3", "final")
    del data["observation"], data["time_limit_next_obs"]
    old = config_lib.from_dict(TrainConfig, data)
    assert (old.observation, old.time_limit_next_obs) == ("v3", "final") and old == TrainConfig()
    mtrl_like = TrainConfig(observation="v1", time_limit_next_obs="reset")
    assert config_lib.from_dict(TrainConfig, config_lib.to_dict(mtrl_like)) == mtrl_like.validate()
    assert config_lib.resume_differences(mtrl_like, TrainConfig()) == [
        "observation: 'v1' -> 'v3'", "time_limit_next_obs: 'reset' -> 'final'"]
