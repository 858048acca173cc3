"""Meta-World's goal draws, kept on disk for the processes of a test session.

Each time Meta-World builds a benchmark (``MT1(name, seed=s)``, ``MT10(seed=s)``, ``MT50(seed=s)``) it builds every
task's env once more and resets it 50 times to draw that task's goals: 14-16 s for MT10 on the development machine
beside two training runs, most of what building MT10's envs costs. The draw depends only on the benchmark, the seed and
Meta-World's version, so the tests draw each once and load it afterwards, in the test process (conftest) and in every
Python process the tests start (``sitecustomize``). An unseeded draw is random and is never reused.
"""

import functools
import importlib.metadata
import os
import pickle
from pathlib import Path

FOLDER_VARIABLE = "TSAC_LITE_TEST_GOAL_DRAWS"
"""Environment variable naming the folder where the draws are kept; conftest sets it for the session's processes."""

BENCHMARKS = ("MT1", "MT10", "MT50")


def keep_draws(metaworld, folder: str | os.PathLike) -> None:
    """Replace the ``metaworld`` module's benchmark classes with builders that keep their draws in ``folder``."""
    kept = Path(folder) / f"metaworld-{importlib.metadata.version('metaworld')}"
    for name in BENCHMARKS:
        build = getattr(metaworld, name)
        if not getattr(build, "keeps_draws", False):
            setattr(metaworld, name, _keeping(build, name, kept))


def _keeping(build, name: str, folder: Path):
    made = {}

    @functools.wraps(build)
    def built(*args, seed=None):
        if seed is None:
            return build(*args)
        key = "-".join(str(part) for part in (name, *args, seed))
        if key not in made:
            made[key] = _load(build, folder / f"{key}.pickle")
            if made[key] is None:
                made[key] = build(*args, seed=seed)
                _store(made[key], folder / f"{key}.pickle")
        return made[key]

    built.keeps_draws = True
    return built


def _load(cls, path: Path):
    """The benchmark stored at ``path``: an instance of ``cls`` given the stored attributes, not built again."""
    try:
        attributes = pickle.loads(path.read_bytes())
    except FileNotFoundError:
        return None
    except (EOFError, pickle.UnpicklingError, AttributeError, ImportError):
        return None  # a file left unreadable: drawn again and written over
    benchmark = cls.__new__(cls)
    vars(benchmark).update(attributes)
    return benchmark


def _store(benchmark, path: Path) -> None:
    """Its attributes (the task classes by reference, the tasks with their goals), not the object: the class it is an
    instance of is replaced in the module by its builder."""
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_suffix(f".{os.getpid()}.part")
    part.write_bytes(pickle.dumps(vars(benchmark)))
    os.replace(part, path)  # whole or absent, whichever process writes it first
