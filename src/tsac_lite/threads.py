"""How many CPU threads a training takes: the machine's cores when it trains alone, one when another training of this
package already runs on the same machine.

A lone run is fastest with torch's threads and OpenMP's own waiting (its threads spin briefly between parallel
regions, then sleep); two trainings that each bring a thread per core oversubscribe the cores, and their spinning
threads slow both many times over. So every training registers itself in :data:`REGISTRY` (a file named by its
process id, in the system's temporary folder) for as long as it trains, and a training that starts while another is
registered takes one thread. A run's thread count is chosen once, when it starts, and kept: the number of threads
changes the order of some floating-point reductions, so a run that changed it on the fly would compute what the
machine's load dictates.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

REGISTRY = Path(tempfile.gettempdir()) / "tsac_lite-trainings"
"""One empty file per training in progress on this machine, named by its process id."""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


def other_trainings(registry: Path | None = None) -> list[int]:
    """Process ids of the other trainings registered and still running (files left by dead processes are removed)."""
    registry = REGISTRY if registry is None else registry
    if not registry.is_dir():
        return []
    others = []
    for entry in registry.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        if _alive(int(entry.name)):
            others.append(int(entry.name))
        else:
            with contextlib.suppress(OSError):
                entry.unlink()
    return sorted(others)


def choose_threads(requested: int, cores: int | None = None, others: int = 0) -> int | None:
    """The torch thread count for a training: ``requested`` where it is set (> 0); otherwise None (torch's default,
    a thread per core) when no other training runs, and 1 when ``others`` do."""
    if requested > 0:
        return requested
    if cores is None:
        cores = os.cpu_count() or 1
    return 1 if others > 0 and cores > 1 else None


@contextlib.contextmanager
def training_slot(requested: int = 0, registry: Path | None = None) -> Iterator[int | None]:
    """Register this process as training for the duration of the block; yield the thread count it should set (None:
    leave torch's default). A registry that cannot be written (a read-only temporary folder) counts as empty."""
    registry = REGISTRY if registry is None else registry
    path = registry / str(os.getpid())
    try:
        registry.mkdir(parents=True, exist_ok=True)
        with contextlib.suppress(OSError):  # any user's trainings may register (sticky, like /tmp itself)
            registry.chmod(0o1777)
        path.touch()
        registered = True
    except OSError:
        registered = False
    # Registered first, counted second: of two trainings that start at the same moment each sees the other.
    threads = choose_threads(requested, others=len(other_trainings(registry)))
    try:
        yield threads
    finally:
        if registered:
            with contextlib.suppress(OSError):
                path.unlink()
