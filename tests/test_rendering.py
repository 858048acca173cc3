"""MultiTaskEnv.frames() shows each task's own scene: at every step, whatever was rendered before, for every camera."""

import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from tsac_lite.run.envs import MultiTaskEnv, RandomPolicy
from tsac_lite.run.rendering import CAMERAS, UPSIDE_DOWN_CAMERAS


class FreshRenderers:
    """A mujoco.Renderer per task model, made apart from the env's own renderers (each costs ~0.5 s, so kept)."""

    def __init__(self):
        self.renderers: dict[int, mujoco.Renderer] = {}

    def frames(self, env: MultiTaskEnv, height: int, width: int) -> np.ndarray:
        """Every task's frame drawn from its sub-env's model and data with the env's camera, oriented as frames()."""
        frames = []
        for sub in env.vec.envs:
            model, data = sub.unwrapped.model, sub.unwrapped.data
            key = (id(model), width, height)
            if key not in self.renderers:
                self.renderers[key] = mujoco.Renderer(model, height=height, width=width)
            renderer = self.renderers[key]
            renderer.update_scene(data, camera=env.camera)
            frame = renderer.render()
            frames.append(frame[::-1, ::-1] if env.camera in UPSIDE_DOWN_CAMERAS else frame)
        return np.stack(frames)

    def assert_match(self, env: MultiTaskEnv, where: str) -> np.ndarray:
        """frames() equals the fresh renders task by task (mean |difference| < 2 of 255), rendered once and again."""
        frames = env.frames()
        again = env.frames()
        reference = self.frames(env, *frames.shape[1:3])
        for which, got in (("first", frames), ("second", again)):
            diff = np.abs(got.astype(float) - reference).mean(axis=(1, 2, 3))
            bad = {name: round(float(d), 1) for name, d in zip(env.task_names, diff) if d >= 2}
            assert not bad, f"{where}, {which} render: mean |frames() - fresh render| per task: {bad}"
        np.testing.assert_array_equal(again, frames, err_msg=f"{where}: a second render differs from the first")
        return frames


@pytest.fixture
def fresh():
    renderers = FreshRenderers()
    yield renderers
    for renderer in renderers.renderers.values():
        renderer.close()


def test_every_mt10_frame_is_its_own_tasks_scene_through_a_rollout(fresh):
    policy = RandomPolicy(seed=3)
    with MultiTaskEnv("MT10", seed=11, render=True, camera="corner", width=64, height=64) as env:
        obs = env.reset()
        first = fresh.assert_match(env, "after reset")
        assert len({f.tobytes() for f in first}) == 10  # ten different scenes
        for _ in range(4):
            obs = env.step(policy.act(obs)).obs
        fresh.assert_match(env, "after 4 steps")
        mask = np.arange(10) % 3 == 0
        obs = env.reset(mask)
        fresh.assert_match(env, "after resetting tasks 0, 3, 6, 9")
        with MultiTaskEnv("window-open-v3", seed=0, render=True, camera="topview", width=32, height=48) as other:
            other.reset()
            other.frames()  # another env's renderer draws in between
            obs = env.step(policy.act(obs)).obs
            fresh.assert_match(env, "after another env rendered")
        obs = env.step(policy.act(obs)).obs
        fresh.assert_match(env, "after the other env was closed")


@pytest.mark.parametrize("camera", CAMERAS)
def test_frames_equal_meta_worlds_own_render_for_every_camera(fresh, camera):
    """For one task alone in the process, Meta-World's (gymnasium's) own render is right; frames() gives the same."""
    with MultiTaskEnv("pick-place-v3", seed=1, render=True, camera=camera, width=40, height=56) as env:
        obs = env.reset()
        env.step(RandomPolicy(seed=0).act(obs))
        own = np.asarray(env.vec.call("render")[0])
        own = own[::-1, ::-1] if camera in UPSIDE_DOWN_CAMERAS else own
        frames = fresh.assert_match(env, f"camera {camera}")
    assert frames.shape == (1, 56, 40, 3)
    assert np.abs(frames[0].astype(float) - own).mean() < 2


def test_frames_larger_than_the_models_default_offscreen_buffer(fresh):
    with MultiTaskEnv("reach-v3", seed=0, render=True, camera="corner2", width=700, height=24) as env:
        env.reset()
        frames = fresh.assert_match(env, "700 x 24")
    assert frames.shape == (1, 24, 700, 3) and frames.std() > 0


def test_a_dropped_render_env_leaves_the_others_right(fresh):
    import gc

    keep = MultiTaskEnv("drawer-open-v3", seed=0, render=True, width=48, height=48)
    drop = MultiTaskEnv("reach-v3", seed=0, render=True, width=48, height=48)
    keep.reset()
    drop.reset()
    keep.frames()
    drop.frames()
    del drop
    gc.collect()
    fresh.assert_match(keep, "after another render env was garbage collected")
    keep.close()
    keep.close()  # closing twice is harmless
    with pytest.raises(RuntimeError, match="closed"):
        keep.frames()


def test_frames_of_an_env_built_without_render_is_a_clear_error():
    with MultiTaskEnv("reach-v3", seed=0) as env:
        env.reset()
        with pytest.raises(RuntimeError, match="render=True"):
            env.frames()


def test_bad_frame_size_is_named():
    with pytest.raises(ValueError, match="width=0"):
        MultiTaskEnv("reach-v3", seed=0, render=True, width=0, height=32)


def test_render_envs_left_open_exit_without_an_egl_error():
    """Render envs never closed (one rendered through gymnasium too, one dropped) end quietly at interpreter exit."""
    code = (
        "from tsac_lite.run.envs import MultiTaskEnv\n"
        "a = MultiTaskEnv('reach-v3', 0, render=True, width=32, height=32); a.reset(); a.frames()\n"
        "a.vec.call('render')\n"
        "b = MultiTaskEnv('push-v3', 0, render=True, width=32, height=32); b.reset(); b.frames()\n"
        "c = MultiTaskEnv('door-open-v3', 0, render=True, width=32, height=32); c.reset(); c.frames()\n"
        "del b\n"
        "print('done')\n"
    )
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "done", proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr, proc.stderr
