"""The thread policy: a lone training keeps the threads it started with, one beside another training of the package
takes one thread (and goes back when it is alone again), a run's own count is kept, and the count is put back when
the run ends."""

import os
import subprocess
import sys

import pytest
import torch

import tsac_lite
from tsac_lite.run import threads, training
from tsac_lite.run.training import train


def _sleeper():
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])


def test_choose_threads():
    assert threads.choose_threads(3, base=2, others=5) == 3  # asked for: always that
    assert threads.choose_threads(0, base=2, others=0) == 2  # alone: what it started with
    assert threads.choose_threads(0, base=2, others=1) == 1


def test_a_training_registers_and_sees_only_live_others(tmp_path):
    sleeper = _sleeper()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        tmp_path.joinpath(str(dead.pid)).touch()  # left by a training that died without cleaning up
        tmp_path.joinpath("notes.txt").touch()
        with threads.training_slot(0, registry=tmp_path) as slot:
            assert slot.threads() == 2 and torch.get_num_threads() == 2  # the dead one does not count
            assert tmp_path.joinpath(str(os.getpid())).exists()
            assert not tmp_path.joinpath(str(dead.pid)).exists()
            tmp_path.joinpath(str(sleeper.pid)).touch()  # another training starts
            assert slot.apply() == 1 and torch.get_num_threads() == 1
            tmp_path.joinpath(str(sleeper.pid)).unlink()  # and ends
            assert slot.apply() == 2 and torch.get_num_threads() == 2
        tmp_path.joinpath(str(sleeper.pid)).touch()
        with threads.training_slot(0, registry=tmp_path) as slot:
            assert torch.get_num_threads() == 1 and threads.other_trainings(tmp_path) == [sleeper.pid]
        assert torch.get_num_threads() == 2  # put back
        with threads.training_slot(2, registry=tmp_path) as slot:
            assert slot.apply() == 2  # a set count is kept beside others
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([str(sleeper.pid), "notes.txt"])
    finally:
        torch.set_num_threads(before)
        sleeper.kill()
        sleeper.wait()


def test_an_unwritable_registry_counts_as_empty(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    with threads.training_slot(0, registry=blocked) as slot:
        assert slot.threads() == torch.get_num_threads()


@pytest.mark.parametrize("others", [False, True])
def test_train_takes_one_thread_beside_another_and_puts_the_count_back(tmp_path, tiny, monkeypatch, others):
    registry = tmp_path / "registry"
    monkeypatch.setattr(threads, "REGISTRY", registry)
    during = []
    original = training.Run.learn

    def learn(self):
        during.append((self.step, torch.get_num_threads()))
        if self.step == 50 and others:  # another training starts while this one trains, and ends at step 90
            registry.joinpath(str(sleeper.pid)).touch()
        if self.step == 90 and others:
            registry.joinpath(str(sleeper.pid)).unlink()
        original(self)

    monkeypatch.setattr(training.Run, "learn", learn)
    sleeper = _sleeper()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        # 20-step episodes: the thread count is looked at every 20 steps.
        train(tiny(steps=120, warmup_steps=20, eval_every=60, checkpoint_every=40), tmp_path / "run", progress=False)
        counts = dict(during)
        if others:
            assert {counts[s] for s in range(1, 61)} == {2}  # alone until the boundary after step 50
            assert {counts[s] for s in range(61, 101)} == {1}
            assert {counts[s] for s in range(101, 121)} == {2}  # alone again after step 90's boundary
        else:
            assert set(counts.values()) == {2}
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
        sleeper.kill()
        sleeper.wait()


def _environment_after_import(first: str, env: dict[str, str]) -> dict[str, str | None]:
    """OMP_WAIT_POLICY and GOMP_SPINCOUNT in a fresh interpreter that imports ``first`` and then tsac_lite."""
    code = (f"import os, {first}, tsac_lite; "
            "print(os.environ.get('OMP_WAIT_POLICY'), os.environ.get('GOMP_SPINCOUNT'))")
    clean = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    out = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, capture_output=True, text=True,
                         check=True).stdout.split()
    return {"OMP_WAIT_POLICY": None if out[0] == "None" else out[0],
            "GOMP_SPINCOUNT": None if out[1] == "None" else out[1]}


@pytest.mark.parametrize("first, env, spin", [
    ("sys", {}, tsac_lite.SPIN_COUNT),  # the package first: its spin count
    ("torch", {}, None),  # torch already read the environment: nothing is set
    ("sys", {"OMP_WAIT_POLICY": "PASSIVE"}, None),  # the user's policy is kept
    ("sys", {"GOMP_SPINCOUNT": "1000"}, "1000"),  # and so is the user's spin count
])
def test_importing_the_package_sets_the_spin_count_only_where_nothing_else_decides(first, env, spin):
    seen = _environment_after_import(first, env)
    assert seen["GOMP_SPINCOUNT"] == spin
    assert seen["OMP_WAIT_POLICY"] == env.get("OMP_WAIT_POLICY")


@pytest.mark.parametrize("env, expected", [
    ({}, {"OMP_WAIT_POLICY": "PASSIVE"}),
    # the package's spin count is turned off, the user's own is kept
    ({"GOMP_SPINCOUNT": tsac_lite.SPIN_COUNT}, {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0"}),
    ({"GOMP_SPINCOUNT": "1000"}, {"OMP_WAIT_POLICY": "PASSIVE"}),
    ({"OMP_WAIT_POLICY": "ACTIVE"}, {"OMP_WAIT_POLICY": "ACTIVE"}),
])
def test_study_workers_sleep_unless_the_user_chose_otherwise(monkeypatch, env, expected):
    for name in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT"):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert threads.sleeping_workers() == expected


def test_a_study_worker_keeps_its_share_of_the_cores_beside_other_trainings(tmp_path, monkeypatch):
    """A worker's thread count (its share of the cores, or the config's own) is what the run asks for, so the slot
    keeps it beside the study's other workers instead of dropping to one thread."""
    from test_study import tiny_study

    from tsac_lite.experiments import runner
    from tsac_lite.experiments import study as study_lib
    from tsac_lite.run.config import with_overrides

    asked = []
    original = threads.training_slot

    def training_slot(requested=0, registry=None):
        asked.append(requested)
        return original(requested, registry)

    monkeypatch.setattr(training.threads, "training_slot", training_slot)
    spec = study_lib.plan(tiny_study(methods=["mtsac"]))[0]
    runner.execute(spec, tmp_path / "a", state="new", progress=False, torch_threads=3)
    pinned = study_lib.RunSpec(spec.method, spec.benchmark, spec.seed,
                               with_overrides(spec.config, {"torch_threads": 2}))
    runner.execute(pinned, tmp_path / "b", state="new", progress=False, torch_threads=3)
    runner.execute(spec, tmp_path / "c", state="new", progress=False)
    assert asked == [3, 2, 0]  # the worker's share; the config's own count first; neither: the load decides
