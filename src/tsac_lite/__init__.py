"""tsac_lite: Task-Specific Action Correction (TSAC) and the multi-task SAC baselines on Meta-World v3.

Threads: a training alone on the machine keeps the threads it started with (torch's default, a thread per core),
and importing this package before torch loads sets ``GOMP_SPINCOUNT`` to :data:`SPIN_COUNT`, so that OpenMP's
threads keep spinning through the gaps that the environment steps leave between two updates (on MT10 ten steps, about
7 ms, longer than libgomp's default spin of about 3 ms, after which they sleep and must be woken), and sleep only
after about 0.3 s idle. It is left alone where the environment sets ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT``, or
where torch was imported first. The times are the development machine's (an Intel Xeon): the spin is a count of
checks, so how long it lasts follows the processor's speed, on AMD as on Intel; and only GNU OpenMP (libgomp, which
torch's Linux wheels load) reads the variable, so where torch brings another OpenMP it changes nothing. While
another training of this package runs, a run with ``torch_threads = 0`` takes one thread (``tsac_lite.run.threads``,
looked at every episode boundary), so that no thread of its own is left to spin;
a study's parallel workers take one thread each and let theirs sleep while they wait (``OMP_WAIT_POLICY=PASSIVE``,
and no spin count of this package's). ``benchmarks/throughput.py --only-threads`` measures each case.

ffmpeg: importing this package points mediapy, now or whenever it is first imported, at imageio-ffmpeg's binary
(:func:`use_bundled_ffmpeg`), so ``mediapy.read_video`` and ``write_video`` need no ffmpeg on ``PATH``.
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
