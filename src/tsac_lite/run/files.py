"""How a run's and a study's files are written and read: each written whole or not at all, each read only if it is a
regular file.

- Every file is written to a temporary file and renamed into place (:func:`atomic_write`), so a kill or a failed
  write (a full disk) leaves the previous version whole; a failed write raises :class:`RunWriteError`, which says so.
- Only a regular file is read (:func:`read_regular_file`): not a device or a pipe, and not more than its size when it
  was opened. A JSON file (:func:`load_json`) is read up to :data:`JSON_FILE_LIMIT`.
- An error quotes a value read from a file shortened (:func:`quoted`).
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
from pathlib import Path
from typing import Any


class RunFileError(RuntimeError):
    """A run's file is damaged or could not be written. The message names the file and what to do."""


class RunWriteError(RunFileError):
    """A file of a run could not be written (a full disk, a lost mount); its previous version is intact."""


def atomic_write(path: Path, write) -> None:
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
    atomic_write(path, lambda p: p.write_text(json.dumps(data, indent=2) + "\n"))


JSON_FILE_LIMIT = 64 * 2**20
"""The largest JSON file of a run or a study that is read (64 MiB; a study's metadata is kilobytes)."""


def read_regular_file(path: Path, limit: int | None = None) -> bytes:
    """The bytes of ``path``, which must be a regular file (a link to one is followed): at most the size it has when
    opened, and a RunFileError if that is over ``limit``. A device, a pipe or a folder is a RunFileError, read
    nothing from (a pipe is opened without waiting for a writer)."""
    with open_regular(path) as (f, size):
        if limit is not None and size > limit:
            raise RunFileError(f"{path} is {size:,} bytes, more than the {limit:,} such a file may be")
        return f.read(size)


@contextlib.contextmanager
def open_regular(path: Path):
    """``(file, size)`` of ``path`` opened for reading, if it is a regular file; a RunFileError if not."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    with os.fdopen(fd, "rb") as f:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise RunFileError(f"{path} is not a regular file (a device, a pipe or a folder) and is not read")
        yield f, info.st_size


def load_json(path: Path) -> Any:
    """A JSON file of a run or a study (:func:`read_regular_file`, up to :data:`JSON_FILE_LIMIT`). A file that is not
    JSON is a ValueError (json's), one nested too deeply to parse a RunFileError naming the file."""
    text = read_regular_file(Path(path), JSON_FILE_LIMIT).decode("utf-8", errors="strict")
    try:
        return json.loads(text)
    except RecursionError:
        raise RunFileError(f"{path} is nested too deeply to be read as JSON") from None


def quoted(value: Any, limit: int = 60, *, raw: bool = False) -> str:
    """``value`` as its repr (a string as itself where ``raw``), shortened to about ``limit`` characters: how an error
    quotes a value read from a file."""
    text = value if raw else repr(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text):,} characters)"
