import metaworld
import numpy as np
import pytest
from metaworld.policies import SawyerReachV3Policy

from tsac_lite.run import envs
from tsac_lite.run.envs import MultiTaskEnv


def test_task_names_in_benchmark_order():
    assert envs.task_names("MT10")[:3] == ["reach-v3", "push-v3", "pick-place-v3"]
    assert len(envs.task_names("MT10")) == 10
    mt50 = envs.task_names("MT50")
    assert len(mt50) == 50 and len(set(mt50)) == 50
    assert mt50.index("reach-v3") == 43  # MT10's tasks are not MT50's first ten
    assert envs.task_names("door-open-v3") == ["door-open-v3"]


@pytest.mark.parametrize("name", ["MT11", "reach-v2", ""])
def test_unknown_benchmark_lists_the_valid_ones(name):
    with pytest.raises(ValueError, match="valid: \\['MT10', 'MT50'\\].*reach-v3"):
        envs.task_names(name)


def test_mt10_shapes_and_one_hot():
    with MultiTaskEnv("MT10", seed=0, max_episode_steps=5) as env:
        assert (env.num_tasks, env.obs_dim, env.act_dim) == (10, 49, 4)
        obs = env.reset()
        assert obs.shape == (10, 49) and obs.dtype == np.float32
        np.testing.assert_array_equal(obs[:, 39:], np.eye(10, dtype=np.float32))
        step = env.step(np.zeros((10, 4)))
        assert step.reward.shape == step.sparse_reward.shape == (10,)
        np.testing.assert_array_equal(step.obs[:, 39:], np.eye(10, dtype=np.float32))


def test_single_task_has_a_one_hot_of_one():
    with MultiTaskEnv("reach-v3", seed=0, max_episode_steps=5) as env:
        obs = env.reset()
        assert obs.shape == (1, 40) and obs[0, -1] == 1.0


def test_sparse_reward_is_metaworld_success_and_fires_on_a_solved_task():
    """R_s (Eq. 2) must equal Meta-World's own `success` flag, step by step, on the same seed and actions."""
    policy = SawyerReachV3Policy()
    raw = metaworld.make_mt_envs("reach-v3", seed=5, use_one_hot=True, env_id=0, num_tasks=1, max_episode_steps=100)
    with MultiTaskEnv("reach-v3", seed=5, max_episode_steps=100) as env:
        obs = env.reset()
        raw_obs, _ = raw.reset()
        np.testing.assert_allclose(obs[0], raw_obs, atol=1e-6)
        sparse, raw_success = [], []
        for _ in range(100):
            action = np.clip(policy.get_action(obs[0][:39]), -1, 1)
            step = env.step(action[None])
            raw_obs, raw_reward, _, _, info = raw.step(action)
            np.testing.assert_allclose(step.obs[0], raw_obs, atol=1e-6)
            assert step.reward[0] == pytest.approx(raw_reward, rel=1e-6)
            sparse.append(step.sparse_reward[0])
            raw_success.append(float(info["success"]))
            obs = step.obs
            if step.done.any():
                break
    raw.close()
    assert sparse == raw_success
    assert max(sparse) == 1.0 and min(sparse) == 0.0  # the scripted policy gets there, from outside the region
    assert set(sparse) <= {0.0, 1.0}


def test_time_limit_is_a_truncation_that_returns_the_last_observation():
    with MultiTaskEnv("MT10", seed=1, max_episode_steps=4) as env:
        first = env.reset()
        obs = first
        for t in range(4):
            step = env.step(np.full((10, 4), 0.5))
            if t < 3:
                assert not step.done.any()
                previous = step.obs
        assert step.truncated.all() and not step.terminated.any()
        # The true last observation: the hand kept moving from where it was, it did not jump back to a reset.
        assert np.abs(step.obs[:, :3] - previous[:, :3]).max() < 0.05
        assert not np.allclose(step.obs[:, :3], first[:, :3], atol=1e-3)
        obs = env.reset(step.done)
        assert obs.shape == (10, 49)


def test_rng_state_replays_the_same_reset():
    with MultiTaskEnv("MT10", seed=2, max_episode_steps=3) as env:
        env.reset()
        state = env.rng_state()
        a = env.reset()
        env.step(np.zeros((10, 4)))
        env.reset()
        env.set_rng_state(state)
        np.testing.assert_array_equal(env.reset(), a)


def test_frames_are_rendered_the_right_way_up():
    """The corner camera renders rotated by 180 degrees; ours must show the table below the robot's base:
    the bottom rows of a correct frame are the (darker) table and floor, the top rows the lighter backdrop."""
    with MultiTaskEnv("reach-v3", seed=0, render=True, camera="corner", width=64, height=64) as env:
        env.reset()
        frame = env.frames()[0].astype(float)
        raw = np.asarray(env.vec.call("render")[0], dtype=float)
    assert frame.shape == (64, 64, 3)
    np.testing.assert_array_equal(frame, raw[::-1, ::-1])
    assert frame[:16].mean() > frame[-16:].mean()


def test_bad_render_camera_is_named():
    with pytest.raises(ValueError, match="camera='nope'"):
        MultiTaskEnv("reach-v3", seed=0, render=True, camera="nope")


def test_expert_solves_every_mt10_task_and_evaluation_sees_it():
    from tsac_lite.run.envs import ScriptedPolicy
    from tsac_lite.run.evaluation import evaluate

    with MultiTaskEnv("MT10", seed=0, terminate_on_success=True) as env:
        result = evaluate(ScriptedPolicy("MT10"), env, episodes=1)
    np.testing.assert_array_equal(result["success"], np.ones(10))


def test_record_episode_shapes():
    from tsac_lite.run.envs import RandomPolicy, record_episode

    with MultiTaskEnv("MT10", seed=0, max_episode_steps=7) as env:
        rec = record_episode(RandomPolicy(), env)
    assert rec["reward"].shape == rec["sparse_reward"].shape == (7, 10)
    with MultiTaskEnv("MT10", seed=0, max_episode_steps=7, terminate_on_success=True) as env:
        with pytest.raises(ValueError, match="10 tasks and terminate_on_success=True"):
            record_episode(RandomPolicy(), env)


V1_OBJECT = {"reach-v3": ("geom", "objGeom"), "push-v3": ("geom", "objGeom"), "pick-place-v3": ("geom", "objGeom"),
             "door-open-v3": ("geom", "handle"), "window-open-v3": ("site", "handleOpenStart"),
             "window-close-v3": ("site", "handleCloseStart"), "peg-insert-side-v3": ("site", "pegGrasp"),
             "button-press-topdown-v3": ("body", "button", [0.0, 0.0, 0.193]),
             "drawer-open-v3": ("body", "drawer_link", [0.0, -0.16, 0.0]),
             "drawer-close-v3": ("body", "drawer_link", [0.0, -0.16, 0.05])}
"""The point of each MT10 task's object that v3's env reads: on seven tasks the geom or site V1's env read too; v3's
drawer models have no 'handle' geom, its button is read at a fixed offset from its body rather than at V1's
'buttonStart' site, and its peg at the 'pegGrasp' site rather than at the peg body."""


def _object_position(task_env, name: str) -> np.ndarray:
    kind, where, *offset = V1_OBJECT[name]
    if kind == "geom":
        return task_env.data.geom(where).xpos.copy()
    if kind == "site":
        return task_env.data.site(where).xpos.copy()
    return task_env.data.body(where).xpos + np.array(offset[0])


def test_v1_observation_is_hand_object_and_goal_read_from_the_mujoco_state():
    """Every MT10 task under observation='v1': 12 entries (hand, object, three zeros where V1 padded its objects to
    two, goal) and the one-hot id, each read here straight from MuJoCo's data and the env's goal; the dynamics and
    rewards are those of the v3 env, step for step."""
    rng = np.random.default_rng(0)
    with MultiTaskEnv("MT10", seed=3, max_episode_steps=6, observation="v1") as env, \
            MultiTaskEnv("MT10", seed=3, max_episode_steps=6) as v3:
        assert (env.obs_dim, v3.obs_dim, envs.V1_STATE_DIM) == (22, 49, 12)
        obs, full = env.reset(), v3.reset()
        for t in range(6):
            assert obs.shape == (10, 22) and obs.dtype == np.float32
            for i, (name, task_env) in enumerate(zip(env.task_names, env.vec.envs)):
                u = task_env.unwrapped
                expected = np.concatenate([u.data.body("hand").xpos, _object_position(u, name), np.zeros(3),
                                           u._target_pos, np.eye(10)[i]])
                np.testing.assert_allclose(obs[i], expected, atol=1e-6, err_msg=f"{name}, step {t}")
            np.testing.assert_array_equal(obs, envs.v1_observation(full))
            action = rng.uniform(-1, 1, size=(10, 4))
            step, step_v3 = env.step(action), v3.step(action)
            np.testing.assert_array_equal(step.reward, step_v3.reward)
            obs, full = step.obs, step_v3.obs
        assert step.truncated.all()


def test_an_unknown_observation_is_named():
    with pytest.raises(envs.ConfigError, match="observation: 'v2' is not one of \\['v3', 'v1'\\]"):
        MultiTaskEnv("reach-v3", seed=0, observation="v2")
