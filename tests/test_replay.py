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


def test_newest_reads_a_buffers_state_oldest_first_before_and_after_the_ring_wraps():
    from tsac_lite.run.replay import newest

    buf = ReplayBuffer(num_tasks=2, obs_dim=1, act_dim=1, capacity=8)  # four slots per task
    for k in range(1, 4):
        buf.add(np.zeros((2, 1)), np.zeros((2, 1)), [k, -k], [0, 0], np.zeros((2, 1)), [0, 0])
    np.testing.assert_array_equal(newest(buf.state_dict(), "reward", 2), [[2, 3], [-2, -3]])  # not yet full
    np.testing.assert_array_equal(newest(buf.state_dict(), "reward", 10), [[1, 2, 3], [-1, -2, -3]])  # all there is
    for k in range(4, 7):  # six written in four slots: 3, 4, 5, 6 are left, in slots 2, 3, 0, 1
        buf.add(np.zeros((2, 1)), np.zeros((2, 1)), [k, -k], [0, 0], np.zeros((2, 1)), [0, 0])
    np.testing.assert_array_equal(newest(buf.state_dict(), "reward", 3), [[4, 5, 6], [-4, -5, -6]])
    np.testing.assert_array_equal(newest(buf.state_dict(), "reward", 4)[0], [3, 4, 5, 6])


def test_reward_scale_reads_a_checkpoints_newest_stored_rewards(tmp_path):
    import importlib.util

    from tsac_lite.run.checkpoint import CHECKPOINT_FILE, save_checkpoint

    spec = importlib.util.spec_from_file_location(
        "reward_scale", Path(__file__).parents[1] / "benchmarks" / "reward_scale.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    buf = ReplayBuffer(num_tasks=2, obs_dim=1, act_dim=1, capacity=8)
    for r in ([1, 7], [3, 7], [5, 7]):  # push-v3's rewards never vary
        buf.add(np.zeros((2, 1)), np.zeros((2, 1)), r, [0, 0], np.zeros((2, 1)), [0, 0])
    save_checkpoint(tmp_path / CHECKPOINT_FILE, {
        "task_names": ["reach-v3", "push-v3"], "buffer": buf.state_dict(),
        "reward_normalizer": {"rate": 0.001, "mean": np.array([2.0, -1.0]), "var": np.array([4.0, 0.25])}})
    reach, push = script.reward_scale(tmp_path, last=2)  # the newest two: 3 and 5; 7 and 7
    assert (reach["task"], reach["mean"], reach["std"], reach["largest"], reach["offset"]) == ("reach-v3", 4, 1, 5, 4)
    assert (push["norm_mean"], push["norm_std"], push["read"]) == (-1.0, 0.5, 2) and np.isnan(push["offset"])
