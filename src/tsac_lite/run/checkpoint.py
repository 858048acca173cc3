"""Checkpoints: a run's whole state in ``checkpoint.pt``, checksummed, versioned, and read without running code
from it.

What is guaranteed, and how:

- ``checkpoint.pt`` carries a format version and a SHA-256 of its content, and the one before it is kept as
  ``checkpoint.prev.pt``. Each is written whole or not at all (``tsac_lite.run.files``). :func:`find_checkpoint`
  loads the newest one whose checksum holds and says why it passed over another; a damaged checkpoint is never loaded
  as if whole.
- Loading a checkpoint runs no code from the file. It is read by torch's safe loader (``weights_only=True``), which
  builds tensors, numbers, strings, lists and dicts and refuses everything else; numpy arrays and scalars are stored as
  tensors. Files of formats 1 and 2, which hold numpy arrays as numpy pickles them, are read through an allow-list of
  numpy's array and dtype types. Meta-World's task descriptions inside the env states are pickles that Meta-World
  unpickles on its next reset; each is read without building anything, checked to be what Meta-World writes (its
  keys, the task's own env class, a float64 goal vector of the task's length) and pickled anew from those values
  before the checkpoint is returned. A file that holds anything else is a :class:`CheckpointError`, unloaded.
- Only a regular file is read (not a device or a pipe), and a checkpoint's length is checked against its header
  before its payload is read.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import io
import os
import pickle
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tsac_lite.run.files import RunFileError, atomic_write, open_regular, quoted

CHECKPOINT_FILE = "checkpoint.pt"
PREVIOUS_CHECKPOINT_FILE = "checkpoint.prev.pt"
"""The checkpoint before the last one, kept so that a damaged last checkpoint costs one interval, not the run."""
CHECKPOINT_VERSION = 3
"""Version 3: a header line (magic, version, SHA-256 and length of the payload) before ``torch.save``'s bytes, which
hold no numpy object (arrays and scalars are stored as tagged tensors). Read too: version 2 (the same header, numpy
arrays pickled by numpy) and version 1 (version 2's payload without the header)."""
_MAGIC = b"TSAC-LITE-CHECKPOINT"
ENV_STATE_KEYS = ("env_rng", "eval_env_rng")
"""The keys of a run's checkpoint that hold Meta-World env states, whose task descriptions are pickles."""


class CheckpointError(RunFileError):
    """No checkpoint of a run could be loaded whole."""


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` to ``path`` (format :data:`CHECKPOINT_VERSION`), keeping the one it replaces beside it as
    :data:`PREVIOUS_CHECKPOINT_FILE`. The new file is complete and on disk before anything is renamed, so a kill or a
    failed write at any point leaves at least one whole checkpoint."""
    path = Path(path)
    buffer = io.BytesIO()
    torch.save(_storable(state, "state"), buffer)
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

    atomic_write(path, write)


def load_checkpoint(path: Path) -> dict:
    """One checkpoint file, checked against its checksum and read without running code from it;
    :class:`CheckpointError` if it is not whole or holds anything a checkpoint of this package never holds."""
    path = Path(path)
    try:
        with open_regular(path) as (f, size):
            head = f.read(min(size, 512))
            if head.startswith(_MAGIC):
                version, length, digest, start = _header(head, path)
                if size - start != length:
                    if size - start < length:
                        raise CheckpointError(f"{path} is cut short: {size - start:,} of {length:,} bytes")
                    raise CheckpointError(f"{path} is damaged: it holds {size - start:,} bytes after its header, "
                                          f"which says {length:,}")
                f.seek(start)
                payload = f.read(length)
                if hashlib.sha256(payload).hexdigest() != digest:
                    raise CheckpointError(f"{path} is damaged: its content does not match its checksum")
                source = io.BytesIO(payload)
            else:  # format 1: torch.save's bytes alone, no checksum
                version, source = 1, io.BytesIO(head + f.read(size - len(head)))
    except (OSError, RunFileError) as err:
        if isinstance(err, CheckpointError):
            raise
        raise CheckpointError(f"{path} cannot be read: {getattr(err, 'strerror', None) or err}") from None
    allowed = [] if version >= 3 else _numpy_pickle_globals()
    try:
        with torch.serialization.safe_globals(allowed):
            state = torch.load(source, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        refused = _refusal(str(err))
        if refused is None:
            raise CheckpointError(f"{path} cannot be loaded (UnpicklingError: {err})") from None
        raise CheckpointError(f"{path} is refused, unloaded: it holds what torch's safe loader does not build "
                              f"({refused}). A tsac_lite checkpoint holds tensors, numbers, strings, lists and dicts "
                              "(and, before format 3, numpy arrays); unpickling anything else could run code. Do "
                              "not load this file by other means unless you know who wrote it") from None
    except Exception as err:  # a torn format-1 file fails inside the loader, with any of several errors
        raise CheckpointError(f"{path} cannot be loaded ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{path} is not a checkpoint: it holds a {type(state).__name__}, not a dict")
    if version >= 3:
        try:
            state = _from_storable(state)
        except (KeyError, TypeError, AttributeError) as err:
            raise CheckpointError(f"{path} is damaged: a stored numpy value cannot be read back ({err})") from None
    _check_env_tasks(state, path)
    return state


def _header(head: bytes, path: Path) -> tuple[int, int, str, int]:
    """``(version, payload length, SHA-256, offset of the payload)`` from a checkpoint's header line."""
    end = head.find(b"\n")
    try:
        magic, version, digest, length = head[:end].decode("ascii").split(" ")
        version, length = int(version), int(length.removeprefix("bytes="))
        if end < 0 or magic != _MAGIC.decode() or not digest.startswith("sha256=") or length < 0:
            raise ValueError
    except ValueError:
        raise CheckpointError(f"{path} has a damaged header") from None
    if version > CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} is format {version}, newer than this tsac_lite reads "
                              f"({CHECKPOINT_VERSION}): upgrade tsac_lite")
    if version < 2:
        raise CheckpointError(f"{path} has a damaged header: it says format {version}, and only formats 2 and up "
                              "have a header")
    return version, length, digest.removeprefix("sha256="), end + 1


# --- what a checkpoint may hold --------------------------------------------------------------------------------------

_NUMPY_TAG = "__numpy__"
"""In a format-3 checkpoint, ``{_NUMPY_TAG: 'array' | 'scalar', 'data': tensor}`` stands for a numpy array or scalar
of the tensor's dtype."""
_NUMPY_ARRAY_MODULES = ("numpy.core.multiarray", "numpy._core.multiarray")
"""Where numpy 1 and numpy 2 pickle their array constructor from."""
_LEAF_TYPES = (bool, int, float, complex, str, bytes, type(None), torch.dtype, torch.device)
"""What a checkpoint holds besides tensors and containers: the values torch's safe loader builds."""


def _storable(value, where: str):
    """``value`` with every numpy array and scalar in it replaced by a tagged tensor (see :data:`_NUMPY_TAG`).

    Dicts, lists and tuples are rebuilt only where something inside them changed, so a module's state dict keeps its
    type and metadata. Anything the safe loader would refuse is a TypeError that names where it is in the state.
    """
    if type(value) in (torch.Tensor, torch.nn.Parameter) or type(value) in _LEAF_TYPES:
        return value
    if isinstance(value, (np.ndarray, np.generic)):
        return _tagged_tensor(value, where)
    if type(value) in (dict, OrderedDict):
        changed = {}
        for key, item in value.items():
            if type(key) not in (str, int):
                raise TypeError(f"checkpoint {where} has the key {key!r}, a {type(key).__qualname__}: keys are "
                                "str or int")
            stored = _storable(item, f"{where}[{key!r}]")
            if stored is not item:
                changed[key] = stored
        if not changed:
            return value
        copy = value.copy()
        copy.update(changed)
        return copy
    if type(value) in (list, tuple, torch.Size):
        items = [_storable(item, f"{where}[{i}]") for i, item in enumerate(value)]
        return value if all(a is b for a, b in zip(items, value)) else type(value)(items)
    raise TypeError(f"checkpoint {where} is a {type(value).__module__}.{type(value).__qualname__}, which torch's safe "
                    "loader does not build: store it as tensors, numbers, strings, lists and dicts")


def _tagged_tensor(value: np.ndarray | np.generic, where: str) -> dict:
    """A numpy array or scalar as a tagged tensor of its dtype (in the machine's byte order), sharing its memory where
    it is contiguous and writable."""
    array = np.asarray(value)
    if array.dtype.kind not in "biufc":
        raise TypeError(f"checkpoint {where} is a numpy value of dtype {array.dtype}: only booleans and numbers are "
                        "stored")
    if not array.dtype.isnative:
        array = array.astype(array.dtype.newbyteorder("="))
    if not (array.flags.c_contiguous and array.flags.writeable):
        array = np.array(array, order="C")
    try:
        tensor = torch.from_numpy(array)
    except TypeError as err:
        raise TypeError(f"checkpoint {where}: numpy dtype {array.dtype} has no torch dtype ({err})") from None
    return {_NUMPY_TAG: "scalar" if isinstance(value, np.generic) else "array", "data": tensor}


def _from_storable(value):
    """The inverse of :func:`_storable`: each tagged tensor back as the numpy array or scalar it stands for."""
    if type(value) in (dict, OrderedDict):
        if _NUMPY_TAG in value:
            kind, array = value[_NUMPY_TAG], value["data"].numpy()
            if kind not in ("array", "scalar"):
                raise TypeError(f"{_NUMPY_TAG} is {kind!r}, not 'array' or 'scalar'")
            return array[()] if kind == "scalar" else array
        changed = {key: restored for key, item in value.items() if (restored := _from_storable(item)) is not item}
        if not changed:
            return value
        copy = value.copy()
        copy.update(changed)
        return copy
    if type(value) in (list, tuple):
        items = [_from_storable(item) for item in value]
        return value if all(a is b for a, b in zip(items, value)) else type(value)(items)
    return value


def _numpy_pickle_globals() -> list:
    """What formats 1 and 2 hold besides what the safe loader builds: numpy arrays and their dtypes, as numpy pickles
    them (numpy 1 and 2 name the array constructor's module differently)."""
    reconstruct = np.empty(0).__reduce__()[0]
    dtypes = {type(np.dtype(code)) for code in "?bhilqBHILQefdFD"}
    names = (f"{module}._reconstruct" for module in _NUMPY_ARRAY_MODULES)
    return [np.ndarray, np.dtype, *dtypes, *((reconstruct, name) for name in names)]


def _refusal(message: str) -> str | None:
    """What torch's safe loader refused, from its error message; None if the error is not a refusal."""
    found = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\s+Please use|\n\s*\n|$)", message, re.S)
    return None if found is None else " ".join(found.group(1).split()).rstrip(".")


class _EnvClassName:
    """Stands for a Meta-World env class while a task description is read: calling it or building on it fails."""

    __slots__ = ("name",)

    def __init__(self, name: str):
        self.name = name

    def __call__(self, *args, **kwargs):
        raise pickle.UnpicklingError(f"it calls {self.name}, where a task description only names its env class")

    def __setstate__(self, state):
        raise pickle.UnpicklingError(f"it builds on {self.name}, where a task description only names its env class")


class _Recorded:
    """What a task description's pickle asked numpy to build, recorded instead of built: the call's arguments and the
    state it then set. Nothing of numpy runs while a description is read; :func:`_float64_vector` reads the record."""

    __slots__ = ("kind", "args", "state")

    def __init__(self, kind: str, args: tuple):
        self.kind, self.args, self.state = kind, args, None

    def __setstate__(self, state):
        if self.state is not None:
            raise pickle.UnpicklingError(f"it sets the state of a numpy {self.kind} twice")
        self.state = state


class _Constructor:
    """Stands for one of numpy's constructors in a task description: a call is recorded (:class:`_Recorded`)."""

    __slots__ = ("kind",)

    def __init__(self, kind: str):
        self.kind = kind

    def __call__(self, *args):
        return _Recorded(self.kind, args)

    def __setstate__(self, state):
        raise pickle.UnpicklingError(f"it builds on numpy's {self.kind} constructor")


_NDARRAY = object()
"""Stands for ``numpy.ndarray``, which a description's pickle names as the first argument of ``_reconstruct``."""


class _TaskDataReader(pickle.Unpickler):
    """Reads a Meta-World task description without building anything but dicts, strings, numbers and records: numpy's
    array and dtype constructors become :class:`_Constructor` records, an env class an :class:`_EnvClassName`."""

    _NAMES = {**{(module, "_reconstruct"): "array" for module in _NUMPY_ARRAY_MODULES},
              **{(module, "_frombuffer"): "buffer" for module in ("numpy.core.numeric", "numpy._core.numeric")},
              ("numpy", "dtype"): "dtype"}

    def find_class(self, module: str, name: str):
        if (module, name) == ("numpy", "ndarray"):
            return _NDARRAY
        if (module, name) in self._NAMES:
            return _Constructor(self._NAMES[module, name])
        if module.startswith("metaworld.envs.") and name.isidentifier():
            return _EnvClassName(f"{module}.{name}")
        named = quoted(f"{module}.{name}", raw=True)
        raise pickle.UnpicklingError(f"it names {named}, which a task description never holds")

    def persistent_load(self, pid):
        raise pickle.UnpicklingError("it holds a persistent reference, which a task description never holds")


TASK_DESCRIPTION_KEYS = ("rand_vec", "env_cls", "partially_observable")
"""What Meta-World's multi-task benchmarks write into a task description, in the order they write it: the goal and
initial positions (a float64 vector), the env class, and ``partially_observable`` (False: the goal is observed)."""


def _float64_vector(record: Any) -> np.ndarray:
    """The 1-d float64 array a description's pickle describes, as numpy (protocols 2-4: ``_reconstruct`` and a state;
    protocol 5: ``_frombuffer``) writes one, built anew from its bytes; an UnpicklingError for anything else."""
    def dtype_order(dtype: Any) -> str:
        if not (isinstance(dtype, _Recorded) and dtype.kind == "dtype" and dtype.args == ("f8", False, True)
                and isinstance(dtype.state, tuple) and len(dtype.state) == 8 and dtype.state[0] == 3
                and dtype.state[1] in ("<", ">") and dtype.state[2:] == (None, None, None, -1, -1, 0)):
            raise pickle.UnpicklingError("its rand_vec is not of dtype float64")
        return dtype.state[1]

    if not isinstance(record, _Recorded) or record.kind not in ("array", "buffer"):
        raise pickle.UnpicklingError(f"its rand_vec is {quoted(type(record).__name__, raw=True)}, not a numpy array")
    if record.kind == "array":
        state = record.state
        if record.args != (_NDARRAY, (0,), b"b") or not (isinstance(state, tuple) and len(state) == 5
                                                          and state[0] == 1 and state[3] is False):
            raise pickle.UnpicklingError("its rand_vec is not a numpy array as numpy pickles one")
        shape, order, data = state[1], dtype_order(state[2]), state[4]
    else:
        if record.state is not None or len(record.args) != 4 or record.args[3] not in ("C", "F"):
            raise pickle.UnpicklingError("its rand_vec is not a numpy array as numpy pickles one")
        data, order, shape = record.args[0], dtype_order(record.args[1]), record.args[2]
    if not (isinstance(shape, tuple) and len(shape) == 1 and type(shape[0]) is int and 0 <= shape[0] <= 64):
        raise pickle.UnpicklingError(f"its rand_vec has the shape {quoted(shape)}, not that of a vector")
    if not isinstance(data, (bytes, bytearray)) or len(data) != 8 * shape[0]:
        raise pickle.UnpicklingError(f"its rand_vec's data is not {shape[0]} float64 values")
    return np.frombuffer(bytes(data), dtype=np.dtype(f"{order}f8")).astype(np.float64)


@functools.cache
def _rand_vec_size(env_cls: type) -> int:
    """The length of the goal vector an env class draws: its random reset space's (built once per class)."""
    env = env_cls()
    try:
        return int(env._random_reset_space.shape[0])
    finally:
        env.close()


def checked_task_description(env_name: Any, data: Any) -> str:
    """A Meta-World task description (base64 of a pickle, as an env state holds it) checked and written anew.

    It must hold exactly what Meta-World's multi-task benchmarks write (:data:`TASK_DESCRIPTION_KEYS`): the env class
    Meta-World has for ``env_name``, ``partially_observable`` False, and ``rand_vec`` a float64 vector of the length
    that class draws. The description returned is pickled here from those checked values, so what Meta-World
    unpickles on its next reset is this package's pickle, not the file's. Anything else is an UnpicklingError."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # here: reading a checkpoint without env states needs none

    if not isinstance(env_name, str) or env_name not in ALL_V3_ENVIRONMENTS:
        raise pickle.UnpicklingError(f"its task {quoted(env_name)} is not a Meta-World v3 task")
    if not isinstance(data, str) or len(data) > 4096:
        raise pickle.UnpicklingError("its data is not a short base64 string")
    try:
        raw = base64.b64decode(data, validate=True)
    except ValueError:
        raise pickle.UnpicklingError("its data is not base64") from None
    try:
        description = _TaskDataReader(io.BytesIO(raw)).load()
    except pickle.UnpicklingError:
        raise
    except Exception as err:  # a pickle cut short or malformed fails inside the unpickler, with any of several errors
        why = quoted(str(err), raw=True)
        raise pickle.UnpicklingError(f"its data is not a pickle ({type(err).__name__}: {why})") from None
    if not isinstance(description, dict):
        raise pickle.UnpicklingError(f"it is a {quoted(type(description).__name__, raw=True)}, not a dict")
    if list(description) != list(TASK_DESCRIPTION_KEYS):
        keys = quoted(", ".join(quoted(k, 30) for k in description), 200, raw=True)
        raise pickle.UnpicklingError(f"it holds the keys [{keys}], where "
                                     f"Meta-World writes {list(TASK_DESCRIPTION_KEYS)}")
    env_cls = ALL_V3_ENVIRONMENTS[env_name]
    own = f"{env_cls.__module__}.{env_cls.__qualname__}"
    named = description["env_cls"]
    if not isinstance(named, _EnvClassName) or named.name != own:
        given = named.name if isinstance(named, _EnvClassName) else type(named).__name__
        raise pickle.UnpicklingError(f"its env class is {quoted(given, raw=True)}, where Meta-World's {env_name} is "
                                     f"{own}")
    if description["partially_observable"] is not False:
        raise pickle.UnpicklingError(f"its partially_observable is {quoted(description['partially_observable'])}, "
                                     "where Meta-World's multi-task benchmarks write False")
    rand_vec = _float64_vector(description["rand_vec"])
    if rand_vec.shape != (_rand_vec_size(env_cls),):
        raise pickle.UnpicklingError(f"its rand_vec holds {rand_vec.size} values, where {env_name} draws "
                                     f"{_rand_vec_size(env_cls)}")
    if not np.all(np.isfinite(rand_vec)):
        raise pickle.UnpicklingError("its rand_vec is not finite")
    rebuilt = {"rand_vec": rand_vec, "env_cls": env_cls, "partially_observable": False}
    return base64.b64encode(pickle.dumps(rebuilt, protocol=4)).decode("ascii")


def _check_env_tasks(state: dict, path: Path) -> None:
    """Check every task description in the checkpoint's env states and put the one written anew in its place
    (:func:`checked_task_description`); a CheckpointError naming the env and the task for any that fails.

    Meta-World restores an env's tasks from ``{"env_name": ..., "data": base64 of a pickle}`` and unpickles the data
    when it next sets a task; every such entry of every env state is checked here, in the layout Meta-World reads.
    """
    for key in ENV_STATE_KEYS:
        if key not in state:
            continue
        envs = state[key]
        if not isinstance(envs, (list, tuple)):
            raise CheckpointError(f"{path} is damaged: {key} is a {type(envs).__name__}, not a list of env states")
        for i, entry in enumerate(envs):
            if not (isinstance(entry, (list, tuple)) and len(entry) == 2 and isinstance(entry[1], dict)):
                raise CheckpointError(f"{path} is damaged: {key}[{i}] is not an (env id, state) pair")
            tasks = entry[1].get("tasks", [])
            if not isinstance(tasks, list):
                raise CheckpointError(f"{path} is damaged: {key}[{i}]'s tasks are a {type(tasks).__name__}")
            for j, task in enumerate(tasks):
                where = f"{key}[{i}] task {j}"
                if not (isinstance(task, dict) and set(task) == {"env_name", "data"}):
                    raise CheckpointError(f"{path} is damaged: {where} is not a task description")
                try:
                    tasks[j] = {"env_name": task["env_name"],
                                "data": checked_task_description(task["env_name"], task["data"])}
                except pickle.UnpicklingError as reason:
                    named = quoted(task["env_name"])
                    raise CheckpointError(f"{path} is refused, unloaded: {where} ({named}) is not a task description "
                                          f"as Meta-World writes one ({reason}); Meta-World "
                                          "would unpickle it on its next reset") from None


def find_checkpoint(run_dir: str | Path, check=None) -> tuple[dict | None, Path | None, list[str]]:
    """The newest whole checkpoint of a run: ``(state, path, notes)``, with a note for each newer file passed over.

    ``check(state, path)``, if given, raises a :class:`CheckpointError` for a state that loads but does not fit the
    run; such a file is passed over as a damaged one is. ``(None, None, [])`` if the run has none yet. If checkpoints
    exist but none loads, :class:`CheckpointError` names each and why.
    """
    run_dir = Path(run_dir)
    candidates = [p for p in (run_dir / CHECKPOINT_FILE, run_dir / PREVIOUS_CHECKPOINT_FILE) if p.exists()]
    notes = []
    for path in candidates:
        try:
            state = load_checkpoint(path)
            if check is not None:
                check(state, path)
            return state, path, notes
        except CheckpointError as err:
            notes.append(str(err))
    if notes:
        raise CheckpointError("no checkpoint of the run can be loaded: " + "; ".join(notes) + ". Restore a copy of "
                              f"{run_dir}, or train it anew in another folder (its metrics.csv stays readable)")
    return None, None, []
