from pathlib import Path

import numpy as np
import pytest

from tsac_lite.run.replay import ReplayBuffer


def _fill(buf, steps, start=0):
    n = buf.num_tasks
    for t in range(start, start + steps):
        obs = np.full((n, buf.obs_dim), t, np.float32) + np.arange(n)[:, None] * 1000
        buf.add(obs, np.full((n, buf.act_dim), t), np.full(n, t), np.full(n, t % 2), obs + 1, np.zeros(n))


def test_equal_share_sampling_gives_every_task_the_same_count():
    buf = ReplayBuffer(num_tasks=3, obs_dim=2, act_dim=1, capacity=30)
    _fill(buf, 7)
    batch = buf.sample(5, np.random.default_rng(0), "equal")
    assert len(batch) == 15
    np.testing.assert_array_equal(np.bincount(batch.task.numpy(), minlength=3), [5, 5, 5])
    # Each row's task id matches the task whose transition it is (obs were offset by 1000 per task).
    np.testing.assert_array_equal(batch.obs[:, 0].numpy() // 1000, batch.task.numpy())
    np.testing.assert_array_equal(batch.next_obs.numpy(), batch.obs.numpy() + 1)
    assert batch.obs.shape == (15, 2) and batch.action.shape == (15, 1) and batch.reward.shape == (15,)


def test_uniform_sampling_varies_the_share_and_stays_consistent():
    buf = ReplayBuffer(num_tasks=4, obs_dim=2, act_dim=1, capacity=400)
    _fill(buf, 50)
    counts = [np.bincount(buf.sample(10, np.random.default_rng(s), "uniform").task.numpy(), minlength=4)
              for s in range(20)]
    assert any((c != 10).any() for c in counts)  # not the fixed equal split
    assert np.array(counts).sum(0).min() > 100  # but every task is drawn
    batch = buf.sample(10, np.random.default_rng(1), "uniform")
    np.testing.assert_array_equal(batch.obs[:, 0].numpy() // 1000, batch.task.numpy())
    assert batch.obs[:, 0].numpy().max() % 1000 < 50


def test_ring_overwrites_the_oldest():
    buf = ReplayBuffer(num_tasks=2, obs_dim=1, act_dim=1, capacity=10)  # 5 per task
    _fill(buf, 8)
    assert buf.size == 5 and len(buf) == 10
    stored = sorted(buf.reward[0].tolist())
    assert stored == [3, 4, 5, 6, 7]


def test_sparse_reward_and_terminal_are_stored():
    buf = ReplayBuffer(num_tasks=2, obs_dim=1, act_dim=1, capacity=10)
    buf.add(np.zeros((2, 1)), np.zeros((2, 1)), [1.0, 2.0], [0.0, 1.0], np.ones((2, 1)), [False, True])
    batch = buf.sample(3, np.random.default_rng(0))
    np.testing.assert_array_equal(batch.sparse_reward.numpy(), [0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(batch.terminal.numpy(), [0, 0, 0, 1, 1, 1])


def test_state_dict_round_trip():
    buf = ReplayBuffer(num_tasks=2, obs_dim=3, act_dim=2, capacity=20)
    _fill(buf, 13)
    other = ReplayBuffer(num_tasks=2, obs_dim=3, act_dim=2, capacity=20)
    other.load_state_dict(buf.state_dict())
    assert (other.pos, other.size) == (buf.pos, buf.size)
    a = buf.sample(4, np.random.default_rng(3))
    b = other.sample(4, np.random.default_rng(3))
    for name in ("obs", "action", "reward", "sparse_reward", "next_obs", "terminal", "task"):
        np.testing.assert_array_equal(getattr(a, name).numpy(), getattr(b, name).numpy())
    with pytest.raises(ValueError, match="slots per task"):
        ReplayBuffer(num_tasks=2, obs_dim=3, act_dim=2, capacity=40).load_state_dict(buf.state_dict())


def test_sampling_an_empty_buffer_raises():
    buf = ReplayBuffer(num_tasks=2, obs_dim=1, act_dim=1, capacity=4)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1, np.random.default_rng(0))


def test_an_unknown_sampling_mode_is_an_error_naming_the_valid_ones():
    buf = ReplayBuffer(num_tasks=2, obs_dim=3, act_dim=1, capacity=4)
    _fill(buf, 2)
    with pytest.raises(ValueError, match=r"mode='Equal' is not one of \['equal', 'uniform'\]"):
        buf.sample(1, np.random.default_rng(0), mode="Equal")


def _reward_scale_script():
    import importlib.util

    path = Path(__file__).parents[1] / "benchmarks" / "reward_scale.py"
    spec = importlib.util.spec_from_file_location("reward_scale", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_reward_scale_reads_the_newest_stored_rewards_of_a_ring_that_wrapped(tmp_path):
    from tsac_lite.run.checkpoint import CHECKPOINT_FILE, save_checkpoint

    # Two tasks, four slots each, six rewards written: the ring wrapped, pos 2, oldest first reads slots 2, 3, 0, 1.
    rewards = np.array([[5.0, 6.0, 3.0, 4.0], [-5.0, -6.0, -3.0, -4.0]], dtype=np.float32)
    state = {"task_names": ["reach-v3", "push-v3"],
             "buffer": {"reward": rewards, "size": 4, "pos": 2, "capacity_per_task": 4},
             "reward_normalizer": {"rate": 0.001, "mean": np.array([2.0, -1.0]), "var": np.array([4.0, 0.25])}}
    save_checkpoint(tmp_path / CHECKPOINT_FILE, state)
    reach, push = _reward_scale_script().reward_scale(tmp_path, last=2)  # the newest two: 5 and 6, -5 and -6
    assert (reach["task"], reach["mean"], reach["std"], reach["max"]) == ("reach-v3", 5.5, 0.5, 6.0)
    assert (push["mean"], push["max"], push["norm_mean"], push["norm_std"]) == (-5.5, 6.0, -1.0, 0.5)
    state["buffer"].update(size=3, pos=3)  # not yet full: slots 0-2 in order, the newest two 6 and 3
    save_checkpoint(tmp_path / CHECKPOINT_FILE, state)
    assert _reward_scale_script().reward_scale(tmp_path, last=2)[0]["mean"] == 4.5
