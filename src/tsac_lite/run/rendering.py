"""Offscreen rendering of Meta-World task models: the GL back-end, one renderer per task, cleanup at exit.

The back-end is ``MUJOCO_GL`` ('egl' unless set), read when a renderer is made. Each task draws through its own GL
context, MuJoCo render context and scene, so its frame never depends on what was rendered before it in this process.
Objects holding renderers (:class:`~tsac_lite.run.envs.MultiTaskEnv`) are closed at interpreter exit, before the GL
back-end's own exit handler ends its display.
"""

from __future__ import annotations

import atexit
import os
import weakref
from collections.abc import Sequence
from typing import Protocol

import mujoco
import numpy as np

CAMERAS = ("corner", "corner2", "corner3", "corner4", "topview", "behindGripper", "gripperPOV")
UPSIDE_DOWN_CAMERAS = ("corner", "corner2", "corner3", "corner4")
"""Cameras whose pictures come out rotated by 180 degrees; :meth:`TaskRenderers.frames` turns them the right way up."""
GL_BACKENDS = ("egl", "osmesa", "glfw")


def gl_backend() -> str:
    """The ``MUJOCO_GL`` back-end, lower case; sets ``MUJOCO_GL=egl`` if it is unset (do so before MuJoCo renders)."""
    return os.environ.setdefault("MUJOCO_GL", "egl").lower()


def gl_context_class() -> type:
    """MuJoCo's GL context class for the ``MUJOCO_GL`` back-end ('egl' unless set), read when a renderer is made."""
    backend = gl_backend()
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        raise RuntimeError(f"MUJOCO_GL={backend!r} is not one of {list(GL_BACKENDS)}")
    return GLContext


def use_fast_software_rendering(model: mujoco.MjModel) -> None:
    """Turn off the shadows and multisampling Meta-World's scenes ask for: software rendering draws several times
    faster without them (environment.md)."""
    quality = model.vis.quality
    quality.shadowsize = 0
    quality.offsamples = 0


class TaskRenderer:
    """Offscreen renderer of one task's MuJoCo model with one named camera: its own GL context, MuJoCo render
    context and scene, so it draws the right picture whatever else rendered in this process in between."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int, camera: str):
        camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if camera_id < 0:
            raise ValueError(f"camera={camera!r} is not a camera of this model")
        self.model = model
        width, height = int(width), int(height)
        # The render context's offscreen buffer takes its size from these; it must hold a whole frame.
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, height)
        self.gl = gl_context_class()(width, height)
        self.gl.make_current()
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.scene = mujoco.MjvScene(model, maxgeom=1000)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.camera.fixedcamid = camera_id
        self.viewport = mujoco.MjrRect(0, 0, width, height)
        self.pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """The camera's RGB picture of ``data``, shape (H, W, 3), rows top to bottom (a view of a reused buffer)."""
        if self.gl is None:
            raise RuntimeError("render() of a closed renderer")
        self.gl.make_current()
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL,
                               self.scene)
        mujoco.mjr_render(self.viewport, self.scene, self.context)
        mujoco.mjr_readPixels(self.pixels, None, self.viewport, self.context)
        return self.pixels[::-1]  # OpenGL reads rows bottom to top

    def close(self) -> None:
        """Free the render context inside its own GL context, then the GL context; closing twice does nothing."""
        if self.gl is None:
            return
        self.gl.make_current()
        self.context.free()
        self.gl.free()
        self.gl = None


class TaskRenderers:
    """A :class:`TaskRenderer` per task, each made on first use (and again should its task hold a new model), all
    with one camera and frame size; freed by :meth:`close` or when garbage collected."""

    def __init__(self, num_tasks: int, width: int, height: int, camera: str):
        self.width, self.height, self.camera = width, height, camera
        self._renderers: list[TaskRenderer | None] = [None] * num_tasks
        self._free = weakref.finalize(self, _close_renderers, self._renderers)
        self._free.atexit = False  # at interpreter exit the owner is closed (close_at_exit)

    def frames(self, scenes: Sequence[tuple[mujoco.MjModel, mujoco.MjData]]) -> np.ndarray:
        """The frame of every task's (model, data), shape (N, H, W, 3) uint8, the right way up."""
        if not self._free.alive:
            raise RuntimeError("frames() of closed renderers")
        out = np.empty((len(scenes), self.height, self.width, 3), dtype=np.uint8)
        for i, (model, data) in enumerate(scenes):
            out[i] = self._renderer(i, model).render(data)
        if self.camera in UPSIDE_DOWN_CAMERAS:
            out = np.ascontiguousarray(out[:, ::-1, ::-1])  # these cameras come out rotated by 180 degrees
        return out

    def _renderer(self, i: int, model: mujoco.MjModel) -> TaskRenderer:
        renderer = self._renderers[i]
        if renderer is None or renderer.model is not model:
            if renderer is not None:
                renderer.close()
            renderer = self._renderers[i] = TaskRenderer(model, self.width, self.height, self.camera)
            _register_exit_hook()
        return renderer

    def close(self) -> None:
        """Close every renderer; closing twice does nothing more."""
        self._free()


def _close_renderers(renderers: list[TaskRenderer | None]) -> None:
    """Close and forget every renderer in ``renderers``."""
    for i, renderer in enumerate(renderers):
        if renderer is not None:
            renderer.close()
            renderers[i] = None


class Closeable(Protocol):
    def close(self) -> None: ...


_CLOSE_AT_EXIT: weakref.WeakSet[Closeable] = weakref.WeakSet()
_exit_hook_registered = False


def close_at_exit(owner: Closeable) -> None:
    """Have ``owner`` (holding renderers, and maybe its envs' own gymnasium renderers) closed at interpreter exit if
    it is still open then; it stays collectable (a weak reference)."""
    _CLOSE_AT_EXIT.add(owner)


def discard_at_exit(owner: Closeable) -> None:
    """Forget ``owner`` (closed by now): nothing to close at exit."""
    _CLOSE_AT_EXIT.discard(owner)


def _close_all() -> None:
    """Close every owner still open."""
    for owner in list(_CLOSE_AT_EXIT):
        owner.close()


def _register_exit_hook() -> None:
    """Have the open owners closed at interpreter exit, before the GL back-end's own exit handler runs.

    Exit handlers run last registered first, and MuJoCo's EGL back-end registers its display's end when its first
    context is made; registering after a renderer exists puts this handler ahead of it.
    """
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_close_all)
        _exit_hook_registered = True
