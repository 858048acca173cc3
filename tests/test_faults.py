"""Faults a long run survives: a polite stop, a divergence, torn or damaged files and failed writes. Each test injects
the fault and checks that nothing already written is lost and that the message says what to do."""

import errno
import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings

import pytest
import torch
from conftest import TIMING_COLUMNS

from tsac_lite import cli
from tsac_lite.algos.sac import MTSAC
from tsac_lite.experiments import runner
from tsac_lite.experiments import study as study_lib
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import faults
from tsac_lite.run import files as files_lib
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.config import ConfigError, SACConfig
from tsac_lite.run.training import load_run, train


def _rows(run):
    return metrics_lib.MetricsLog(run / "metrics.csv").rows()


def _timeless(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


def _steps(rows):
    return [int(r["env_steps"]) for r in rows]


def _config(tiny, **overrides):
    """100 steps, episodes of 20, evaluation every 25 and a checkpoint every 40 steps."""
    return tiny(**{**dict(steps=100, warmup_steps=30, eval_every=25, checkpoint_every=40), **overrides})


def _after_row(monkeypatch, env_steps, action):
    """Call ``action()`` right after the metrics row of ``env_steps`` is written."""
    original = metrics_lib.MetricsLog.append

    def append(self, row):
        original(self, row)
        if row["env_steps"] == env_steps:
            action()

    monkeypatch.setattr(metrics_lib.MetricsLog, "append", append)
    return original


# --- polite stop ------------------------------------------------------------------------------------------------


def test_sigterm_stops_at_the_next_episode_with_a_checkpoint_and_resumes_exactly(tmp_path, tiny, monkeypatch, capsys):
    cfg = _config(tiny)
    train(cfg, tmp_path / "whole", progress=False)
    original = _after_row(monkeypatch, 50, lambda: os.kill(os.getpid(), signal.SIGTERM))
    with pytest.raises(faults.TrainingStopped) as stopped:
        train(cfg, tmp_path / "cut", progress=False)
    monkeypatch.setattr(metrics_lib.MetricsLog, "append", original)
    # The signal came at step 50, inside the third episode; the run finished it and checkpointed at step 60.
    assert stopped.value.step == 60 and "SIGTERM" in str(stopped.value)
    assert f"--resume {tmp_path / 'cut'}" in str(stopped.value)
    assert "finishing this episode" in capsys.readouterr().err
    assert ckpt_lib.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"] == 60
    assert ckpt_lib.load_checkpoint(tmp_path / "cut" / "checkpoint.prev.pt")["step"] == 40
    assert _steps(_rows(tmp_path / "cut")) == [25, 50]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the run's handlers are gone

    train(None, tmp_path / "cut", resume=True, progress=False)
    assert _timeless(_rows(tmp_path / "cut")) == _timeless(_rows(tmp_path / "whole"))


def test_a_second_signal_stops_at_once_and_keeps_the_last_checkpoint(tmp_path, tiny, monkeypatch):
    def twice():
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)

    _after_row(monkeypatch, 50, twice)
    with pytest.raises(KeyboardInterrupt) as info:
        train(_config(tiny), tmp_path / "run", progress=False)
    assert type(info.value) is KeyboardInterrupt  # not a polite stop: no checkpoint at 60
    assert ckpt_lib.load_checkpoint(tmp_path / "run" / "checkpoint.pt")["step"] == 40


def test_a_stop_file_stops_the_run(tmp_path, tiny, monkeypatch):
    stop_file = tmp_path / "STOP"
    _after_row(monkeypatch, 25, stop_file.touch)
    with pytest.raises(faults.TrainingStopped, match="stop requested") as stopped:
        train(_config(tiny), tmp_path / "run", progress=False, stop_file=stop_file)
    assert stopped.value.step == 40


def test_cli_exits_0_on_sigterm_naming_the_step_and_the_resume_command(tmp_path):
    out = tmp_path / "run"
    args = ["train", "--benchmark", "reach-v3", "--steps", "100000", "--warmup-steps", "20", "--max-episode-steps",
            "20", "--checkpoint-every", "1000", "--eval-every", "40", "--eval-episodes", "1", "--batch-size-per-task",
            "8", "--sac.hidden-sizes", "16,16", "--out", str(out), "--no-progress"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    process = subprocess.Popen([sys.executable, "-m", "tsac_lite", *args], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while not (out / "metrics.csv").exists() and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.2)
    process.send_signal(signal.SIGTERM)
    stdout, stderr = process.communicate(timeout=120)
    assert process.returncode == 0, stderr
    step = ckpt_lib.load_checkpoint(out / "checkpoint.pt")["step"]
    assert step % 20 == 0 and step >= 40
    assert f"stopped at step {step:,}" in stderr and f"--resume {out}" in stderr and "Traceback" not in stderr


def test_a_study_stops_its_runs_and_resumes(tmp_path, monkeypatch, capsys):
    from test_study import tiny_study

    study = tiny_study(steps=60)
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(study.to_dict()))
    out = tmp_path / "study"
    original = _after_row(monkeypatch, 20, lambda: os.kill(os.getpid(), signal.SIGTERM))
    assert cli.main(["study", str(spec), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "study tiny stopped" in err and "reach-v3/mtsac/seed1 (step 20)" in err and "run the same command" in err
    assert not (out / runner.STOP_FILE).exists()
    assert not (out / "reach-v3/tsac/seed1").exists()  # the second run did not start
    sessions = json.loads((out / "reach-v3/mtsac/seed1/provenance.json").read_text())["sessions"]
    assert sessions[-1]["to_step"] == 20 and "stopped" in sessions[-1]
    monkeypatch.setattr(metrics_lib.MetricsLog, "append", original)
    assert cli.main(["study", str(spec), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    assert all(study_lib.trained_steps(out / s.path) == 60 for s in study_lib.plan(study))


def test_runs_of_a_stopping_study_stop_at_their_checkpoint_and_new_runs_do_not_start(tmp_path):
    from test_study import tiny_study

    out = tmp_path / "study"
    first, second = study_lib.plan(tiny_study(steps=60))
    (out).mkdir()
    (out / runner.STOP_FILE).touch()
    assert runner.execute(first, out, state="new", progress=False)["status"] == "not started (stopping)"
    (out / runner.STOP_FILE).unlink()
    # A worker's run sees the stop file at its next episode boundary.
    original = metrics_lib.MetricsLog.append

    def append(self, row):
        original(self, row)
        (out / runner.STOP_FILE).touch()

    metrics_lib.MetricsLog.append = append
    try:
        summary = runner._execute_logged(second, "new", str(out), 1)
    finally:
        metrics_lib.MetricsLog.append = original
    assert summary == {"run": str(second.path), "status": "stopped at step 20", "steps": 20}
    assert "stopped at step 20" in (out / second.path / runner.LOG_FILE).read_text()


# --- divergence -------------------------------------------------------------------------------------------------


def _poison(monkeypatch, after_updates, what):
    """From update ``after_updates`` on, make MT-SAC's update report a NaN critic loss (``what="loss"``) or put a NaN
    into a critic weight (``what="parameter"``)."""
    original = MTSAC.update
    calls = {"n": 0}

    def update(self, batch):
        metrics = original(self, batch)
        calls["n"] += 1
        if calls["n"] >= after_updates:
            if what == "loss":
                metrics["critic_loss"] = torch.tensor(math.nan)
            else:
                with torch.no_grad():
                    next(self.critic.parameters()).view(-1)[0] = math.inf
        return metrics

    monkeypatch.setattr(MTSAC, "update", update)
    return original


@pytest.mark.parametrize("what,named", [("loss", "critic_loss"), ("parameter", "parameter critic.")])
def test_a_non_finite_loss_or_parameter_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, tiny, monkeypatch,
                                                                                         what, named):
    run = tmp_path / "run"
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the NaN actions of a poisoned policy to ./MUJOCO_LOG.TXT
    _poison(monkeypatch, after_updates=25, what=what)  # warm-up ends at 30: update 25 comes at step 55
    # Checked at the evaluation of step 50 (healthy) and the episode boundary of step 60 (not).
    with pytest.raises(faults.TrainingDiverged, match="stopped being finite between step 50 and step 60") as info:
        train(_config(tiny), run, progress=False)
    message = str(info.value)
    assert "last good checkpoint (step 40) is kept" in message and f"--resume {run}" in message
    failure = json.loads((run / "failure.json").read_text())
    assert failure["after_step"] == 50 and failure["by_step"] == 60 and failure["checkpoint_step"] == 40
    assert any(q.startswith(named) for q in failure["quantities"])
    state = ckpt_lib.load_checkpoint(run / "checkpoint.pt")
    assert state["step"] == 40
    assert all(torch.isfinite(v).all() for v in state["agent"]["modules"].values() if v.is_floating_point())
    assert _steps(_rows(run)) == [25, 50]  # no row records the divergence
    assert all(r["critic_loss"] in ("", "nan") or math.isfinite(float(r["critic_loss"])) for r in _rows(run))


def test_a_diverged_run_resumes_with_changed_optimisation_settings_only(tmp_path, tiny, monkeypatch, capsys):
    run = tmp_path / "run"
    cfg = _config(tiny)
    original = _poison(monkeypatch, after_updates=25, what="loss")
    with pytest.raises(faults.TrainingDiverged):
        train(cfg, run, progress=False)
    monkeypatch.setattr(MTSAC, "update", original)
    # What the run is may not change, even now; the error names what may.
    with pytest.raises(ConfigError, match="after its divergence only 'steps' and precision, sac.actor_lr.*seed: 1 -> 2"
                       ):
        train(_config(tiny, seed=2), run, resume=True)
    changed = _config(tiny, sac=SACConfig(hidden_sizes=(32, 32), critic_lr=1e-4, grad_clip=10.0))
    train(changed, run, resume=True, progress=False)
    assert _steps(_rows(run)) == [25, 50, 75, 100]
    saved = json.loads((run / "config.json").read_text())
    assert saved["sac"]["critic_lr"] == 1e-4 and saved["sac"]["grad_clip"] == 10.0
    resumed = json.loads((run / "failure.json").read_text())["resumed_with"]
    assert resumed[0]["changes"] == ["sac.critic_lr: 0.0003 -> 0.0001", "sac.grad_clip: None -> 10.0"]
    agent = load_run(run).agent
    assert agent.optimizers["critic"].param_groups[0]["lr"] == 1e-4  # the checkpoint's Adam state, the new rate
    assert agent.optimizers["actor"].param_groups[0]["lr"] == 3e-4


def test_cli_exits_1_on_divergence_with_the_message(tmp_path, monkeypatch, capsys):
    from conftest import short_cli_run

    _poison(monkeypatch, after_updates=1, what="loss")
    assert cli.main(short_cli_run("mtsac", tmp_path / "run", benchmark="reach-v3")) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: training diverged: critic_loss") and "Traceback" not in err


def test_the_divergence_check_changes_nothing_a_healthy_run_computes(tmp_path, tiny, monkeypatch):
    """The check reads the metrics and parameters; it must not move any random stream or value."""
    cfg = _config(tiny)
    train(cfg, tmp_path / "checked", progress=False)
    monkeypatch.setattr(faults.DivergenceCheck, "check", lambda *args, **kwargs: None)
    train(cfg, tmp_path / "unchecked", progress=False)
    assert _timeless(_rows(tmp_path / "checked")) == _timeless(_rows(tmp_path / "unchecked"))


# --- torn and damaged files -------------------------------------------------------------------------------------


def test_a_damaged_checkpoint_is_refused_and_resume_falls_back_to_the_previous_one(tmp_path, tiny, capsys):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    train(_config(tiny), whole, progress=False)
    train(_config(tiny, steps=80), cut, progress=False)  # checkpoints at 40 and 80
    path = cut / "checkpoint.pt"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a copy cut short
    with pytest.raises(ckpt_lib.CheckpointError, match="checkpoint.pt is cut short"):
        ckpt_lib.load_checkpoint(path)
    train(_config(tiny), cut, resume=True, progress=False)
    assert "checkpoint.pt is cut short" in capsys.readouterr().err
    assert _timeless(_rows(cut)) == _timeless(_rows(whole))  # resumed exactly from step 40


def test_a_checkpoint_whose_content_changed_fails_its_checksum(tmp_path, tiny):
    train(_config(tiny, steps=40), tmp_path / "run", progress=False)
    path = tmp_path / "run" / "checkpoint.pt"
    data = bytearray(path.read_bytes())
    data[-100] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ckpt_lib.CheckpointError, match="does not match its checksum"):
        ckpt_lib.load_checkpoint(path)


def test_no_loadable_checkpoint_is_a_clear_error(tmp_path, tiny, capsys):
    run = tmp_path / "run"
    train(_config(tiny, steps=80), run, progress=False)
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        (run / name).write_bytes(b"TSAC-LITE-CHECKPOINT 2 sha256=00 bytes=5\nabc")
    assert cli.main(["train", "--resume", str(run), "--steps", "100", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no checkpoint of the run can be loaded") and "Traceback" not in err
    assert "checkpoint.prev.pt is cut short" in err and "metrics.csv stays readable" in err
    assert _steps(_rows(run)) == [25, 50, 75, 80]


def test_a_checkpoint_without_a_header_still_loads(tmp_path):
    """Checkpoints written before the header existed (format 1: torch.save's bytes alone)."""
    torch.save({"step": 7}, tmp_path / "old.pt")
    assert ckpt_lib.load_checkpoint(tmp_path / "old.pt") == {"step": 7}
    (tmp_path / "torn.pt").write_bytes((tmp_path / "old.pt").read_bytes()[:40])
    with pytest.raises(ckpt_lib.CheckpointError, match="torn.pt cannot be loaded"):
        ckpt_lib.load_checkpoint(tmp_path / "torn.pt")


def test_a_torn_last_metrics_row_is_left_out_and_a_resume_rewrites_it(tmp_path, tiny, monkeypatch, capsys):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    train(_config(tiny), whole, progress=False)

    def die():
        with (cut / "metrics.csv").open("a") as f:  # the process dies while writing the row of step 75
            f.write("75,75,1.5,12.0,0.0")
        raise KeyboardInterrupt

    _after_row(monkeypatch, 50, die)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tiny), cut, progress=False)
    with pytest.warns(metrics_lib.TornRowWarning, match="metrics.csv: its last row is cut short"):
        rows = _rows(cut)
    assert _steps(rows) == [25, 50]
    with pytest.warns(metrics_lib.TornRowWarning):
        assert list(metrics_lib.load_metrics(cut)["env_steps"]) == [25, 50]
    monkeypatch.undo()
    train(None, cut, resume=True, progress=False)
    assert "dropped its last row, which was cut short" in capsys.readouterr().err
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _timeless(_rows(cut)) == _timeless(_rows(whole))


def test_a_damaged_row_inside_metrics_is_an_error_naming_the_line(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("env_steps,eval_success\n10,0.5\n20\n30,0.7\n")
    with pytest.raises(metrics_lib.MetricsError, match=r"metrics.csv, line 3: 1 fields where the header has 2"):
        metrics_lib.MetricsLog(path).rows()


# --- failed writes ----------------------------------------------------------------------------------------------


def test_a_failed_checkpoint_write_leaves_the_previous_one_loadable(tmp_path, tiny, monkeypatch, capsys):
    run = tmp_path / "run"
    real_fsync, calls = os.fsync, {"n": 0}

    def fsync(fd):
        calls["n"] += 1
        if calls["n"] == 2:  # the second checkpoint (step 80): the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real_fsync(fd)

    monkeypatch.setattr(ckpt_lib.os, "fsync", fsync)
    with pytest.raises(files_lib.RunWriteError, match="No space left on device; the previous checkpoint.pt is intact"):
        train(_config(tiny), run, progress=False)
    assert ckpt_lib.load_checkpoint(run / "checkpoint.pt")["step"] == 40
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.pt", "config.json", "metrics.csv"]  # no .tmp left
    monkeypatch.undo()
    assert cli.main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert _steps(_rows(run)) == [25, 50, 75, 100]


def test_a_failed_metrics_write_is_a_clear_error(tmp_path, monkeypatch):
    log = metrics_lib.MetricsLog(tmp_path / "metrics.csv")
    log.append({"env_steps": 10, "eval_success": 0.5})

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(metrics_lib.csv.DictWriter, "writerow", full)
    with pytest.raises(files_lib.RunWriteError, match="could not append to .*metrics.csv: No space left on device"):
        log.append({"env_steps": 20, "eval_success": 0.6})
    monkeypatch.undo()
    assert log.rows() == [{"env_steps": "10", "eval_success": "0.5"}]


def test_a_metrics_row_with_other_columns_is_refused_naming_both_lists(tmp_path):
    log = metrics_lib.MetricsLog(tmp_path / "metrics.csv")
    log.append({"env_steps": 1, "eval_success": 0.5})
    both = r"\['eval_success', 'env_steps'\].*\['env_steps', 'eval_success'\]"
    with pytest.raises(metrics_lib.MetricsError, match=both):
        log.append({"eval_success": 0.5, "env_steps": 2})  # the same columns in another order
    assert log.rows() == [{"env_steps": "1", "eval_success": "0.5"}]


def test_ctrl_c_in_a_terminal_stops_a_two_worker_study_politely(tmp_path):
    """A terminal's Ctrl-C reaches every process of its group. The study's own process answers it (each run stops at
    its next checkpoint); a worker with no run left must not die of it and take the others down with the pool."""
    from test_study import TINY

    study = {"name": "ctrl-c", "benchmarks": ["reach-v3"], "seeds": [1], "steps": 400, "overrides": TINY,
             "methods": {"fast": {"algo": "mtsac"}, "slow": {"algo": "mtsac", "utd_ratio": 50}}}
    spec, out = tmp_path / "s.json", tmp_path / "study"
    spec.write_text(json.dumps(study))
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([sys.executable, "-m", "tsac_lite", "study", str(spec), "--out", str(out), "--workers",
                                "2", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=env, start_new_session=True)  # its own process group, as a terminal gives it
    fast, slow = out / "reach-v3/fast/seed1", out / "reach-v3/slow/seed1"

    def finished(run):
        path = run / "provenance.json"
        return path.exists() and "finished" in json.loads(path.read_text())["sessions"][-1]

    deadline = time.monotonic() + 240
    while not (finished(fast) and (slow / "metrics.csv").exists()) and time.monotonic() < deadline:
        assert process.poll() is None, process.communicate()[1]
        time.sleep(0.2)
    assert not finished(slow), "the slow run finished before the test could stop it: make it slower"
    os.killpg(process.pid, signal.SIGINT)  # what Ctrl-C in the terminal does: the whole group
    _, stderr = process.communicate(timeout=240)
    assert process.returncode == 0, stderr
    assert "study ctrl-c stopped" in stderr and "reach-v3/slow/seed1 (step" in stderr and "died" not in stderr
    session = json.loads((slow / "provenance.json").read_text())["sessions"][-1]
    assert "stopped" in session and ckpt_lib.find_checkpoint(slow)[0]["step"] == session["to_step"]
