"""``metrics.csv``: one row per evaluation, appended row by row and read back.

A last row cut short (the process died while writing it) is left out by the readers, with a
:class:`TornRowWarning` that names the file; a resume rewrites the file without it (:meth:`MetricsLog.truncate`). A
damaged row elsewhere, or a cell that is not a number, is a :class:`MetricsError` that names the file and the line.
``docs/metrics.md`` lists the columns.
"""

from __future__ import annotations

import csv
import io
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from tsac_lite.run.files import RunFileError, RunWriteError, atomic_write, quoted

METRICS_FILE = "metrics.csv"


class MetricsError(RunFileError):
    """A row of metrics.csv other than the last is damaged, or a row to add has other columns than the file."""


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
        if torn and len(records) > 1 and len(records[-1]) == len(records[0]) and _bad_cell(records[-1]) is None:
            torn = False  # a whole row that lacks only its line break (one cut inside its last number looks the same)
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
            bad = _bad_cell(record, header)
            if bad is not None:
                raise MetricsError(f"{self.path}, line {line}: {bad}; the file was edited or damaged: restore it "
                                   "from a copy, or delete that line")
        return [dict(zip(header, record)) for record in body], torn

    def append(self, row: dict[str, Any]) -> None:
        new = not self.path.exists()
        if not new:
            with self.path.open(newline="") as f:
                header = next(csv.reader(f))
            if list(row) != header:
                raise MetricsError(f"a metrics row with the columns {list(row)} cannot be added to {self.path}, "
                                   f"whose columns are {header}")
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

        atomic_write(self.path, write)
        if not rows:
            self.path.unlink()
        return torn


def _bad_cell(record: list[str], header: list[str] | None = None) -> str | None:
    """What is wrong with a metrics row's cells, or None: every cell is a number or empty (NaN), and ``env_steps``
    (the first column) a whole number of steps."""
    for i, cell in enumerate(record):
        column = header[i] if header is not None else f"column {i + 1}"
        if i == 0 and (header is None or column == "env_steps"):
            if not (cell.isascii() and cell.isdigit()):
                return f"{column} is {quoted(cell)}, not a whole number of steps"
            continue
        if cell != "":
            try:
                float(cell)
            except ValueError:
                return f"{column} is {quoted(cell)}, not a number"
    return None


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
