"""How many CPU threads a training takes: the threads it started with when it trains alone, one while another
training of this package runs on the same machine.

A lone run is fastest with torch's threads, spinning through the gaps between parallel regions (the spin count that
importing :mod:`tsac_lite` sets, :data:`tsac_lite.SPIN_COUNT`); two trainings that each bring a thread per core
oversubscribe the cores, and the one that started first keeps both while the other starves. So every training registers
itself in :data:`REGISTRY` (a file named by its process id, in the system's temporary folder) for as long as it trains,
and looks again at every episode boundary where all tasks' episodes end: while another training is registered it takes
one thread, when it is alone again it goes back to the threads it started with, and a thread left idle sleeps once its
spin is over. A run whose thread count is set (``torch_threads``, or a study's worker, its share of the cores) keeps
it. The number of threads changes the order of some floating-point reductions (TSAC on CARE's parameters differ in
the seventh digit after updates on 1 and on 2 threads, on the development machine, an Intel Xeon), so a run whose
count follows the machine's load is reproducible to that precision only; set ``torch_threads`` to pin it. Nothing
here depends on the processor's make: the registry and the thread counts hold on AMD as on Intel.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import torch

import tsac_lite

REGISTRY = Path(tempfile.gettempdir()) / "tsac_lite-trainings"
"""One empty file per training in progress on this machine, named by its process id."""


def sleeping_workers() -> dict[str, str]:
    """The OpenMP settings for a study's parallel workers, which share the cores at one thread each: their threads
    sleep while they wait for work (``OMP_WAIT_POLICY=PASSIVE`` unless the environment sets a policy), so that a
    worker between two parallel regions never holds a core another needs. A ``GOMP_SPINCOUNT`` that this package
    set (:data:`tsac_lite.SPIN_COUNT`) becomes 0, since libgomp puts a spin count before the policy."""
    settings = {"OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE")}
    if os.environ.get("GOMP_SPINCOUNT") == tsac_lite.SPIN_COUNT:
        settings["GOMP_SPINCOUNT"] = "0"
    return settings


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (a process of another user counts)."""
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
        if process_alive(int(entry.name)):
            others.append(int(entry.name))
        else:
            with contextlib.suppress(OSError):
                entry.unlink()
    return sorted(others)


def choose_threads(requested: int, base: int, others: int) -> int:
    """The torch thread count for a training now: ``requested`` where it is set (> 0); otherwise ``base`` (the
    threads it started with) when no other training runs, and 1 when ``others`` do."""
    if requested > 0:
        return requested
    return 1 if others > 0 else base


class TrainingSlot:
    """This process's registration as a training, and the thread count that goes with it (:func:`training_slot`)."""

    def __init__(self, requested: int, registry: Path):
        self.requested, self.registry = requested, registry
        self.base = torch.get_num_threads()
        """The threads the process had when the run started: what a run alone goes back to."""

    def threads(self) -> int:
        """The thread count due now, given the other trainings registered at this moment."""
        others = len(other_trainings(self.registry)) if self.requested <= 0 else 0
        return choose_threads(self.requested, self.base, others)

    def apply(self) -> int:
        """Set torch's thread count to :meth:`threads` (where it differs); return it."""
        count = self.threads()
        if torch.get_num_threads() != count:
            torch.set_num_threads(count)
        return count


@contextlib.contextmanager
def training_slot(requested: int = 0, registry: Path | None = None) -> Iterator[TrainingSlot]:
    """Register this process as training for the duration of the block and set torch's threads as due
    (:meth:`TrainingSlot.apply`); torch's thread count is put back when the block ends. A registry that cannot be
    written (a read-only temporary folder) counts as empty."""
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
    slot = TrainingSlot(requested, registry)
    try:
        slot.apply()
        yield slot
    finally:
        if torch.get_num_threads() != slot.base:
            torch.set_num_threads(slot.base)
        if registered:
            with contextlib.suppress(OSError):
                path.unlink()
