"""Loading runs no code from a file: checkpoints go through torch's safe loader, task descriptions inside them are
checked before Meta-World unpickles them, and published policies are safetensors beside a JSON config.

``tests/data/format2-run`` is a tiny TSAC-on-CARE run (reward normalisation on, 40 steps) whose ``checkpoint.pt`` is
format 2, numpy arrays pickled by numpy: what runs trained before format 3 hold, and must still resume from.
"""

import base64
import csv
import hashlib
import io
import json
import pickle
import re
import shutil
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import TIMING_COLUMNS, tiny_config
from crossmachine import assert_matches, written_by
from safetensors.torch import load_file, save_file

from tsac_lite import cli
from tsac_lite.experiments import study as study_lib
from tsac_lite.experiments.catalogue import load_study
from tsac_lite.experiments.export import export
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import config as config_lib
from tsac_lite.run import envs
from tsac_lite.run import files as files_lib
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.agents import make_agent
from tsac_lite.run.config import TrainConfig
from tsac_lite.run.policy import (
    POLICY_CONFIG_FILE,
    POLICY_WEIGHTS_FILE,
    PolicyFileError,
    export_run_policy,
    load_policy,
    policy_modules,
    save_policy,
)
from tsac_lite.run.rundir import CONFIG_FILE
from tsac_lite.run.training import load_run, train

FORMAT2_RUN = Path(__file__).resolve().parent / "data" / "format2-run"
SOURCE = Path(__file__).resolve().parents[1] / "src" / "tsac_lite"


class _WritesAFile:
    """Unpickled in full, this writes ``path``: the stand-in for a file that runs code when it is loaded."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return Path.write_text, (Path(self.path), "code from the file ran")


class _BuildsAnEnv:
    """Unpickled in full, this builds a Meta-World env: a task description that calls what it names."""

    def __reduce__(self):
        from metaworld.envs.sawyer_reach_v3 import SawyerReachEnvV3

        return SawyerReachEnvV3, ()


class _TensorSubclass(torch.Tensor):
    """A tensor of a type of its own, which torch's safe loader does not build."""


def _with_header(payload: bytes, version: int) -> bytes:
    """A checkpoint file as ``save_checkpoint`` lays it out: the header line with a true checksum, then the payload."""
    digest = hashlib.sha256(payload).hexdigest()
    return f"TSAC-LITE-CHECKPOINT {version} sha256={digest} bytes={len(payload)}\n".encode() + payload


def _torch_bytes(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


def _assert_same(a, b, where="state"):
    """Equal values of equal types, all the way down (numpy and torch dtypes included)."""
    assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            _assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            _assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), where
    elif isinstance(a, (np.ndarray, np.generic)):
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), where
    else:
        assert a == b, where


def _rows(run: Path) -> list[dict[str, str]]:
    with (run / "metrics.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in csv.DictReader(f)]


# --- checkpoints -----------------------------------------------------------------------------------------------------


def test_a_checkpoint_round_trips_exactly_and_holds_nothing_but_what_the_safe_loader_builds(tmp_path):
    state = {
        "step": 40, "wall_time": 1.5, "name": "reach-v3", "none": None, "flag": True,
        "big": 2**127 + 5,  # a PCG64 state
        "tensor": torch.arange(6, dtype=torch.float32).reshape(2, 3), "rng": torch.get_rng_state(),
        "modules": OrderedDict(w=torch.ones(3)),
        "arrays": {"f32": np.arange(12, dtype=np.float32).reshape(1, 3, 4), "f64": np.array([0.1, 2.0]),
                   "bool": np.array([True, False]), "int": np.arange(3), "zero_d": np.array(3.5),
                   "empty": np.zeros((1, 0, 4), dtype=np.float32), "strided": np.arange(10.0)[::2]},
        "scalars": [np.float32(0.25), np.float64(1e-3), np.int64(7), np.bool_(True)],
        "pairs": [("env", {"tasks": [], "state": {"inc": 3}})],
        "optimizer": {"state": {0: {"step": torch.tensor(3.0)}}, "param_groups": [{"betas": (0.9, 0.999)}]},
    }
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint(path, state)
    _assert_same(state, ckpt_lib.load_checkpoint(path))
    payload = path.read_bytes().split(b"\n", 1)[1]
    assert path.read_bytes().startswith(b"TSAC-LITE-CHECKPOINT %d " % ckpt_lib.CHECKPOINT_VERSION)
    assert torch.serialization.get_unsafe_globals_in_checkpoint(io.BytesIO(payload)) == []


@pytest.mark.parametrize(("value", "named"), [
    ({"a": {"b": object()}}, r"state\['a'\]\['b'\] is a builtins.object"),
    ({"a": [1, np.array(["x"])]}, r"state\['a'\]\[1\] is a numpy value of dtype <U1"),
    ({"a": {np.int64(1): 2}}, r"state\['a'\] has the key [^,]*1\)?, a int64"),
    ({"a": [_TensorSubclass(torch.zeros(2))]}, r"state\['a'\]\[0\] is a test_safe_loading._TensorSubclass"),
])
def test_saving_what_the_safe_loader_would_refuse_is_an_error_naming_where_it_is(tmp_path, value, named):
    with pytest.raises(TypeError, match=named):
        ckpt_lib.save_checkpoint(tmp_path / "checkpoint.pt", value)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_the_crafted_payloads_do_run_code_when_unpickled_in_full(tmp_path):
    """What the refusals below guard against: the same bytes, loaded as an unsafe loader (or Meta-World) would."""
    torch.load(io.BytesIO(_torch_bytes({"x": _WritesAFile(tmp_path / "torch")})), weights_only=False)
    assert (tmp_path / "torch").read_text() == "code from the file ran"
    pickle.loads(pickle.dumps(_WritesAFile(tmp_path / "metaworld")))  # what Meta-World's set_task does with a task
    assert (tmp_path / "metaworld").exists()


def test_a_checkpoint_that_would_run_code_is_refused_unloaded_as_raw_torch_bytes(tmp_path):
    marker, path = tmp_path / "ran", tmp_path / "checkpoint.pt"
    path.write_bytes(_torch_bytes({"step": 1, "payload": _WritesAFile(marker)}))  # format 1: no header
    with pytest.raises(ckpt_lib.CheckpointError, match=r"checkpoint.pt is refused, unloaded: .*getattr"):
        ckpt_lib.load_checkpoint(path)
    assert not marker.exists()


@pytest.mark.parametrize("version", [2, 3])
def test_a_checkpoint_that_would_run_code_is_refused_unloaded_behind_a_valid_header(tmp_path, version):
    """Format 2 is read with numpy's array types allowed; neither format lets anything else in."""
    marker, path = tmp_path / "ran", tmp_path / "checkpoint.pt"
    payload = {"step": 1, "array": np.zeros(2), "payload": _WritesAFile(marker)}
    path.write_bytes(_with_header(_torch_bytes(payload), version))
    with pytest.raises(ckpt_lib.CheckpointError, match="is refused, unloaded") as err:
        ckpt_lib.load_checkpoint(path)
    assert "checksum" not in str(err.value)
    assert not marker.exists()


def test_a_checkpoint_written_through_save_checkpoint_that_would_run_code_stops_a_resume(tmp_path, monkeypatch,
                                                                                          capsys):
    """The file as ``save_checkpoint`` writes it (header, checksum, the previous one kept), in a run's folder."""
    run, marker = tmp_path / "run", tmp_path / "ran"
    run.mkdir()
    files_lib.save_json(run / CONFIG_FILE, config_lib.to_dict(tiny_config(steps=80)))
    with monkeypatch.context() as patch:
        patch.setattr(ckpt_lib, "_storable", lambda state, where: state)  # a writer that stores any object
        for _ in range(2):
            ckpt_lib.save_checkpoint(run / ckpt_lib.CHECKPOINT_FILE, {"step": 40, "payload": _WritesAFile(marker)})
    assert (run / ckpt_lib.PREVIOUS_CHECKPOINT_FILE).exists()
    assert cli.main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no checkpoint of the run can be loaded") and "Traceback" not in err
    assert "checkpoint.pt is refused, unloaded" in err and "checkpoint.prev.pt is refused, unloaded" in err
    assert not marker.exists()


@pytest.mark.parametrize("description", ["writes a file", "builds an env", "not base64 of a pickle"])
def test_a_task_description_that_meta_world_would_unpickle_into_code_is_refused(tmp_path, description):
    marker = tmp_path / "ran"
    state = ckpt_lib.load_checkpoint(FORMAT2_RUN / "checkpoint.pt")
    data = {"writes a file": base64.b64encode(pickle.dumps(_WritesAFile(marker))).decode(),
            "builds an env": base64.b64encode(pickle.dumps(_BuildsAnEnv())).decode(),
            "not base64 of a pickle": "bm90IGEgcGlja2xl"}[description]
    state["eval_env_rng"][0][1]["tasks"][3]["data"] = data
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint(path, state)
    with pytest.raises(ckpt_lib.CheckpointError, match=r"refused, unloaded: eval_env_rng\[0\] task 3 \('reach-v3'\)"):
        ckpt_lib.load_checkpoint(path)
    assert not marker.exists()


def _description(**changes) -> bytes:
    """A reach-v3 task description as Meta-World pickles one, with ``changes`` to its fields."""
    from metaworld.envs.sawyer_reach_v3 import SawyerReachEnvV3

    fields = {"rand_vec": np.linspace(-0.1, 0.2, 6), "env_cls": SawyerReachEnvV3, "partially_observable": False}
    return pickle.dumps({**fields, **changes}, protocol=4)


def _refused_description(tmp_path, data: bytes) -> str:
    state = ckpt_lib.load_checkpoint(FORMAT2_RUN / "checkpoint.pt")
    state["env_rng"][0][1]["tasks"][7]["data"] = base64.b64encode(data).decode()
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint(path, state)
    with pytest.raises(ckpt_lib.CheckpointError, match=r"refused, unloaded: env_rng\[0\] task 7 \('reach-v3'\) is "
                                                       r"not a task description as Meta-World writes one") as err:
        ckpt_lib.load_checkpoint(path)
    return str(err.value)


def test_a_task_description_that_would_read_raw_bytes_as_object_pointers_is_refused(tmp_path):
    """An object dtype with its flags cleared makes numpy read the array's bytes as pointers (a crash in Meta-World's
    reset): the description is read without building any dtype, and only float64 is accepted."""
    valid = _description()
    crafted = valid.replace(b"\x8c\x02f8", b"\x8c\x02O8")
    assert crafted != valid and len(crafted) == len(valid)
    assert "not of dtype float64" in _refused_description(tmp_path, crafted)


@pytest.mark.parametrize(("change", "named"), [
    ("an extra keyword", "holds the keys ['rand_vec', 'env_cls', 'partially_observable', 'goal']"),
    ("another env class", "its env class is metaworld.envs.sawyer_pick_place_v3.SawyerPickPlaceEnvV3, where "
                          "Meta-World's reach-v3 is metaworld.envs.sawyer_reach_v3.SawyerReachEnvV3"),
    ("a missing module", "its env class is metaworld.envs.sawyer_reach_v9.SawyerReachEnvV3"),
    ("float32", "not of dtype float64"),
    ("another shape", "its rand_vec holds 7 values, where reach-v3 draws 6"),
    ("partially observable", "its partially_observable is True"),
    ("not finite", "its rand_vec is not finite"),
])
def test_a_task_description_other_than_meta_worlds_own_is_refused_naming_the_env_and_task(tmp_path, change, named):
    from metaworld.envs.sawyer_pick_place_v3 import SawyerPickPlaceEnvV3

    data = {"an extra keyword": lambda: _description(goal=1.0),
            "another env class": lambda: _description(env_cls=SawyerPickPlaceEnvV3),
            "a missing module": lambda: _description().replace(b"sawyer_reach_v3", b"sawyer_reach_v9"),
            "float32": lambda: _description(rand_vec=np.zeros(6, dtype=np.float32)),
            "another shape": lambda: _description(rand_vec=np.zeros(7)),
            "partially observable": lambda: _description(partially_observable=True),
            "not finite": lambda: _description(rand_vec=np.full(6, np.nan))}[change]()
    assert named in _refused_description(tmp_path, data)


def test_an_accepted_task_description_is_written_anew_from_its_checked_values(tmp_path):
    """Meta-World then unpickles this package's pickle, not the file's: the same description, byte for byte, where
    the file held Meta-World's own; a float64 vector pickled by protocol 5 (numpy's other layout) is read too."""
    state = ckpt_lib.load_checkpoint(FORMAT2_RUN / "checkpoint.pt")
    tasks = state["env_rng"][0][1]["tasks"]
    assert tasks[7]["data"] == base64.b64encode(_description(rand_vec=pickle.loads(
        base64.b64decode(tasks[7]["data"]))["rand_vec"])).decode()
    rand_vec = np.linspace(0.0, 0.5, 6)
    protocol_5 = pickle.dumps(pickle.loads(_description(rand_vec=rand_vec)), protocol=5)
    tasks[7]["data"] = base64.b64encode(protocol_5).decode()
    ckpt_lib.save_checkpoint(tmp_path / "checkpoint.pt", state)
    loaded = ckpt_lib.load_checkpoint(tmp_path / "checkpoint.pt")["env_rng"][0][1]["tasks"][7]
    assert loaded == {"env_name": "reach-v3", "data": base64.b64encode(_description(rand_vec=rand_vec)).decode()}


# --- a checkpoint of format 2 -----------------------------------------------------------------------------------------


def test_a_format_2_checkpoint_loads_through_the_safe_loader_and_round_trips_in_format_3(tmp_path):
    path = FORMAT2_RUN / "checkpoint.pt"
    assert path.read_bytes().startswith(b"TSAC-LITE-CHECKPOINT 2 ")
    state = ckpt_lib.load_checkpoint(path)
    assert state["step"] == 40 and state["task_names"] == ["reach-v3"]
    assert state["buffer"]["obs"].dtype == np.float32 and state["reward_normalizer"]["mean"].dtype == np.float64
    ckpt_lib.save_checkpoint(tmp_path / "checkpoint.pt", state)
    _assert_same(state, ckpt_lib.load_checkpoint(tmp_path / "checkpoint.pt"))


def test_a_run_resumes_from_a_format_2_checkpoint_exactly(tmp_path):
    """Resumed from the format-2 checkpoint at step 40, the run writes what a run trained straight to 80 writes:
    exactly on the machine that wrote the checkpoint (``tests/data/written-by.json``), to ``crossmachine.RTOL``
    elsewhere, where the straight run's first 40 steps compute a little differently from the checkpoint's."""
    cfg = config_lib.from_dict(TrainConfig, files_lib.load_json(FORMAT2_RUN / "config.json"))
    cfg.steps = 80
    straight = train(cfg, tmp_path / "straight", progress=False)
    resumed = tmp_path / "resumed"
    shutil.copytree(FORMAT2_RUN, resumed)
    train(cfg, resumed, resume=True, progress=False)
    assert [row["env_steps"] for row in _rows(resumed)] == ["40", "80"]
    assert_matches(_rows(straight), _rows(resumed), written_by(FORMAT2_RUN.parent).get(FORMAT2_RUN.name),
                   "the run resumed from the format-2 checkpoint",
                   "The package that wrote this checkpoint (format 2) is gone, so it cannot be regenerated: a "
                   "difference beyond the tolerance means that resuming it now computes something else.")
    assert (resumed / "checkpoint.pt").read_bytes().startswith(b"TSAC-LITE-CHECKPOINT 3 ")


def test_no_module_of_the_package_unpickles_in_full():
    for path in SOURCE.glob("*.py"):
        text = path.read_text()
        assert "weights_only=False" not in text, path
        assert "pickle.load(" not in text and "pickle.loads(" not in text, path
        for call in re.findall(r"torch\.load\([^)]*\)", text):
            assert "weights_only=True" in call, (path, call)


# --- published policies ----------------------------------------------------------------------------------------------


def _observations(obs_dim: int, num_tasks: int) -> np.ndarray:
    obs = np.random.default_rng(0).uniform(-1, 1, size=(num_tasks, obs_dim)).astype(np.float32)
    obs[:, -num_tasks:] = np.eye(num_tasks)
    return obs


@pytest.mark.parametrize("algo", ["mtsac", "care", "pcgrad", "softmod", "tsac", "tsac-care"])
def test_a_policy_saved_as_safetensors_acts_as_the_agent_did(tmp_path, algo):
    benchmark = "MT10" if algo in ("care", "tsac-care") else "reach-v3"
    cfg = tiny_config(algo=algo, benchmark=benchmark, one_hot_input=algo != "mtsac")
    dims = {"obs_dim": 39 + 10, "act_dim": 4, "num_tasks": 10} if benchmark == "MT10" else \
        {"obs_dim": 40, "act_dim": 4, "num_tasks": 1}
    agent = make_agent(cfg, **dims)
    save_policy(agent, cfg, tmp_path, dims=dims, task_names=envs.task_names(benchmark), step=9)
    names = set(load_file(tmp_path / POLICY_WEIGHTS_FILE))
    assert {name.split(".", 1)[0] for name in names} == set(policy_modules(algo)) - (
        set() if algo in ("care", "tsac-care") else {"encoder"})  # an encoder without parameters holds no tensor
    rng = torch.get_rng_state()
    policy = load_policy(tmp_path)
    assert torch.equal(torch.get_rng_state(), rng)  # rebuilding the networks left the caller's stream alone
    assert policy.step == 9 and policy.config == cfg and len(policy.task_names) == dims["num_tasks"]
    obs = _observations(dims["obs_dim"], dims["num_tasks"])
    np.testing.assert_array_equal(policy.agent.act(obs, deterministic=True), agent.act(obs, deterministic=True))


def _saved_policy(tmp_path: Path) -> Path:
    cfg = tiny_config(algo="tsac")
    dims = {"obs_dim": 40, "act_dim": 4, "num_tasks": 1}
    return save_policy(make_agent(cfg, **dims), cfg, tmp_path / "policy", dims=dims, task_names=["reach-v3"], step=1)


def test_a_missing_tensor_is_an_error_naming_it(tmp_path):
    folder = _saved_policy(tmp_path)
    tensors = load_file(folder / POLICY_WEIGHTS_FILE)
    name = next(n for n in sorted(tensors) if n.startswith("acp."))
    del tensors[name]
    save_file(tensors, folder / POLICY_WEIGHTS_FILE)
    with pytest.raises(PolicyFileError, match=rf"policy.safetensors does not fit policy.json: tensor '{name}' is "
                                              r"missing \(the tsac policy's acp needs it"):
        load_policy(folder)


def test_a_misshapen_or_extra_tensor_is_an_error_naming_it(tmp_path):
    folder = _saved_policy(tmp_path)
    tensors = load_file(folder / POLICY_WEIGHTS_FILE)
    name = next(n for n in sorted(tensors) if n.startswith("sp.") and tensors[n].ndim == 2)
    rows, cols = tensors[name].shape
    tensors[name] = torch.zeros(rows, cols + 1)
    tensors["critic.w"] = torch.zeros(2)
    save_file(tensors, folder / POLICY_WEIGHTS_FILE)
    with pytest.raises(PolicyFileError) as err:
        load_policy(folder)
    message = str(err.value)
    assert f"tensor '{name}' has shape [{rows}, {cols + 1}], the config's network needs [{rows}, {cols}]" in message
    assert "tensor 'critic.w' (shape [2]) belongs to no network" in message


def test_damaged_or_missing_policy_files_are_clear_errors(tmp_path):
    folder = _saved_policy(tmp_path)
    weights = folder / POLICY_WEIGHTS_FILE
    weights.write_bytes(weights.read_bytes()[:50])
    with pytest.raises(PolicyFileError, match="policy.safetensors is not a whole safetensors file"):
        load_policy(folder)
    weights.unlink()
    with pytest.raises(PolicyFileError, match="policy.safetensors does not exist"):
        load_policy(folder)
    (folder / POLICY_CONFIG_FILE).write_text('{"format": 1, "algo": "tsac"}')
    with pytest.raises(PolicyFileError, match="policy.json: field 'modules' is None, where a list belongs"):
        load_policy(folder)


def test_a_study_exports_each_runs_policy_as_safetensors_and_json(tmp_path):
    study = tmp_path / "study"
    run = study / "reach-v3" / "tsac" / "seed1"
    shutil.copytree(FORMAT2_RUN, run)
    untrained = study / "reach-v3" / "mtsac" / "seed1"
    untrained.mkdir(parents=True)
    shutil.copy2(FORMAT2_RUN / "config.json", untrained / "config.json")
    training = study / "reach-v3" / "care" / "seed1"  # its last checkpoint (40) short of its steps (80)
    shutil.copytree(FORMAT2_RUN, training)
    config = json.loads((training / "config.json").read_text())
    (training / "config.json").write_text(json.dumps({**config, "steps": 80}))
    (study / study_lib.STUDY_FILE).write_text("{}")
    dest = export(study, tmp_path / "export", weights=True)
    assert sorted(p.name for p in (dest / "reach-v3" / "care" / "seed1").iterdir()) == ["config.json", "metrics.csv"]
    exported = dest / "reach-v3" / "tsac" / "seed1"
    assert sorted(p.name for p in exported.iterdir()) == ["config.json", "metrics.csv", POLICY_CONFIG_FILE,
                                                         POLICY_WEIGHTS_FILE]
    assert sorted(p.name for p in (dest / "reach-v3" / "mtsac" / "seed1").iterdir()) == ["config.json"]
    names = load_file(exported / POLICY_WEIGHTS_FILE)
    assert {name.split(".", 1)[0] for name in names} == {"encoder", "sp", "acp"}  # CARE's encoder, no critic
    policy, trained = load_policy(exported), load_run(run)
    assert policy.step == trained.step == 40 and policy.task_names == trained.task_names
    obs = _observations(40, 1)
    np.testing.assert_array_equal(policy.agent.act(obs, deterministic=True), trained.agent.act(obs, deterministic=True))
    np.testing.assert_array_equal(policy.agent.act_sp_alone(obs), trained.agent.act_sp_alone(obs))
    assert not (tmp_path / "export" / "reach-v3" / "tsac" / "seed1" / "checkpoint.pt").exists()
    assert export_run_policy(untrained, tmp_path / "none") is None


def test_a_policy_saved_again_unchanged_keeps_its_file_and_a_changed_one_is_rewritten(tmp_path):
    """safetensors orders the header's metadata as it likes: the same policy written again keeps its bytes (an export
    of a finished run changes nothing in git), while other weights, or a damaged file, are written anew."""
    cfg = tiny_config(algo="tsac")
    dims = {"obs_dim": 40, "act_dim": 4, "num_tasks": 1}
    agent = make_agent(cfg, **dims)
    folder = save_policy(agent, cfg, tmp_path / "policy", dims=dims, task_names=["reach-v3"], step=1)
    weights = folder / POLICY_WEIGHTS_FILE
    # The same file with the metadata in the other order, as another write may lay it out.
    data = weights.read_bytes()
    n = int.from_bytes(data[:8], "little")
    header = json.loads(data[8:8 + n])
    header["__metadata__"] = dict(reversed(list(header["__metadata__"].items())))
    reordered = json.dumps(header, separators=(",", ":")).encode().ljust(n)
    assert len(reordered) == n and reordered != data[8:8 + n]
    weights.write_bytes(data[:8] + reordered + data[8 + n:])
    assert load_policy(folder).step == 1  # still a valid policy file
    before, inode = weights.read_bytes(), weights.stat().st_ino
    save_policy(agent, cfg, folder, dims=dims, task_names=["reach-v3"], step=1)
    assert weights.read_bytes() == before and weights.stat().st_ino == inode  # not written at all
    with torch.no_grad():
        next(agent.sp.parameters()).add_(1.0)
    save_policy(agent, cfg, folder, dims=dims, task_names=["reach-v3"], step=1)
    assert weights.read_bytes() != before
    policy = load_policy(folder)
    assert torch.equal(next(policy.agent.sp.parameters()), next(agent.sp.parameters()))
    weights.write_bytes(before[:40])  # damaged: written anew
    save_policy(agent, cfg, folder, dims=dims, task_names=["reach-v3"], step=1)
    assert torch.equal(next(load_policy(folder).agent.sp.parameters()), next(agent.sp.parameters()))


def _edit_spec(folder: Path, **changes) -> None:
    spec = json.loads((folder / POLICY_CONFIG_FILE).read_text())
    spec.update(changes)
    (folder / POLICY_CONFIG_FILE).write_text(json.dumps(spec))


@pytest.mark.parametrize("hidden", [[20000, 20000], [10**9]])
def test_a_policy_json_asking_for_huge_networks_is_refused_before_any_is_built(tmp_path, hidden):
    """A few hundred bytes of policy.json once built networks of gigabytes; the header is checked against the sizes
    the config implies (laid out without memory) first, and the weights file does not hold them."""
    folder = _saved_policy(tmp_path)
    spec = json.loads((folder / POLICY_CONFIG_FILE).read_text())
    _edit_spec(folder, config={**spec["config"], "sac": {**spec["config"]["sac"], "hidden_sizes": hidden}})
    with pytest.raises(PolicyFileError, match=rf"policy.safetensors does not fit policy.json: .*shape \[32, 40\], the "
                                              rf"config's network needs \[{hidden[0]}, 40\]"):
        load_policy(folder)


def test_only_the_acting_modules_of_a_loaded_policy_hold_numbers(tmp_path):
    policy = load_policy(_saved_policy(tmp_path))
    for name, tensor in policy.agent.state_dict().items():
        assert tensor.is_meta == (name.split(".", 1)[0] not in policy_modules("tsac")), name


@pytest.mark.parametrize("which", [POLICY_CONFIG_FILE, POLICY_WEIGHTS_FILE])
@pytest.mark.parametrize("kind", ["a link to /dev/zero", "a pipe"])
def test_a_policy_file_that_is_not_a_regular_file_is_refused_unread(tmp_path, which, kind):
    import os

    folder = _saved_policy(tmp_path)
    (folder / which).unlink()
    if kind == "a pipe":
        os.mkfifo(folder / which)  # opened for reading, a pipe with no writer would wait for one
    else:
        (folder / which).symlink_to("/dev/zero")
    with pytest.raises(PolicyFileError, match=rf"{which} cannot be read.*is not a regular file"):
        load_policy(folder)


def test_a_safetensors_file_longer_than_its_header_declares_is_refused_before_it_is_read(tmp_path):
    folder = _saved_policy(tmp_path)
    weights = folder / POLICY_WEIGHTS_FILE
    size = weights.stat().st_size
    with weights.open("r+b") as f:
        f.truncate(2 * 2**30)  # sparse: two gigabytes on paper, none on disk
    with pytest.raises(PolicyFileError, match=rf"not a whole safetensors file: 2,147,483,648 bytes where its header "
                                              rf"declares {size:,}"):
        load_policy(folder)


@pytest.mark.parametrize(("changes", "named"), [
    ({"extra": 1}, r"policy.json: unknown field\(s\) \['extra'\]"),
    ({"task_names": ["pick-place-v3"]}, r"names the tasks \['pick-place-v3'\], where its benchmark reach-v3 has "
                                        r"\['reach-v3'\]"),
    ({"step": -5}, r"field 'step' is -5, where the steps trained are >= 0"),
    ({"step": True}, r"field 'step' is True, where a int belongs"),
    ({"weights": "../other.safetensors"}, r"field 'weights' is '../other.safetensors', not 'policy.safetensors'"),
    ({"dims": {"obs_dim": 40, "act_dim": 4, "num_tasks": 1, "more": 2}}, r"dims holds \['act_dim', 'more'"),
    ({"algo": "x" * 10_000}, r"says algo 'xxxx[x]*\.\.\. \(10,002 characters\) with modules"),
])
def test_policy_json_metadata_is_validated_and_a_value_from_the_file_is_quoted_shortened(tmp_path, changes, named):
    folder = _saved_policy(tmp_path)
    _edit_spec(folder, **changes)
    with pytest.raises(PolicyFileError, match=named) as err:
        load_policy(folder)
    assert len(str(err.value)) < 600


def test_deeply_nested_json_is_a_named_error(tmp_path):
    folder = _saved_policy(tmp_path)
    (folder / POLICY_CONFIG_FILE).write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(PolicyFileError, match="policy.json is nested too deeply"):
        load_policy(folder)
    (tmp_path / "config.json").write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(files_lib.RunFileError, match="config.json is nested too deeply"):
        files_lib.load_json(tmp_path / "config.json")


# --- study folders and exports ---------------------------------------------------------------------------------------


def _study_folder(tmp_path: Path, name: str) -> Path:
    study = tmp_path / name
    shutil.copytree(FORMAT2_RUN, study / "reach-v3" / "tsac" / "seed1")
    (study / study_lib.STUDY_FILE).write_text(json.dumps({"name": name}))
    return study


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_an_export_never_overwrites_or_deletes_another_studys_files(tmp_path):
    theirs = export(_study_folder(tmp_path, "theirs"), tmp_path / "shared")
    (theirs / "reach-v3" / "tsac" / "seed1" / "failure.json").write_text("{}")
    before = _snapshot(theirs)
    with pytest.raises(FileExistsError, match=r"cannot export study 'mine' to .*shared: it holds an export of "
                                              r"'theirs'"):
        export(_study_folder(tmp_path, "mine"), theirs)
    assert _snapshot(theirs) == before
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="holds files and no study.json"):
        export(tmp_path / "mine", tmp_path / "notes")
    assert (tmp_path / "notes" / "todo.txt").read_text() == "mine"
    assert cli.main(["study", str(tmp_path / "mine" / "study.json"), "--out", str(tmp_path / "mine"), "--export",
                     str(theirs)]) == 2
    assert _snapshot(theirs) == before


def test_an_export_writes_through_no_link_and_goes_again_into_its_own_earlier_export(tmp_path):
    study = _study_folder(tmp_path, "mine")
    dest = export(study, tmp_path / "export")
    outside = tmp_path / "outside.csv"
    outside.write_text("not the export's")
    metrics = dest / "reach-v3" / "tsac" / "seed1" / "metrics.csv"
    metrics.unlink()
    metrics.symlink_to(outside)
    with pytest.raises(FileExistsError, match=r"metrics.csv is a link, which an export does not write through"):
        export(study, dest)
    assert outside.read_text() == "not the export's"
    metrics.unlink()
    assert export(study, dest) == dest  # its own earlier export: written again
    assert metrics.read_bytes() == (study / "reach-v3" / "tsac" / "seed1" / "metrics.csv").read_bytes()
    with pytest.raises(FileExistsError, match="the study folder itself"):
        export(study, study)


@pytest.mark.parametrize("name", ["../../../escaped", "/tmp/absolute", "a/b", "..", "a\\b"])
def test_a_studys_name_is_a_plain_folder_name(tmp_path, monkeypatch, capsys, name):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "study.json").write_text(json.dumps({"name": name, "methods": ["mtsac"], "benchmarks": ["reach-v3"],
                                                    "seeds": [1], "steps": 40}))
    with pytest.raises(config_lib.ConfigError, match="study.json: study name .* must be a plain folder name"):
        load_study(tmp_path / "study.json")
    assert cli.main(["study", "study.json", "--no-progress"]) == 2
    assert "must be a plain folder name" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.json"]


# --- values inside a checkpoint that loads ---------------------------------------------------------------------------


def _transposed(state: dict) -> None:
    modules = state["agent"]["modules"]
    name = next(n for n in sorted(modules) if n.startswith("sp.") and modules[n].ndim == 2)
    modules[name] = modules[name].t().contiguous()


_CRAFTED = {
    "a negative step": (lambda s: s.update(step=-50), r"its step is -50, not a count of steps >= 0"),
    "a string step": (lambda s: s.update(step="40"), r"its step is '40'"),
    "an extra dims key": (lambda s: s["dims"].update(extra=1), r"its dims are \{"),
    "other task names": (lambda s: s.update(task_names=["pick-place-v3"]), r"its task names are \['pick-place-v3'\]"),
    "another buffer size": (lambda s: s["buffer"].update(capacity_per_task=7), r"its replay buffer holds 7 slots"),
    "a misshapen buffer": (lambda s: s["buffer"].update(obs=s["buffer"]["obs"][:, :, :5]),
                           r"replay buffer's obs is float32 of shape \(1, 40, 5\)"),
    "a transposed weight": (_transposed, r"tensor 'sp\.net\.0\.weight' is torch.float32 of shape \[(\d+), (\d+)\], "
                                         r"the config's network holds torch.float32 of shape \[\2, \1\]"),
}


@pytest.mark.parametrize("craft", list(_CRAFTED))
def test_a_checkpoint_whose_values_do_not_fit_the_run_is_passed_over_for_the_previous_one(tmp_path, craft, capsys):
    change, named = _CRAFTED[craft]
    run = tmp_path / "run"
    shutil.copytree(FORMAT2_RUN, run)
    state = ckpt_lib.load_checkpoint(run / "checkpoint.pt")
    change(state)
    ckpt_lib.save_checkpoint(run / "checkpoint.pt", state)  # the whole one becomes checkpoint.prev.pt
    from tsac_lite.run.rundir import RunDir

    loaded, path, notes = RunDir(run).last_checkpoint()
    assert path.name == "checkpoint.prev.pt" and loaded["step"] == 40
    assert len(notes) == 1 and re.search(r"checkpoint.pt does not fit the run's config.json: .*" + named, notes[0])
    (run / "checkpoint.prev.pt").unlink()
    metrics = (run / "metrics.csv").read_bytes()
    assert cli.main(["train", "--resume", str(run), "--steps", "80", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no checkpoint of the run can be loaded") and "Traceback" not in err
    assert (run / "metrics.csv").read_bytes() == metrics


def test_no_checkpoint_resumes_far_behind_the_metrics_and_deletes_their_rows(tmp_path, capsys):
    """A checkpoint that fits the run but lies more than two checkpoint intervals behind metrics.csv (which a kill
    never leaves) is not resumed from: its resume would delete the rows after it."""
    run = _metrics_run(tmp_path, later=100)
    metrics = (run / "metrics.csv").read_bytes()
    assert cli.main(["train", "--resume", str(run), "--steps", "120", "--no-progress"]) == 2
    assert "records evaluations up to step 100, more than two checkpoint intervals later" in capsys.readouterr().err
    assert (run / "metrics.csv").read_bytes() == metrics


# --- metrics ---------------------------------------------------------------------------------------------------------


def _metrics_run(tmp_path: Path, later: int = 60) -> Path:
    """The format-2 run (checkpointed at step 40) with a copy of its row at step ``later`` added to metrics.csv."""
    run = tmp_path / "run"
    shutil.copytree(FORMAT2_RUN, run)
    lines = (run / "metrics.csv").read_text().splitlines(keepends=True)
    later = lines[1].replace("40,40,", f"{later},{later},", 1)
    (run / "metrics.csv").write_text("".join([*lines, later]))
    return run


@pytest.mark.parametrize(("column", "line"), [(0, 2), (4, 3)])
def test_a_text_cell_in_metrics_is_an_error_naming_the_file_line_and_column(tmp_path, column, line):
    run = _metrics_run(tmp_path)
    lines = (run / "metrics.csv").read_text().splitlines(keepends=True)
    cells = lines[line - 1].split(",")
    cells[column] = "oops"
    lines[line - 1] = ",".join(cells)
    (run / "metrics.csv").write_text("".join(lines))
    name = ["env_steps", "", "", "", "eval_success"][column]
    with pytest.raises(metrics_lib.MetricsError, match=rf"metrics.csv, line {line}: {name} is 'oops', not a"):
        metrics_lib.load_metrics(run)


def test_a_whole_last_metrics_row_without_its_line_break_is_kept(tmp_path, recwarn):
    run = _metrics_run(tmp_path)
    (run / "metrics.csv").write_text((run / "metrics.csv").read_text().rstrip("\r\n"))
    assert list(metrics_lib.load_metrics(run)["env_steps"]) == [40.0, 60.0]
    assert not recwarn.list
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text[: text.rindex(",")])  # a row cut short: one field missing
    with pytest.warns(metrics_lib.TornRowWarning):
        assert list(metrics_lib.load_metrics(run)["env_steps"]) == [40.0]


# --- config values ---------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("changes", "named"), [
    ({"sac": {"hidden_sizes": [True, 32]}}, r"sac.hidden_sizes: \(True, 32\) must be a list of ints"),
    ({"batch_size_per_task": True}, r"batch_size_per_task: True must be an int"),
    ({"sac": {"gamma": "0.5"}}, r"sac.gamma: '0.5' must be a finite number"),
    ({"sac": {"actor_lr": float("nan")}}, r"sac.actor_lr: nan must be a finite number"),
    ({"sac": [1, 2]}, r"sac: \[1, 2\] is not a section of settings"),
    ({"seed": -1}, r"seed: -1 must lie in \[0, 4294957295\]"),
    ({"seed": 2**32}, r"seed: 4294967296 must lie in \[0, 4294957295\]"),
])
def test_a_config_value_of_the_wrong_type_or_range_is_an_error_naming_the_field(changes, named):
    data = config_lib.to_dict(tiny_config())
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) else value
    with pytest.raises(config_lib.ConfigError, match=named):
        config_lib.from_dict(TrainConfig, data).validate()


@pytest.mark.parametrize("seed", ["-1", "4294967296"])
def test_an_out_of_range_seed_on_the_command_line_writes_nothing(tmp_path, capsys, seed):
    assert cli.main(["train", "--benchmark", "reach-v3", "--seed", seed, "--out", str(tmp_path / "run")]) == 2
    assert "seed: " in capsys.readouterr().err and not (tmp_path / "run").exists()


def test_evaluate_validates_the_runs_config_as_train_does(tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(FORMAT2_RUN, run)
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "eval_episodes": 0}))
    assert cli.main(["evaluate", str(run)]) == 2
    assert "eval_episodes: 0 must be positive" in capsys.readouterr().err


def test_a_header_of_a_format_below_2_is_refused(tmp_path):
    path = tmp_path / "checkpoint.pt"
    path.write_bytes(_with_header(_torch_bytes({"step": 1}), 0))
    with pytest.raises(ckpt_lib.CheckpointError, match="damaged header: it says format 0"):
        ckpt_lib.load_checkpoint(path)


@pytest.mark.parametrize("kind", ["a link to /dev/zero", "a pipe"])
def test_a_checkpoint_that_is_not_a_regular_file_is_refused_unread(tmp_path, kind):
    import os

    path = tmp_path / "checkpoint.pt"
    if kind == "a pipe":
        os.mkfifo(path)
    else:
        path.symlink_to("/dev/zero")
    with pytest.raises(ckpt_lib.CheckpointError, match="checkpoint.pt cannot be read: .* is not a regular file"):
        ckpt_lib.load_checkpoint(path)


def test_a_resume_names_an_invalid_value_before_comparing_it_with_the_saved_config(tmp_path, capsys):
    run = tmp_path / "run"
    shutil.copytree(FORMAT2_RUN, run)
    assert cli.main(["train", "--resume", str(run), "--sac.actor-lr", "nan", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "sac.actor_lr: nan must be a finite number" in err and "different config" not in err
