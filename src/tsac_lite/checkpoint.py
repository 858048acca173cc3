"""Run directories: config.json, metrics.csv and checkpoint.pt, each written so that a kill never corrupts them.

What is guaranteed, and how:

- Every file is written to a temporary file and renamed into place, so a kill or a failed write (a full disk) leaves
  the previous version whole; a failed write raises :class:`RunWriteError`, which says so.
- ``checkpoint.pt`` carries a format version and a SHA-256 of its content, and the one before it is kept as
  ``checkpoint.prev.pt``. :func:`find_checkpoint` loads the newest one whose checksum holds and says why it passed over
  another; a damaged checkpoint is never loaded as if whole.
- ``metrics.csv`` is appended row by row. A last row cut short (the process died while writing it) is left out by
  the readers, with a warning that names the file; a resume rewrites the file without it. A damaged row elsewhere is a
  :class:`MetricsError` that names the file and the line.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"
"""The checkpoint before the last one, kept so that a damaged last checkpoint costs one interval, not the run."""
CHECKPOINT_VERSION = 2
"""Version 2: a header line (magic, version, SHA-256 and length of the payload) before ``torch.save``'s bytes.
Version 1 (no header) is read too."""
_MAGIC = b"TSAC-LITE-CHECKPOINT"


class RunFileError(RuntimeError):
    """A run's file is damaged or could not be written. The message names the file and what to do."""


class CheckpointError(RunFileError):
    """No checkpoint of a run could be loaded whole."""


class MetricsError(RunFileError):
    """A row of metrics.csv other than the last is damaged."""


class RunWriteError(RunFileError):
    """A file of a run could not be written (a full disk, a lost mount); its previous version is intact."""


def _atomic_write(path: Path, write) -> None:
    """``write(tmp)``, then rename tmp to ``path``. On failure tmp is removed and ``path`` is left as it was."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        kept = f"the previous {path.name} is intact" if path.exists() else f"no earlier {path.name} existed"
        raise RunWriteError(f"could not write {path}: {err.strerror or err}; {kept}. Free space (or fix the "
                            "folder) and run again; a run resumes from its last checkpoint") from err


def save_json(path: Path, data: dict) -> None:
    _atomic_write(path, lambda p: p.write_text(json.dumps(data, indent=2) + "\n"))


def load_json(path: Path) -> dict:
    return json.loads(Path(path).read_text())


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` to ``path`` (format :data:`CHECKPOINT_VERSION`), keeping the one it replaces beside it as
    :data:`PREVIOUS_CHECKPOINT_FILE`. The new file is complete and on disk before anything is renamed, so a kill or a
    failed write at any point leaves at least one whole checkpoint."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(state, buffer)
    payload = buffer.getbuffer()
    header = b"%s %d sha256=%s bytes=%d\n" % (_MAGIC, CHECKPOINT_VERSION,
                                              hashlib.sha256(payload).hexdigest().encode(), len(payload))

    def write(tmp: Path) -> None:
        with tmp.open("wb") as f:
            f.write(header)
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            os.replace(path, path.with_name(PREVIOUS_CHECKPOINT_FILE))

    _atomic_write(path, write)


def load_checkpoint(path: Path) -> dict:
    """One checkpoint file, checked against its checksum; :class:`CheckpointError` if it is not whole."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path} cannot be read: {err.strerror or err}") from err
    if data.startswith(_MAGIC):
        end = data.find(b"\n")
        try:
            _, version, digest, length = data[:end].decode().split(" ")
            version, digest, length = int(version), digest.removeprefix("sha256="), int(length.removeprefix("bytes="))
        except ValueError:
            raise CheckpointError(f"{path} has a damaged header") from None
        if version > CHECKPOINT_VERSION:
            raise CheckpointError(f"{path} is format {version}, newer than this tsac_lite reads "
                                  f"({CHECKPOINT_VERSION}): upgrade tsac_lite")
        payload = memoryview(data)[end + 1:]
        if len(payload) != length:
            raise CheckpointError(f"{path} is cut short: {len(payload):,} of {length:,} bytes")
        if hashlib.sha256(payload).hexdigest() != digest:
            raise CheckpointError(f"{path} is damaged: its content does not match its checksum")
        source = io.BytesIO(payload)
    else:
        source = io.BytesIO(data)  # format 1: torch.save's bytes alone, no checksum
    try:
        # The file is one this package wrote: it holds numpy arrays and RNG states besides tensors.
        return torch.load(source, map_location="cpu", weights_only=False)
    except Exception as err:  # a torn format-1 file fails inside the unpickler, with any of several errors
        raise CheckpointError(f"{path} cannot be loaded ({type(err).__name__}: {err})") from None


def find_checkpoint(run_dir: str | Path) -> tuple[dict | None, Path | None, list[str]]:
    """The newest whole checkpoint of a run: ``(state, path, notes)``, with a note for each newer file passed over.

    ``(None, None, [])`` if the run has none yet. If checkpoints exist but none loads, :class:`CheckpointError`
    names each and why.
    """
    run_dir = Path(run_dir)
    candidates = [p for p in (run_dir / CHECKPOINT_FILE, run_dir / PREVIOUS_CHECKPOINT_FILE) if p.exists()]
    notes = []
    for path in candidates:
        try:
            return load_checkpoint(path), path, notes
        except CheckpointError as err:
            notes.append(str(err))
    if notes:
        raise CheckpointError("no checkpoint of the run can be loaded: " + "; ".join(notes) + ". Restore a copy of "
                              f"{run_dir}, or train it anew in another folder (its metrics.csv stays readable)")
    return None, None, []


class MetricsLog:
    """``metrics.csv``, one row per evaluation, appended and flushed row by row.

    The columns are fixed by the first row. ``truncate(env_steps)`` drops rows written after a checkpoint, so a resumed
    run does not repeat them.
    """

    def __init__(self, path: Path):
        self.path = Path(path)

    def rows(self) -> list[dict[str, str]]:
        """The complete rows. A last row cut short is left out with a :class:`TornRowWarning`."""
        rows, torn = self._read()
        if torn:
            warnings.warn(f"{self.path}: its last row is cut short (the run stopped while writing it) and is left "
                          "out; resuming the run rewrites the file without it", TornRowWarning, stacklevel=2)
        return rows

    def _read(self) -> tuple[list[dict[str, str]], bool]:
        """The complete rows and whether a last row cut short was left out."""
        if not self.path.exists():
            return [], False
        with self.path.open(newline="") as f:
            text = f.read()
        records = list(csv.reader(io.StringIO(text)))
        if not records:
            return [], False
        torn = not text.endswith("\n")  # every row the writer finishes ends with a line break
        if torn:
            records.pop()  # the header itself, if the cut came that early
        if not records:
            return [], torn
        header, body = records[0], records[1:]
        for line, record in enumerate(body, start=2):
            if len(record) != len(header):
                raise MetricsError(f"{self.path}, line {line}: {len(record)} fields where the header has "
                                   f"{len(header)}; the file was edited or damaged: restore it from a copy, or "
                                   "delete that line")
        return [dict(zip(header, record)) for record in body], torn

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists()
        if not new:
            with self.path.open(newline="") as f:
                header = next(csv.reader(f))
            if list(row) != header:
                raise ValueError(f"metrics row columns {sorted(set(row) ^ set(header))} differ from {self.path}'s")
        try:
            with self.path.open("a", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    writer.writeheader()
                writer.writerow({k: _fmt(v) for k, v in row.items()})
                f.flush()
        except OSError as err:
            raise RunWriteError(f"could not append to {self.path}: {err.strerror or err}; the rows before it are "
                                "intact (a row cut short is dropped on resume). Free space and resume the run") from err

    def truncate(self, env_steps: int) -> bool:
        """Keep the rows up to ``env_steps`` (and drop a last row cut short); return whether one was cut short."""
        rows, torn = self._read()
        rows = [r for r in rows if int(r["env_steps"]) <= env_steps]
        if not self.path.exists():
            return False

        def write(p: Path) -> None:
            with p.open("w", newline="") as f:
                if rows:
                    writer = csv.DictWriter(f, fieldnames=list(rows[0]))
                    writer.writeheader()
                    writer.writerows(rows)

        _atomic_write(self.path, write)
        if not rows:
            self.path.unlink()
        return torn


class TornRowWarning(UserWarning):
    """metrics.csv ends in a row cut short; the readers leave it out."""


def _fmt(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return v


def load_metrics(run_dir: str | Path) -> dict[str, np.ndarray]:
    """A run's metrics.csv as one float array per column (empty cells become NaN)."""
    rows = MetricsLog(Path(run_dir) / METRICS_FILE).rows()
    if not rows:
        raise FileNotFoundError(f"no metrics rows in {Path(run_dir) / METRICS_FILE}")
    return {k: np.array([float(r[k]) if r[k] != "" else np.nan for r in rows]) for k in rows[0]}


@dataclass(frozen=True)
class StudyRun:
    """Where one run of a study lives: ``<benchmark>/<method>/seed<k>/`` under the study folder."""

    benchmark: str
    method: str
    seed: int
    path: Path


def run_path(benchmark: str, method: str, seed: int) -> Path:
    """A run's folder within a study folder."""
    return Path(benchmark) / method / f"seed{seed}"


def study_runs(folder: str | Path, holding: str = CONFIG_FILE) -> list[StudyRun]:
    """The runs of a study folder (or its export) whose folder holds the file ``holding``, sorted by path."""
    runs = []
    for path in sorted(Path(folder).glob(f"*/*/seed*/{holding}")):
        run_dir = path.parent
        seed = run_dir.name.removeprefix("seed")
        if seed.isdigit():
            runs.append(StudyRun(run_dir.parent.parent.name, run_dir.parent.name, int(seed), run_dir))
    return runs
