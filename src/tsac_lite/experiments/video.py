"""Offscreen rollout videos: film a policy on every task of a benchmark and write an mp4 grid with mediapy.

Rendering uses ``MUJOCO_GL`` (``egl`` by default; set it before MuJoCo first renders) with Meta-World's shadows
and multisampling turned off, which software rendering draws several times faster (environment.md). Importing the
package points mediapy at imageio-ffmpeg's ffmpeg binary (:func:`tsac_lite.use_bundled_ffmpeg`), so
``mediapy.read_video`` and ``mediapy.write_video`` work without an ffmpeg on ``PATH``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from tsac_lite import use_bundled_ffmpeg  # noqa: E402
from tsac_lite.run.envs import MultiTaskEnv  # noqa: E402


def rollout(agent, benchmark: str, seed: int, *, steps: int | None = None, camera: str = "corner", size: int = 240,
            max_episode_steps: int = 500, deterministic: bool = True, **env_options) -> tuple[np.ndarray, np.ndarray]:
    """Frames of one rollout per task, shape (T, N, size, size, 3), the first frame the reset state, and whether
    each task's episode succeeded at any step of it, shape (N,).

    The rollout lasts ``steps`` frames (default: one episode, the reset frame and one per env step,
    ``max_episode_steps + 1``, so that a success on the episode's last step is seen, as an evaluation sees it); each
    task keeps its last frame once its episode has ended. ``env_options`` go to
    :class:`~tsac_lite.run.envs.MultiTaskEnv` (reward version, goals, success test).
    """
    steps = max_episode_steps + 1 if steps is None else steps
    with MultiTaskEnv(benchmark, seed, max_episode_steps=max_episode_steps, render=True, camera=camera,
                      width=size, height=size, **env_options) as env:
        obs = env.reset()
        frames = [env.frames()]
        ended = np.zeros(env.num_tasks, dtype=bool)
        solved = np.zeros(env.num_tasks, dtype=bool)
        for _ in range(steps - 1):
            step = env.step(agent.act(obs, deterministic=deterministic))
            solved |= (step.sparse_reward > 0) & ~ended
            current = env.frames()
            current[ended] = frames[-1][ended]
            frames.append(current)
            ended |= step.done
            if ended.all():
                break
            obs = step.obs
            if step.done.any():
                obs = env.reset(step.done)
    return np.stack(frames), solved


def rollout_frames(agent, benchmark: str, seed: int, **kwargs) -> np.ndarray:
    """The frames of :func:`rollout` alone."""
    return rollout(agent, benchmark, seed, **kwargs)[0]


def policy_frames(agent, cfg, task_names: list[str], *, camera: str = "corner", size: int = 240,
                  steps: int | None = None, columns: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One episode of ``agent`` on every task of ``cfg.benchmark`` as its run was evaluated (episode length, reward
    version, success test, observation and goals of ``cfg``: under fixed goals the run's own), as tiled frames
    (T, H, W, 3), each tile labelled with its task and whether that episode succeeded; and the per-task success."""
    from tsac_lite.run.config import EVAL_SEED_OFFSET

    # Fixed goals are drawn from the training env's seed; random ones from the evaluation env's, as in training.
    seed = cfg.seed if cfg.goals == "fixed" else cfg.seed + EVAL_SEED_OFFSET
    frames, solved = rollout(agent, cfg.benchmark, seed, steps=steps, camera=camera, size=size,
                             max_episode_steps=cfg.max_episode_steps, reward_version=cfg.reward_version,
                             goals=cfg.goals, success=cfg.success, observation=cfg.observation)
    labels = [f"{name} {'solved' if ok else 'not solved'}" for name, ok in zip(task_names, solved)]
    return tile(frames, labels, columns), solved


def film_policy(agent, cfg, task_names: list[str], out: str | Path, *, camera: str = "corner", size: int = 240,
                steps: int | None = None, fps: int = 30) -> tuple[Path, np.ndarray]:
    """Film :func:`policy_frames` into an mp4; return its path and the per-task success."""
    frames, solved = policy_frames(agent, cfg, task_names, camera=camera, size=size, steps=steps)
    return write_video(out, frames, fps=fps), solved


def tile(frames: np.ndarray, labels: list[str] | None = None, columns: int | None = None) -> np.ndarray:
    """Arrange per-task frames (T, N, H, W, 3) in a grid (T, rows*H, columns*W, 3), labelled with ``labels``."""
    t, n, h, w, c = frames.shape
    columns = columns or int(np.ceil(np.sqrt(n)))
    rows = int(np.ceil(n / columns))
    if labels is not None:
        frames = frames.copy()
        for i, label in enumerate(labels):
            frames[:, i, :14] = _label_strip(label, w, frames[0, i, :14])
    canvas = np.zeros((t, rows * h, columns * w, c), dtype=frames.dtype)
    for i in range(n):
        r, col = divmod(i, columns)
        canvas[:, r * h:(r + 1) * h, col * w:(col + 1) * w] = frames[:, i]
    return canvas


def _label_strip(text: str, width: int, background: np.ndarray) -> np.ndarray:
    from PIL import Image, ImageDraw

    strip = Image.fromarray((background * 0.4).astype(np.uint8))
    ImageDraw.Draw(strip).text((3, 1), text, fill=(255, 255, 255))
    return np.asarray(strip)


def write_video(path: str | Path, frames: np.ndarray, fps: int = 30) -> Path:
    """Write (T, H, W, 3) uint8 frames as an H.264 mp4 with mediapy and imageio-ffmpeg's ffmpeg binary."""
    import mediapy

    use_bundled_ffmpeg()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mediapy.write_video(path, frames, fps=fps)
    return path


def film_run(run_dir: str | Path, out: str | Path | None = None, *, camera: str = "corner", size: int = 240,
             steps: int | None = None, fps: int = 30, device: str | None = None) -> Path:
    """Film the policy saved in a run directory on every task of its benchmark, as the run was evaluated
    (:func:`film_policy`); return the mp4's path. The policy is the run's last checkpoint, or, in an exported run
    (no checkpoint), the final policy the export holds (``policy.safetensors``), built on ``device``
    (:func:`tsac_lite.run.policy.load_trained`)."""
    from tsac_lite.run.policy import load_trained

    run_dir = Path(run_dir)
    run = load_trained(run_dir, device)
    out = out or run_dir / "rollout.mp4"
    return film_policy(run.agent, run.config, run.task_names, out, camera=camera, size=size, steps=steps, fps=fps)[0]


def _film_published(folder: Path, out: str | Path, **film) -> tuple[Path, np.ndarray, object]:
    """Film the policy published in ``folder``: the mp4's path, the per-task success and the loaded policy."""
    from tsac_lite.run import policy

    trained = policy.load_policy(folder)
    path, solved = film_policy(trained.agent, trained.config, trained.task_names, out, **film)
    return path, solved, trained


def film_exported_policy(study_dir: str | Path, benchmark: str, method: str, out: str | Path, *,
                         camera: str = "corner", size: int = 240, steps: int | None = None,
                         fps: int = 30) -> tuple[Path, np.ndarray, object] | None:
    """Film the final policy a study exported for ``method`` on ``benchmark`` (the ``policy.safetensors`` of its
    first seed that has one, a finished run's, written by ``study --export DEST --weights``), as :func:`film_policy`
    does; return the mp4's path, the per-task success and the loaded policy
    (:class:`~tsac_lite.run.policy.LoadedPolicy`), or None if the study exported none."""
    from tsac_lite.run import policy

    exported = sorted((Path(study_dir) / benchmark / method).glob(f"seed*/{policy.POLICY_WEIGHTS_FILE}"))
    if not exported:
        return None
    return _film_published(exported[0].parent, out, camera=camera, size=size, steps=steps, fps=fps)


def solved_names(task_names: list[str], solved: np.ndarray) -> str:
    """'2 of 10 (reach-v3, drawer-close-v3)': how many tasks a filmed episode solved, and which."""
    names = [t for t, ok in zip(task_names, solved) if ok]
    return f"{len(names)} of {len(task_names)} ({', '.join(names) or 'none'})"
