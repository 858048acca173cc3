"""The thread policy: a lone training keeps torch's default threads, one that starts beside another takes one, and
a run's thread count is put back when it ends."""

import os
import subprocess
import sys

import pytest
import torch

from tsac_lite import threads
from tsac_lite.training import train


def test_choose_threads():
    assert threads.choose_threads(3, cores=2, others=5) == 3  # asked for: always that
    assert threads.choose_threads(0, cores=2, others=0) is None  # alone: torch's default
    assert threads.choose_threads(0, cores=2, others=1) == 1
    assert threads.choose_threads(0, cores=1, others=1) is None  # one core: one thread anyway


def test_a_training_registers_and_sees_only_live_others(tmp_path):
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        tmp_path.joinpath(str(dead.pid)).touch()  # left by a training that died without cleaning up
        tmp_path.joinpath("notes.txt").touch()
        with threads.training_slot(0, registry=tmp_path) as count:
            assert count is None  # the dead one does not count
            assert tmp_path.joinpath(str(os.getpid())).exists()
            assert not tmp_path.joinpath(str(dead.pid)).exists()
        tmp_path.joinpath(str(sleeper.pid)).touch()
        with threads.training_slot(0, registry=tmp_path) as count:
            assert count == 1 and threads.other_trainings(tmp_path) == [sleeper.pid]
        with threads.training_slot(2, registry=tmp_path) as count:
            assert count == 2
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([str(sleeper.pid), "notes.txt"])
    finally:
        sleeper.kill()
        sleeper.wait()


def test_an_unwritable_registry_counts_as_empty(tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("not a folder")
    with threads.training_slot(0, registry=blocked) as count:
        assert count is None


@pytest.mark.parametrize("others", [False, True])
def test_train_takes_one_thread_beside_another_and_puts_the_count_back(tmp_path, tiny, monkeypatch, others):
    from tsac_lite import training

    monkeypatch.setattr(threads, "REGISTRY", tmp_path / "registry")
    during = []
    original = training.Run.learn

    def learn(self):
        during.append(torch.get_num_threads())
        original(self)

    monkeypatch.setattr(training.Run, "learn", learn)
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]) if others else None
    before = torch.get_num_threads()
    try:
        if sleeper is not None:
            (tmp_path / "registry").mkdir()
            (tmp_path / "registry" / str(sleeper.pid)).touch()
        torch.set_num_threads(2)
        train(tiny(steps=40, warmup_steps=20, eval_every=40, checkpoint_every=20), tmp_path / "run", progress=False)
        assert set(during) == ({1} if others else {2})
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
        if sleeper is not None:
            sleeper.kill()
            sleeper.wait()
