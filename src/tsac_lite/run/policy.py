"""A trained policy as two files to publish and load: its weights as safetensors, its configuration as JSON.

``policy.safetensors`` holds the tensors of the networks the policy acts with, named as in the agent's state dict:
for TSAC the encoder, the shared policy (SP) and the action correction policy (ACP); for the other algorithms the
encoder and the actor. An encoder without parameters (the raw state and one-hot, or the state alone) holds no tensor,
CARE's holds its own. Critics, temperatures, the multiplier, optimiser states and the replay buffer stay behind.

``policy.json`` holds what rebuilds the networks around those tensors: the run's config, the benchmark's dimensions
and task names, the modules the weights cover and the step they were trained to.

Reading either file runs no code from it: a safetensors file is a JSON header and raw numbers, and every tensor is
checked by name, shape, dtype and size against the networks the config describes before any number is read or any
network built; only the acting modules are built.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from tsac_lite.algos import registry
from tsac_lite.run import config as config_lib
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.files import RunFileError, atomic_write, open_regular, quoted, read_regular_file, save_json
from tsac_lite.run.rundir import CONFIG_FILE, RunDir

POLICY_WEIGHTS_FILE = "policy.safetensors"
POLICY_CONFIG_FILE = "policy.json"
POLICY_FORMAT = 1
"""Version of ``policy.json``'s layout."""


class PolicyFileError(RunFileError):
    """A policy's files are missing, damaged, or do not fit each other. The message names the file and the tensor."""


def policy_modules(algo: str) -> tuple[str, ...]:
    """The agent's modules that its ``act`` reads: TSAC's encoder, SP and ACP, or the encoder and actor."""
    return registry.get(algo).agent.acting_modules


def _policy_tensors(agent, modules: tuple[str, ...]) -> dict[str, torch.Tensor]:
    """The entries of the agent's state dict that belong to ``modules``."""
    return {name: tensor for name, tensor in agent.state_dict().items() if name.split(".", 1)[0] in modules}


def save_policy(agent, cfg: TrainConfig, folder: str | Path, *, dims: dict[str, int], task_names: list[str],
                step: int) -> Path:
    """Write ``agent``'s policy as :data:`POLICY_WEIGHTS_FILE` and :data:`POLICY_CONFIG_FILE` in ``folder``.

    ``cfg`` is the config the agent was trained with, ``dims`` its ``obs_dim``, ``act_dim`` and ``num_tasks``,
    ``step`` the steps per task it trained. Returns ``folder``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    modules = policy_modules(cfg.algo)
    tensors = {name: tensor.detach().to("cpu").contiguous().clone()
               for name, tensor in _policy_tensors(agent, modules).items()}
    metadata = {"format": "tsac_lite policy", "algo": cfg.algo}
    weights = folder / POLICY_WEIGHTS_FILE
    if not _holds(weights, tensors, metadata):  # a policy written again as it was keeps its file, byte for byte
        data = save_safetensors(tensors, metadata=metadata)
        atomic_write(weights, lambda tmp: tmp.write_bytes(data))
    save_json(folder / POLICY_CONFIG_FILE, {
        "format": POLICY_FORMAT, "algo": cfg.algo, "modules": list(modules), "weights": POLICY_WEIGHTS_FILE,
        "step": int(step), "dims": {key: int(dims[key]) for key in ("obs_dim", "act_dim", "num_tasks")},
        "task_names": list(task_names), "config": config_lib.to_dict(cfg)})
    return folder


def _holds(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str]) -> bool:
    """Whether ``path`` is a safetensors file of exactly ``tensors`` and ``metadata``. safetensors writes the metadata
    in an order of its own, so writing the same policy again could change the file's bytes, not what it holds."""
    if not path.exists():
        return False
    try:
        with safe_open(path, framework="pt") as saved:
            if saved.metadata() != metadata or set(saved.keys()) != set(tensors):
                return False
            return all((x := saved.get_tensor(k)).dtype == t.dtype and torch.equal(x, t) for k, t in tensors.items())
    except (OSError, SafetensorError):
        return False


def export_run_policy(run_dir: str | Path, dest: str | Path, *, finished_only: bool = False) -> Path | None:
    """Write the policy of a run's last checkpoint into ``dest`` (:func:`save_policy`); None if it has none yet, or,
    with ``finished_only``, if that checkpoint is short of the run's steps."""
    run_dir = RunDir(run_dir)
    cfg = run_dir.config()
    ckpt, _, _ = run_dir.last_checkpoint()
    if ckpt is None or (finished_only and ckpt["step"] < cfg.steps):
        return None
    with torch.random.fork_rng(devices=[]):  # building the networks draws numbers; the caller's stream stays as it was
        agent = make_agent(dataclasses.replace(cfg, device="cpu"), **ckpt["dims"])
    agent.load_full_state(ckpt["agent"])
    return save_policy(agent, cfg, dest, dims=ckpt["dims"], task_names=ckpt["task_names"], step=ckpt["step"])


@dataclass
class LoadedPolicy:
    """A published policy, ready to act: ``agent.act(obs, deterministic=True)`` on observations of ``task_names``.

    Only the modules it acts with hold numbers (:func:`policy_modules`); its critics, temperatures and optimisers are
    laid out on torch's meta device, shapes without storage: it acts as trained, it does not train on.
    """

    agent: object
    config: TrainConfig
    task_names: list[str]
    step: int


def load_policy(folder: str | Path, device: str = "cpu") -> LoadedPolicy:
    """Rebuild the policy that :func:`save_policy` wrote in ``folder``, on ``device``.

    Everything is checked before any network holds a number: policy.json's fields (known keys only, the config
    valid, the task names the benchmark's, the step not negative), then the safetensors header, each tensor by name,
    shape, dtype and byte range against the networks the config describes (laid out on torch's meta device, which
    allocates nothing) and the file's length against what the header declares. Only then are the acting modules
    built and the tensors read. :class:`PolicyFileError` names the file and what is wrong.
    """
    folder = Path(folder)
    spec_path, weights_path = folder / POLICY_CONFIG_FILE, folder / POLICY_WEIGHTS_FILE
    spec = _read_spec(spec_path)
    try:
        cfg = dataclasses.replace(config_lib.from_dict(TrainConfig, spec["config"]), device=device).validate()
    except (ConfigError, TypeError) as err:
        raise PolicyFileError(f"{spec_path}: its config is not valid: {quoted(str(err), 400, raw=True)}") from None
    modules = policy_modules(cfg.algo)
    if spec["algo"] != cfg.algo or spec["modules"] != list(modules):
        raise PolicyFileError(f"{spec_path} says algo {quoted(spec['algo'])} with modules {quoted(spec['modules'])}, "
                              f"but its config trains {cfg.algo!r}, whose policy reads the modules {list(modules)}")
    from tsac_lite.run import envs

    names = envs.task_names(cfg.benchmark)
    if spec["task_names"] != names:
        raise PolicyFileError(f"{spec_path} names the tasks {quoted(spec['task_names'])}, where its benchmark "
                              f"{cfg.benchmark} has {quoted(names)}")
    try:
        with torch.random.fork_rng(devices=[]), torch.device("meta"):  # shapes only: no memory, no random draws
            agent = make_agent(dataclasses.replace(cfg, device="meta"), **spec["dims"])
    except ValueError as err:
        why = quoted(str(err), 200, raw=True)
        raise PolicyFileError(f"{spec_path}: its config and dims build no agent: {why}") from None
    expected = _policy_tensors(agent, modules)
    tensors = _read_weights(weights_path, spec_path.name, cfg.algo, expected)
    for name in modules:
        getattr(agent, name).to_empty(device=torch.device(device))
    agent.device = torch.device(device)
    agent.load_state_dict(tensors, strict=False)
    return LoadedPolicy(agent, cfg, list(spec["task_names"]), spec["step"])


POLICY_JSON_LIMIT = 2**20
"""The largest policy.json read (1 MiB; one is a few kilobytes)."""
POLICY_WEIGHTS_LIMIT = 4 * 2**30
"""The largest policy.safetensors read (4 GiB; the paper's TSAC policy on MT50 is a few megabytes)."""
_SPEC_FIELDS = {"format": int, "algo": str, "modules": list, "weights": str, "step": int, "dims": dict,
                "task_names": list, "config": dict}
"""policy.json's fields and their types; every one is required."""


def _read_spec(path: Path) -> dict:
    """``policy.json``, with every field :func:`load_policy` reads present, of its type and in its range, and no
    other field."""
    try:
        spec = json.loads(read_regular_file(path, POLICY_JSON_LIMIT).decode("utf-8"))
    except FileNotFoundError:
        raise PolicyFileError(f"{path} does not exist: a policy folder holds {POLICY_CONFIG_FILE} and "
                              f"{POLICY_WEIGHTS_FILE}") from None
    except RecursionError:
        raise PolicyFileError(f"{path} is nested too deeply to be read as JSON") from None
    except (OSError, RunFileError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise PolicyFileError(f"{path} cannot be read as JSON: {quoted(str(err), 200, raw=True)}") from None
    if not isinstance(spec, dict):
        raise PolicyFileError(f"{path} holds a {type(spec).__name__}, not a JSON object")
    unknown = sorted(set(spec) - set(_SPEC_FIELDS))
    if unknown:
        named = quoted(", ".join(quoted(k, 30) for k in unknown), 200, raw=True)
        raise PolicyFileError(f"{path}: unknown field(s) [{named}]; a policy.json "
                              f"holds {sorted(_SPEC_FIELDS)}")
    for name, kind in _SPEC_FIELDS.items():
        value = spec.get(name)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise PolicyFileError(f"{path}: field {name!r} is {quoted(value)}, where a {kind.__name__} belongs")
    if not 1 <= spec["format"] <= POLICY_FORMAT:
        if spec["format"] > POLICY_FORMAT:
            raise PolicyFileError(f"{path} is format {spec['format']}, newer than this tsac_lite reads "
                                  f"({POLICY_FORMAT}): upgrade tsac_lite")
        raise PolicyFileError(f"{path}: field 'format' is {spec['format']}, where formats start at 1")
    if spec["weights"] != POLICY_WEIGHTS_FILE:
        raise PolicyFileError(f"{path}: field 'weights' is {quoted(spec['weights'])}, not {POLICY_WEIGHTS_FILE!r}")
    if spec["step"] < 0:
        raise PolicyFileError(f"{path}: field 'step' is {spec['step']}, where the steps trained are >= 0")
    dims = spec["dims"]
    if set(dims) != {"obs_dim", "act_dim", "num_tasks"}:
        raise PolicyFileError(f"{path}: dims holds {quoted(sorted(map(str, dims)))}, not obs_dim, act_dim and "
                              "num_tasks")
    for name in ("obs_dim", "act_dim", "num_tasks"):
        value = dims[name]
        if not (type(value) is int and 0 < value <= 100_000):
            raise PolicyFileError(f"{path}: dims.{name} is {quoted(value)}, where a positive int (at most 100,000) "
                                  "belongs")
    if len(spec["task_names"]) != dims["num_tasks"]:
        raise PolicyFileError(f"{path} names {len(spec['task_names'])} tasks, its dims.num_tasks is "
                              f"{dims['num_tasks']}")
    return spec


_SAFETENSORS_DTYPES = {"F32": torch.float32, "F64": torch.float64, "F16": torch.float16, "BF16": torch.bfloat16,
                       "I64": torch.int64, "I32": torch.int32, "I16": torch.int16, "I8": torch.int8,
                       "U8": torch.uint8, "BOOL": torch.bool}
"""safetensors' dtype names, for reading a header before any tensor."""


def _read_weights(path: Path, spec_name: str, algo: str, expected: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The tensors of ``path``, once its header declares exactly the names, shapes and dtypes of ``expected`` (meta
    tensors) and the file is exactly as long as the header says; only then are the numbers read."""
    try:
        with open_regular(path) as (f, size):
            if size > POLICY_WEIGHTS_LIMIT:
                raise PolicyFileError(f"{path} is {size:,} bytes, more than the {POLICY_WEIGHTS_LIMIT:,} a policy may "
                                      "be")
            header, start = _safetensors_header(f, size, path)
            problems, end = _header_problems(header, expected, algo)
            if problems:
                raise PolicyFileError(f"{path} does not fit {spec_name}: " + "; ".join(problems))
            if start + end != size:
                raise PolicyFileError(f"{path} is not a whole safetensors file: {size:,} bytes where its header "
                                      f"declares {start + end:,}")
            f.seek(0)
            data = f.read(size)
    except FileNotFoundError:
        raise PolicyFileError(f"{path} does not exist: a policy folder holds {POLICY_CONFIG_FILE} and "
                              f"{POLICY_WEIGHTS_FILE}") from None
    except (OSError, RunFileError) as err:
        if isinstance(err, PolicyFileError):
            raise
        raise PolicyFileError(f"{path} cannot be read: {getattr(err, 'strerror', None) or err}") from None
    try:
        return load_safetensors(data)
    except SafetensorError as err:
        raise PolicyFileError(f"{path} is not a whole safetensors file: {quoted(str(err), 200, raw=True)}") from None


def _safetensors_header(f, size: int, path: Path) -> tuple[dict, int]:
    """A safetensors file's JSON header (without its metadata) and where its data starts."""
    def damaged(why: str) -> PolicyFileError:
        return PolicyFileError(f"{path} is not a whole safetensors file: {why}")

    if size < 8:
        raise damaged(f"{size} bytes, too few for a header")
    length = int.from_bytes(f.read(8), "little")
    if not 2 <= length <= min(size - 8, 100 * 2**20):
        raise damaged(f"its header length {length:,} does not fit the file's {size:,} bytes")
    try:
        header = json.loads(f.read(length).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError):
        raise damaged("its header is not JSON") from None
    if not isinstance(header, dict):
        raise damaged("its header is not a JSON object")
    metadata = header.pop("__metadata__", {})
    if not (isinstance(metadata, dict) and all(isinstance(v, str) for v in metadata.values())):
        raise damaged("its metadata is not a map of strings")
    return header, 8 + length


def _header_problems(header: dict, expected: dict[str, torch.Tensor], algo: str) -> tuple[list[str], int]:
    """What in a safetensors header does not fit the ``expected`` tensors, and where the data it declares ends."""
    problems, end = [], 0
    for name in sorted(set(expected) - set(header)):
        problems.append(f"tensor {name!r} is missing (the {algo} policy's {name.split('.', 1)[0]} needs it, "
                        f"shape {list(expected[name].shape)})")
    for name in sorted(set(header) - set(expected)):
        entry = header[name]
        shape = entry.get("shape") if isinstance(entry, dict) else None
        problems.append(f"tensor {quoted(name)} (shape {quoted(shape)}) belongs to no network of the {algo} policy "
                        "its config describes")
    for name in sorted(set(expected) & set(header)):
        want, entry = expected[name], header[name]
        if not (isinstance(entry, dict) and set(entry) == {"dtype", "shape", "data_offsets"}):
            problems.append(f"tensor {name!r} has a damaged header entry")
            continue
        shape, dtype, offsets = entry["shape"], _SAFETENSORS_DTYPES.get(entry["dtype"]), entry["data_offsets"]
        if shape != list(want.shape):
            problems.append(f"tensor {name!r} has shape {quoted(shape)}, the config's network needs "
                            f"{list(want.shape)}")
        elif dtype != want.dtype:
            problems.append(f"tensor {name!r} is {dtype or quoted(entry['dtype'])}, the config's network holds "
                            f"{want.dtype}")
        elif not (isinstance(offsets, list) and len(offsets) == 2 and all(type(o) is int for o in offsets)
                  and 0 <= offsets[0] and offsets[1] - offsets[0] == want.numel() * want.element_size()):
            problems.append(f"tensor {name!r} declares the bytes {quoted(offsets)}, not the "
                            f"{want.numel() * want.element_size():,} its shape needs")
        else:
            end = max(end, offsets[1])
    return problems, end


def load_trained(run_dir: str | Path, device: str | None = None):
    """The trained policy a run directory holds, ready to act: its last checkpoint (a
    :class:`~tsac_lite.run.training.LoadedRun`), or in an exported run, which has no checkpoint, the final policy the
    export holds (a :class:`LoadedPolicy`). Both give ``agent``, ``config``, ``task_names`` and ``step``. ``device``:
    where to build it (None: a checkpoint on the device its run trained on, an exported policy on the CPU)."""
    from tsac_lite.run.checkpoint import CHECKPOINT_FILE, PREVIOUS_CHECKPOINT_FILE
    from tsac_lite.run.training import load_run

    run_dir = Path(run_dir)
    has_checkpoint = any((run_dir / name).exists() for name in (CHECKPOINT_FILE, PREVIOUS_CHECKPOINT_FILE))
    if not has_checkpoint and (run_dir / POLICY_WEIGHTS_FILE).exists():
        return load_policy(run_dir, device or "cpu")
    if not has_checkpoint and not (run_dir / CONFIG_FILE).exists():
        raise FileNotFoundError(f"{run_dir} is not a run directory: it holds neither a checkpoint nor an exported "
                                f"policy ({POLICY_WEIGHTS_FILE})")
    return load_run(run_dir, device)
