import dataclasses
import json

import numpy as np
import pytest
import torch
import tyro
from conftest import TIMING_COLUMNS, short_cli_run

from tsac_lite import cli
from tsac_lite.run import checkpoint as ckpt_lib
from tsac_lite.run import evaluation, training
from tsac_lite.run import metrics as metrics_lib
from tsac_lite.run.config import ConfigError, TrainConfig
from tsac_lite.run.envs import Step
from tsac_lite.run.evaluation import evaluate
from tsac_lite.run.training import train


class ScriptedEnv:
    """Two tasks; task 0 succeeds at step 2 only (then fails again), task 1 never; episodes of 4 steps."""

    num_tasks = 2

    def __init__(self):
        self.t = np.zeros(2, dtype=int)

    def reset(self, mask=None):
        mask = np.ones(2, bool) if mask is None else mask
        self.t[mask] = 0
        return np.zeros((2, 3), np.float32)

    def step(self, actions):
        self.t += 1
        success = np.array([float(self.t[0] == 2), 0.0], np.float32)
        return Step(obs=np.zeros((2, 3), np.float32), reward=np.ones(2, np.float32), sparse_reward=success,
                    terminated=np.zeros(2, bool), truncated=self.t >= 4)


class ZeroAgent:
    def act(self, obs, deterministic=False):
        assert deterministic
        return np.zeros((len(obs), 4), np.float32)


def test_evaluation_counts_success_at_any_step():
    result = evaluate(ZeroAgent(), ScriptedEnv(), episodes=3)
    np.testing.assert_array_equal(result["success"], [1.0, 0.0])
    np.testing.assert_array_equal(result["return"], [4.0, 4.0])


def _timeless(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.mark.parametrize("algo,precision,benchmark", [("mtsac", "fp32", "MT10"), ("tsac", "fp32", "MT10"),
                                                     ("tsac", "bf16", "reach-v3")])
def test_killed_run_resumes_exactly(tmp_path, tiny, monkeypatch, algo, precision, benchmark):
    """An interrupted-and-resumed run writes the same metrics as an uninterrupted one (timing columns aside)."""
    cfg = tiny(algo=algo, benchmark=benchmark, steps=100, warmup_steps=30, eval_every=25, checkpoint_every=40,
               precision=precision)
    train(cfg, tmp_path / "whole", progress=False)

    original_append = metrics_lib.MetricsLog.append

    def append_then_die(self, row):
        original_append(self, row)
        if row["env_steps"] == 75:  # after the checkpoint at 40 (and the next at 80 has not happened yet)
            raise KeyboardInterrupt

    monkeypatch.setattr(metrics_lib.MetricsLog, "append", append_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "cut", progress=False)
    monkeypatch.setattr(metrics_lib.MetricsLog, "append", original_append)
    cut = metrics_lib.MetricsLog(tmp_path / "cut" / "metrics.csv").rows()
    assert [int(r["env_steps"]) for r in cut] == [25, 50, 75]
    assert ckpt_lib.load_checkpoint(tmp_path / "cut" / "checkpoint.pt")["step"] == 40

    train(None, tmp_path / "cut", resume=True, progress=False)
    whole = metrics_lib.MetricsLog(tmp_path / "whole" / "metrics.csv").rows()
    cut = metrics_lib.MetricsLog(tmp_path / "cut" / "metrics.csv").rows()
    assert [int(r["env_steps"]) for r in cut] == [25, 50, 75, 100]
    assert _timeless(cut) == _timeless(whole)
    task = "push-v3" if benchmark == "MT10" else benchmark
    temperature = {"mtsac": f"alpha/{task}", "tsac": f"alpha_acp/{task}"}[algo]
    assert {"eval_success", "eval_success/reach-v3", temperature, "critic_loss", "train_return",
            "steps_per_second"} <= set(whole[0])
    assert whole[0]["critic_loss"] == "" and whole[-1]["critic_loss"] != ""  # no update before the warm-up ends


def test_buffer_holds_true_last_observations_and_no_terminal_on_truncation(tmp_path, tiny):
    cfg = tiny(steps=60, warmup_steps=59, max_episode_steps=20, checkpoint_every=20)
    train(cfg, tmp_path / "run", progress=False)
    buf = ckpt_lib.load_checkpoint(tmp_path / "run" / "checkpoint.pt")["buffer"]
    assert buf["size"] == 60 and not buf["terminal"].any()  # three truncations, none terminal
    obs, next_obs = buf["obs"][0], buf["next_obs"][0]
    inside = [t for t in range(59) if (t + 1) % 20]  # next_obs[t] == obs[t+1] within episodes
    np.testing.assert_array_equal(next_obs[inside], obs[[t + 1 for t in inside]])
    for t in (19, 39):  # at a truncation the stored next obs is the episode's last, not the reset obs
        assert np.abs(next_obs[t, :3] - obs[t, :3]).max() < 0.05
        assert not np.allclose(next_obs[t], obs[t + 1])


def test_resume_with_a_different_config_is_an_error(tmp_path, tiny):
    train(tiny(steps=50, warmup_steps=10, checkpoint_every=20, eval_every=50), tmp_path / "r", progress=False)
    with pytest.raises(ConfigError, match="seed: 1 -> 2"):
        train(tiny(steps=50, warmup_steps=10, checkpoint_every=20, eval_every=50, seed=2), tmp_path / "r",
              resume=True)
    with pytest.raises(FileExistsError, match="already holds a run"):
        train(tiny(), tmp_path / "r")
    # A longer horizon is allowed: it extends the run.
    train(tiny(steps=60, warmup_steps=10, checkpoint_every=20, eval_every=50), tmp_path / "r", resume=True,
          progress=False)
    rows = metrics_lib.MetricsLog(tmp_path / "r" / "metrics.csv").rows()
    assert [int(r["env_steps"]) for r in rows] == [50, 60]
    assert json.loads((tmp_path / "r" / "config.json").read_text())["steps"] == 60
    with pytest.raises(ConfigError, match="steps: 30 is below the 60 steps"):
        train(tiny(steps=30, warmup_steps=10, checkpoint_every=20, eval_every=50), tmp_path / "r", resume=True)
    assert json.loads((tmp_path / "r" / "config.json").read_text())["steps"] == 60  # nothing lost


def test_cli_trains_and_resumes(tmp_path, capsys):
    out = tmp_path / "cli"
    args = ["train", "--benchmark", "reach-v3", "--steps", "40", "--warmup-steps", "20", "--max-episode-steps", "20",
            "--checkpoint-every", "20", "--eval-every", "40", "--eval-episodes", "1", "--batch-size-per-task", "8",
            "--sac.hidden-sizes", "16,16", "--out", str(out), "--no-progress"]
    assert cli.main(args) == 0
    saved = json.loads((out / "config.json").read_text())
    assert saved["sac"]["hidden_sizes"] == [16, 16] and saved["steps"] == 40
    assert len(metrics_lib.MetricsLog(out / "metrics.csv").rows()) == 1
    assert cli.main(["train", "--resume", str(out), "--no-progress"]) == 0  # complete: nothing left to do
    assert cli.main(["train", "--resume", str(out), "--seed", "9"]) == 2
    assert "seed: 1 -> 9" in capsys.readouterr().err


@pytest.mark.parametrize("args, message", [
    (["--steps", "-3"], "steps: -3 must be positive"),
    (["--steps", "ten"], "Error parsing --steps: invalid literal for int() with base 10: 'ten'"),
    (["--benchmark", "reach"], "unknown benchmark 'reach'"),
    (["--device", "tpu"], "device: 'tpu'"),
    (["--batch-size-per-task", "5000", "--buffer-capacity", "100"], "larger than the buffer"),
    (["--sac.gamma", "1.5"], "sac.gamma: 1.5"),
])
def test_cli_errors_name_the_bad_value(tmp_path, capsys, args, message):
    assert cli.main(["train", "--out", str(tmp_path / "x"), *args]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing is written for a rejected config


def test_cli_resume_of_a_missing_run(tmp_path, capsys):
    assert cli.main(["train", "--resume", str(tmp_path / "none")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_cli_evaluate_scores_a_run_as_its_last_evaluation_did(tmp_path, tiny, capsys):
    """Under fixed goals an evaluation is deterministic: evaluating the final checkpoint, or the policy an export
    holds, gives the run's last evaluation again."""
    from tsac_lite.run import policy

    run = tmp_path / "r"
    train(tiny(steps=40, warmup_steps=20, checkpoint_every=20, eval_every=20, goals="fixed"), run, progress=False)
    last = metrics_lib.MetricsLog(run / "metrics.csv").rows()[-1]
    capsys.readouterr()
    assert cli.main(["evaluate", str(run)]) == 0
    out = capsys.readouterr().out
    assert "trained 40 steps per task; 1 episode(s) per task" in out and "reach-v3" in out
    assert "v2 rewards, success test 'standard'" in out
    assert f"mean success {float(last['eval_success']):.3f} over 1 tasks" in out
    assert f"mean return {float(last['eval_return']):.1f}" in out
    exported = tmp_path / "exported"
    exported.mkdir()
    (exported / "config.json").write_text((run / "config.json").read_text())
    assert policy.export_run_policy(run, exported) is not None
    assert cli.main(["evaluate", str(exported), "--episodes", "2"]) == 0
    out = capsys.readouterr().out
    assert "2 episode(s) per task" in out and f"mean return {float(last['eval_return']):.1f}" in out
    assert cli.main(["evaluate", str(run), "--episodes", "0"]) == 2
    assert "--episodes 0: give at least 1" in capsys.readouterr().err
    assert cli.main(["evaluate", str(run), "--success", "v1"]) == 2
    assert "success: 'v1' is not one of ['standard', 'reward_version']" in capsys.readouterr().err
    assert cli.main(["evaluate", str(tmp_path / "none")]) == 2
    assert "is not a run directory" in capsys.readouterr().err


def test_cli_evaluate_scores_with_the_success_test_asked_for(tmp_path, tiny, capsys, monkeypatch):
    """--success changes the test the evaluation scores with: every env the evaluation builds gets it, the run's
    other settings (here its v1 rewards) stay, and without the flag the run's own test is used."""
    run = tmp_path / "r"
    train(tiny(steps=40, warmup_steps=20, checkpoint_every=20, eval_every=40, goals="fixed", reward_version="v1"),
          run, progress=False)
    seen = []
    real = evaluation.MultiTaskEnv

    def spy(*args, **kwargs):
        seen.append(kwargs["success"])
        return real(*args, **kwargs)

    monkeypatch.setattr(evaluation, "MultiTaskEnv", spy)
    capsys.readouterr()
    assert cli.main(["evaluate", str(run), "--success", "reward_version"]) == 0
    assert "v1 rewards, success test 'reward_version'" in capsys.readouterr().out
    assert seen and set(seen) == {"reward_version"}
    assert cli.main(["evaluate", str(run)]) == 0
    assert seen[-1] == "standard"


def test_load_run_restores_the_policy_and_buffer(tmp_path, tiny):
    train(tiny(steps=40, warmup_steps=20, checkpoint_every=20, eval_every=40), tmp_path / "r", progress=False)
    run = training.load_run(tmp_path / "r")
    assert run.task_names == ["reach-v3"] and run.config.steps == 40 and run.step == 40
    assert len(run.buffer) == 40
    assert run.agent.act(np.zeros((1, 40), np.float32), deterministic=True).shape == (1, 4)
    # A run trained on a GPU (its config names cuda) loads on this machine's CPU when asked to.
    config = json.loads((tmp_path / "r/config.json").read_text())
    (tmp_path / "r/config.json").write_text(json.dumps({**config, "device": "cuda"}))
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="trained on 'cuda', which is not here .*--device cpu"):
            training.load_run(tmp_path / "r")
    on_cpu = training.load_run(tmp_path / "r", device="cpu")
    assert on_cpu.config.device == "cpu" and {p.device.type for p in on_cpu.agent.parameters()} == {"cpu"}
    with pytest.raises(ConfigError, match="device: 'tpu' is not a torch device"):
        training.load_run(tmp_path / "r", device="tpu")


@pytest.mark.parametrize("algo", ["care", "tsac-care", "softmod", "pcgrad"])
def test_every_other_algorithm_trains_resumes_and_logs_on_mt10(tmp_path, algo):
    out = tmp_path / algo  # mtsac and tsac: test_killed_run_resumes_exactly
    assert cli.main(short_cli_run(algo, out, steps=20, episode=10)) == 0
    assert cli.main(["train", "--resume", str(out), "--steps", "30", "--no-progress"]) == 0
    rows = metrics_lib.MetricsLog(out / "metrics.csv").rows()
    assert [int(r["env_steps"]) for r in rows] == [20, 30] and "eval_success/window-close-v3" in rows[0]


def test_tensorboard_scalars_match_metrics_and_a_resume_does_not_repeat_them(tmp_path, tiny, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = tiny(steps=100, warmup_steps=30, eval_every=25, checkpoint_every=40)
    original = metrics_lib.MetricsLog.append

    def append_then_die(self, row):
        original(self, row)
        if row["env_steps"] == 75:  # rows 50 and 75 come after the checkpoint at 40: the resume rewrites them
            raise KeyboardInterrupt

    monkeypatch.setattr(metrics_lib.MetricsLog, "append", append_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "run", progress=False, tensorboard=True)
    monkeypatch.setattr(metrics_lib.MetricsLog, "append", original)
    assert cli.main(["train", "--resume", str(tmp_path / "run"), "--tensorboard", "--no-progress"]) == 0
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard")).Reload()
    assert {"eval/eval_success", "eval/eval_success/reach-v3", "train/critic_loss", "train/alpha/reach-v3"} <= set(
        events.Tags()["scalars"])
    rows = metrics_lib.MetricsLog(tmp_path / "run" / "metrics.csv").rows()
    logged = events.Scalars("train/critic_loss")
    assert [e.step for e in logged] == [50, 75, 100]  # once each, the first row (no update yet) has no value
    assert [e.value for e in logged] == pytest.approx([float(r["critic_loss"]) for r in rows[1:]])
    assert training.tensorboard_tag("steps_per_second") == "train/steps_per_second"


def test_train_or_resume_goes_on_with_the_same_run_and_starts_anew_when_fresh(tmp_path, tiny):
    from tsac_lite.run.config import checkpoint_interval

    assert checkpoint_interval(1_000, 150) == 900 and checkpoint_interval(100, 150) == 150
    run = tmp_path / "run"
    training.train_or_resume(tiny(steps=40, warmup_steps=20, eval_every=20, checkpoint_every=20), run, progress=False)
    # The same settings, a longer horizon: a resume that keeps the first rows.
    training.train_or_resume(tiny(steps=60, warmup_steps=20, eval_every=20, checkpoint_every=20), run, progress=False)
    rows = metrics_lib.MetricsLog(run / "metrics.csv").rows()
    assert [int(r["env_steps"]) for r in rows] == [20, 40, 60]
    # The same run asked for fewer steps is kept, even when fresh: a shorter re-run must not wipe a longer one.
    with pytest.raises(ConfigError, match="set to train for steps=60, more than steps=40.*another folder"):
        training.train_or_resume(tiny(steps=40, warmup_steps=20, eval_every=20, checkpoint_every=20), run,
                                 progress=False)
    assert len(metrics_lib.MetricsLog(run / "metrics.csv").rows()) == 3
    changed = tiny(steps=40, warmup_steps=20, eval_every=20, checkpoint_every=20, seed=2)
    with pytest.raises(ConfigError, match="seed: 1 -> 2.*fresh=True"):
        training.train_or_resume(changed, run, fresh=False, progress=False)
    assert json.loads((run / "config.json").read_text())["seed"] == 1  # nothing lost
    with pytest.raises(ConfigError, match="warmup_steps"):
        training.train_or_resume(tiny(steps=20, warmup_steps=20), run, progress=False)
    assert json.loads((run / "config.json").read_text())["seed"] == 1
    training.train_or_resume(changed, run, progress=False)
    assert json.loads((run / "config.json").read_text())["seed"] == 2
    assert [int(r["env_steps"]) for r in metrics_lib.MetricsLog(run / "metrics.csv").rows()] == [20, 40]


def test_cli_flags_come_from_the_config_with_its_docstrings_as_help(capsys):
    assert cli.main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--sac.hidden-sizes" in text and "--tsac.budget" in text and "--care.num-encoders" in text
    assert "Training length in steps per task" in text  # TrainConfig.steps' docstring
    for spelling in (["16,16"], ["16", "16"]):
        parsed = cli.parse(["train", "--out", "x", "--sac.hidden-sizes", *spelling, "--tsac.acp-temperature-fixed"])
        assert parsed.config.sac.hidden_sizes == (16, 16) and parsed.config.tsac.acp_temperature_fixed
    assert cli.main(["train", "--steps", "10"]) == 2
    assert "exactly one of --out" in capsys.readouterr().err


def test_cli_help_names_each_default_once(capsys):
    """A flag whose default None stands for something says what, once, with a plain metavar."""
    for command, said in (("study", ["[STUDY]", "--out PATH", "(default: one per core)"]),
                          ("video", ["RUN", "--steps INT", "(default: RUN/rollout.mp4)"])):
        assert cli.main([command, "--help"]) == 0
        text = capsys.readouterr().out
        assert "{None}" not in text and "(default: None)" not in text and ". (default:" in text
        assert all(s in text for s in said), command


@dataclasses.dataclass
class _Wrapped:
    width: int = 1
    """Hidden width ('wide' means 256, 'narrow'
    (the default) 64), per layer.

    A second paragraph."""


def test_cli_help_prints_a_docstring_as_prose(capsys, monkeypatch):
    """cli._join_docstring_lines: a field docstring's lines print joined, a continuation line that starts with a
    bracket too, and its paragraphs stay apart."""
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        tyro.cli(_Wrapped, args=["--help"])
    lines = [line.strip(" │") for line in capsys.readouterr().out.splitlines()]
    assert "--width INT  Hidden width ('wide' means 256, 'narrow' (the default) 64), per layer." in lines
    assert "A second paragraph. (default: 1)" in lines


def test_train_or_resume_validates_each_config_once(tmp_path, tiny, monkeypatch):
    """A start validates the config it is given once, whether it trains anew or resumes (and on a resume the saved
    config once as well), however many layers it passes through."""
    validated = []
    real = TrainConfig.validate

    def counting(self):
        validated.append(id(self))
        return real(self)

    monkeypatch.setattr(TrainConfig, "validate", counting)
    cfg = tiny(steps=40, warmup_steps=20, eval_every=20, checkpoint_every=20)
    training.train_or_resume(cfg, tmp_path / "r", progress=False)
    assert validated.count(id(cfg)) == 1
    validated.clear()
    longer = tiny(steps=60, warmup_steps=20, eval_every=20, checkpoint_every=20)
    training.train_or_resume(longer, tmp_path / "r", progress=False)
    assert validated.count(id(longer)) == 1
    assert len(validated) == len(set(validated)) == 2  # the given config and the saved one, once each
