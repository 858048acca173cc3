"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3.

The method is that of "Efficient Multi-Task Reinforcement Learning via Task-Specific Action Correction" (Feng et al.,
2024, arXiv:2404.05950). Three sub-packages, each importing only itself and those before it (``docs/layout.md``):

- ``tsac_lite.algos``: the algorithms (SP and ACP, dense and sparse critics, editing functions, the Lagrange
  multiplier; MT-SAC, CARE, Soft Modularization, PCGrad) and their settings;
- ``tsac_lite.run``: one training run (envs, replay, the loop, evaluation, checkpoints, published policies);
- ``tsac_lite.experiments``: studies of many runs and what is read from them (the paper's tables, plots, videos).

``python -m tsac_lite`` is the command line (``tsac_lite.cli``).

Importing the package does two things before anything else loads:

- where torch is not yet imported and neither ``OMP_WAIT_POLICY`` nor ``GOMP_SPINCOUNT`` is set, it sets
  ``GOMP_SPINCOUNT`` to :data:`SPIN_COUNT`, so that GNU OpenMP's threads keep spinning through the gaps the
  environment steps leave between two updates instead of sleeping (how many threads a run takes is
  ``tsac_lite.run.threads``; the measurements behind the count are in ``docs/benchmarks.md``, "Thread policy");
- it points mediapy, now or whenever it is first imported, at imageio-ffmpeg's binary (:func:`use_bundled_ffmpeg`),
  so ``mediapy.read_video`` and ``write_video`` need no ffmpeg on ``PATH``.
"""

import os
import sys

__version__ = "0.1.0"

SPIN_COUNT = "30000000"
"""The ``GOMP_SPINCOUNT`` this package sets: how many times an idle OpenMP thread checks for work before it sleeps
(about 300 ms by libgomp's estimate of 100,000 checks a millisecond; its default when no policy is set is 300,000)."""


def _spin_through_gaps() -> None:
    if "torch" in sys.modules or "OMP_WAIT_POLICY" in os.environ or "GOMP_SPINCOUNT" in os.environ:
        return
    os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT  # libgomp reads it once, when torch loads it


_spin_through_gaps()


def use_bundled_ffmpeg() -> None:
    """Point mediapy at imageio-ffmpeg's ffmpeg binary (found once per process); raise a RuntimeError if it has none."""
    import mediapy

    _set_bundled_ffmpeg(mediapy)


def _set_bundled_ffmpeg(mediapy) -> None:
    import imageio_ffmpeg

    mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())


def _set_bundled_ffmpeg_if_any(mediapy) -> None:
    try:
        _set_bundled_ffmpeg(mediapy)
    except (ImportError, RuntimeError):  # no imageio-ffmpeg, or no binary for this platform: mediapy looks on PATH
        pass


class _BundledFfmpegOnImport:
    """A ``sys.meta_path`` finder that finds nothing itself: it has mediapy's loader, once mediapy has run, point
    it at imageio-ffmpeg's binary, then leaves ``sys.meta_path``. Importing mediapy (~1 s) stays the caller's choice."""

    @classmethod
    def find_spec(cls, name, path=None, target=None):
        if name != "mediapy":
            return None
        if cls in sys.meta_path:
            sys.meta_path.remove(cls)
        import importlib.util

        spec = importlib.util.find_spec(name)  # from the finders after this one
        exec_module = getattr(spec and spec.loader, "exec_module", None)
        if exec_module is not None:
            def exec_then_set_ffmpeg(module):
                exec_module(module)
                _set_bundled_ffmpeg_if_any(module)

            spec.loader.exec_module = exec_then_set_ffmpeg
        return spec


if "mediapy" in sys.modules:
    _set_bundled_ffmpeg_if_any(sys.modules["mediapy"])
elif _BundledFfmpegOnImport not in sys.meta_path:
    sys.meta_path.insert(0, _BundledFfmpegOnImport)
