"""Studies: planning, a two-run study on this machine and its resume, export, provenance, the CLI and Ray."""

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import TIMING_COLUMNS
from crossmachine import this_machine

from tsac_lite import cli
from tsac_lite.algos.editing import EDITING_FUNCTIONS
from tsac_lite.experiments import runner, study_curves, study_record
from tsac_lite.experiments import study as study_lib
from tsac_lite.experiments.catalogue import STUDIES, load_study
from tsac_lite.experiments.export import export
from tsac_lite.experiments.sessions import read_sessions, write_sessions
from tsac_lite.run.config import ConfigError, TrainConfig, from_dict, resume_differences, with_overrides
from tsac_lite.run.rundir import RunDir

TINY = {"warmup_steps": 20, "max_episode_steps": 20, "eval_every": 20, "checkpoint_every": 20, "eval_episodes": 1,
        "batch_size_per_task": 4, "buffer_capacity": 1_000, "sac.hidden_sizes": [16, 16]}


def tiny_study(steps=40, **kwargs):
    fields = dict(name="tiny", methods=["mtsac", "tsac"], benchmarks=["reach-v3"], seeds=[1], steps=steps,
                  overrides=TINY)
    fields.update(kwargs)
    return study_lib.Study(**fields)


def test_with_overrides_replaces_nested_fields_and_names_bad_paths():
    cfg = with_overrides(TrainConfig(), {"steps": 7, "sac.hidden_sizes": [8, 8], "tsac.editing": "equal"})
    assert (cfg.steps, cfg.sac.hidden_sizes, cfg.tsac.editing) == (7, (8, 8), "equal")
    assert TrainConfig().steps != 7  # the original is untouched
    with pytest.raises(ConfigError, match="'stepz' is not a field of TrainConfig.*'steps'"):
        with_overrides(TrainConfig(), {"stepz": 1})
    with pytest.raises(ConfigError, match="'tau2' is not a field of SACConfig"):
        with_overrides(TrainConfig(), {"sac.tau2": 1})
    with pytest.raises(ConfigError, match="'soc' is not a section of TrainConfig"):
        with_overrides(TrainConfig(), {"soc.tau": 1})


def test_plan_expands_every_combination_seed_major_with_overrides_in_order():
    study = study_lib.Study("s", {"a": {"algo": "mtsac"}, "b": {"algo": "tsac", "sac.tau": 0.01}},
                            ["reach-v3", "push-v3"], [1, 2], 100, overrides={**TINY, "sac.tau": 0.02})
    specs = study_lib.plan(study)
    assert [(s.benchmark, s.seed, s.method) for s in specs] == [
        (b, seed, m) for seed in (1, 2) for b in ("reach-v3", "push-v3") for m in ("a", "b")]
    by = {(s.benchmark, s.seed, s.method): s for s in specs}
    assert by["push-v3", 2, "b"].config.sac.tau == 0.01  # the method's override wins over the study's
    assert by["push-v3", 2, "a"].config.sac.tau == 0.02
    assert by["push-v3", 2, "a"].config.seed == 2 and by["push-v3", 2, "a"].config.steps == 100
    assert str(by["push-v3", 2, "b"].path) == "push-v3/b/seed2"
    assert study_lib.Study("s", ["tsac"], ["MT10"], [1], 10).methods == {"tsac": {"algo": "tsac"}}


def test_plan_rejects_bad_studies_before_training(tmp_path):
    with pytest.raises(ConfigError, match="tsac on reach-v3 seed 1: warmup_steps"):
        study_lib.plan(tiny_study(methods=["tsac"], steps=10))  # warm-up (20) longer than the run
    with pytest.raises(ConfigError, match="method 'x' must set 'algo'"):
        study_lib.plan(tiny_study(methods={"x": {"seed": 3}}))
    with pytest.raises(ConfigError, match="algo: 'sac2' is not one of"):
        study_lib.plan(tiny_study(methods=["sac2"]))
    with pytest.raises(ConfigError, match="must each name at least one"):
        study_lib.plan(tiny_study(seeds=[]))
    with pytest.raises(ConfigError, match=r"seeds names \['1'\] more than once"):
        study_lib.plan(tiny_study(seeds=[1, 2, 1]))
    with pytest.raises(ConfigError, match="unknown key\\(s\\) \\['seed'\\]"):
        study_lib.Study.from_dict({"name": "x", "methods": ["tsac"], "benchmarks": ["MT10"], "seed": [1], "steps": 1})
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ConfigError, match="not valid JSON"):
        load_study(bad)
    with pytest.raises(ConfigError, match="neither a built-in study .*'cpu-mt10'"):
        load_study("no-such-study")
    for workers in (0, -2):  # 0 is not "one per core": that is None
        with pytest.raises(ValueError, match=f"workers={workers}: a study needs at least 1 worker"):
            runner.run_local(tiny_study(), tmp_path / "none", workers=workers, progress=False)
    assert not (tmp_path / "none").exists()


def test_the_study_file_in_the_docs_plans():
    docs = (Path(__file__).resolve().parents[1] / "docs" / "studies.md").read_text()
    (example,) = re.findall(r"```json\n(.*?)```", docs, flags=re.S)
    specs = study_lib.plan(study_lib.Study.from_dict(json.loads(example)))
    assert len(specs) == 9 and {s.config.algo for s in specs} == {"mtsac", "tsac-care"}
    assert {s.config.tsac.acp_init_temperature for s in specs if s.method == "tsac-alpha-1"} == {1.0}
    assert {s.config.sac.hidden_sizes for s in specs} == {(256, 256, 256)}


def test_a_catalogue_method_list_joins_its_sets_in_order_and_refuses_a_label_twice():
    from tsac_lite.experiments import catalogue

    joined = catalogue._methods(["TABLE1_METHODS", {"methods": {"mtsac-one-hot": "MTSAC_ONE_HOT"}}])
    assert list(joined) == ["tsac", "care", "mtsac", "mtsac-one-hot"]
    assert joined["mtsac"] == {"algo": "mtsac", "one_hot_input": False} and joined["mtsac-one-hot"] == {"algo": "mtsac"}
    assert STUDIES["table1-mt10-cpu"].methods["mtsac-one-hot"] == {"algo": "mtsac", "one_hot_input": True}
    with pytest.raises(ValueError, match=r"\['mtsac'\] given twice"):
        catalogue._methods(["TABLE1_METHODS", {"methods": {"mtsac": "MTSAC_ONE_HOT"}}])


def test_builtin_studies_plan_and_match_the_paper():
    for name, study in STUDIES.items():
        assert study_lib.plan(study), name
    short, long = STUDIES["paper-short"], STUDIES["paper-long"]
    assert (short.steps, long.steps) == (150_000, 1_000_000)
    assert len(short.seeds) == len(long.seeds) == 4  # "the mean over 4 runs" (Fig. 5 caption)
    assert set(short.methods) == set(study_curves.PAPER_LABELS)
    assert study_lib.plan(short)[0].config.sac.hidden_sizes == TrainConfig().sac.hidden_sizes
    assert list(STUDIES["paper-editing"].methods) == list(EDITING_FUNCTIONS)  # one method per editing function
    for paper_study in (short, long, STUDIES["paper-editing"]):
        for spec in study_lib.plan(paper_study):
            cfg = spec.config
            assert (cfg.goals, cfg.reward_normalization, cfg.reward_version, cfg.max_episode_steps) == (
                "fixed", "running_std", "v1", 150)
            if spec.method in ("tsac", *STUDIES["paper-editing"].methods):
                assert cfg.algo == "tsac-care"  # the paper's TSAC builds upon CARE


def test_local_study_runs_skips_resumes_and_exports(tmp_path):
    out = tmp_path / "study"
    first = runner.run_local(tiny_study(), out, workers=2, progress=False)
    assert sorted((r["run"], r["status"], r["steps"]) for r in first) == [
        ("reach-v3/mtsac/seed1", "trained", 40), ("reach-v3/tsac/seed1", "trained", 40)]
    assert json.loads((out / "study.json").read_text())["name"] == "tiny"
    again = runner.run_local(tiny_study(), out, workers=2, progress=False)
    assert {r["status"] for r in again} == {"skipped (complete)"}
    # A longer horizon resumes every run from its checkpoint; one worker runs them in this process.
    longer = runner.run_local(tiny_study(steps=60), out, workers=1, progress=False)
    assert {(r["status"], r["steps"]) for r in longer} == {("resumed", 60)}
    sessions = json.loads((out / "reach-v3/tsac/seed1/provenance.json").read_text())["sessions"]
    assert [(s["from_step"], s["to_step"]) for s in sessions] == [(0, 40), (40, 60)]
    assert sessions[0]["packages"]["torch"] and "CPUs" in sessions[0]["machine"]
    assert [r["state"] for r in _states(tiny_study(steps=60), out)] == ["complete", "complete"]
    # The export holds the small files only, and reads back as the same curves.
    dest = export(out, tmp_path / "export")
    assert not list(dest.rglob("checkpoint.pt")) and len(list(dest.rglob("metrics.csv"))) == 2
    a, b = study_curves.load_curves(out), study_curves.load_curves(dest)
    assert a.keys() == b.keys() and all((a[k].success == b[k].success).all() for k in a)
    assert [r["steps"] for r in study_record.provenance_table(dest)] == [60, 60]
    assert "max_episode_steps: 150 -> 20" in study_record.reduced_settings(dest)


def test_a_run_killed_between_its_last_row_and_its_final_checkpoint_is_resumed_not_skipped(tmp_path):
    import shutil

    from tsac_lite.run.checkpoint import CHECKPOINT_FILE, PREVIOUS_CHECKPOINT_FILE, find_checkpoint

    out = tmp_path / "study"
    study = tiny_study(methods=["mtsac"])
    runner.run_local(study, out, workers=1, progress=False)
    run = RunDir(out / "reach-v3/mtsac/seed1")
    rows = run.metrics().rows()
    # What a kill at that moment leaves: the final row on disk, the checkpoint of the step before, the session open.
    shutil.copy(run.path / PREVIOUS_CHECKPOINT_FILE, run.path / CHECKPOINT_FILE)
    assert find_checkpoint(run.path)[0]["step"] == 20 and int(rows[-1]["env_steps"]) == 40
    sessions = read_sessions(run.path)
    del sessions[-1]["finished"], sessions[-1]["to_step"]
    write_sessions(run.path, sessions)
    assert study_lib.run_state(run.path, study_lib.plan(study)[0].config) == "partial"
    again = runner.run_local(study, out, workers=1, progress=False)
    assert [(r["status"], r["steps"]) for r in again] == [("resumed", 40)]
    assert find_checkpoint(run.path)[0]["step"] == 40 and "finished" in read_sessions(run.path)[-1]
    def untimed(rows):
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    assert untimed(run.metrics().rows()) == untimed(rows)  # steps 21-40 trained again exactly as the first time


def test_a_study_run_again_finishes_what_it_began_then_what_it_planned_then_what_it_grew_by(tmp_path):
    out = tmp_path / "study"
    first = tiny_study(methods=["tsac"], seeds=[1, 2])
    study_lib.write_study(first, out)
    runner.execute(study_lib.plan(first)[0], out, state="new", progress=False)  # tsac seed 1 to 40 steps; seed 2 not
    grown = tiny_study(methods=["mtsac", "tsac"], seeds=[1, 2], steps=60)  # plan: mtsac 1, tsac 1, mtsac 2, tsac 2
    order = study_lib.run_order(study_lib.plan(grown), out)
    assert [(s.method, s.seed, state) for s, state in order] == [
        ("tsac", 1, "partial"), ("tsac", 2, "new"), ("mtsac", 1, "new"), ("mtsac", 2, "new")]
    done = runner.run_local(grown, out, workers=1, progress=False)
    assert [(r["run"], r["status"]) for r in done] == [
        ("reach-v3/tsac/seed1", "resumed"), ("reach-v3/tsac/seed2", "trained"), ("reach-v3/mtsac/seed1", "trained"),
        ("reach-v3/mtsac/seed2", "trained")]
    # A run folder holding another run is refused by that run alone, when it starts (the others go on).
    other = tiny_study(methods=["mtsac", "tsac"], seeds=[1, 2], steps=80, overrides={**TINY, "sac.tau": 0.5})
    states = [state for _, state in study_lib.run_order(study_lib.plan(other), out)]
    assert all(state.startswith("refused: ") and "sac.tau: 0.005 -> 0.5" in state for state in states)


def test_a_start_restricted_to_methods_and_seeds_trains_those_runs_and_records_the_whole_study(tmp_path):
    out = tmp_path / "study"
    study = tiny_study(methods=["mtsac", "tsac"], seeds=[1, 2])
    done = runner.run_local(study, out, workers=1, progress=False, methods=["tsac"], seeds=[2])
    assert [(r["run"], r["status"]) for r in done] == [("reach-v3/tsac/seed2", "trained")]
    assert not (out / "reach-v3/mtsac/seed1").exists() and not (out / "reach-v3/tsac/seed1").exists()
    assert json.loads((out / study_lib.STUDY_FILE).read_text())["seeds"] == [1, 2]
    with pytest.raises(ValueError, match=r"method\(s\) \['sac'\] not in this study; its methods are "
                                         r"\['mtsac', 'tsac'\]"):
        study_lib.select(study_lib.plan(study), methods=["sac"])
    with pytest.raises(ValueError, match=r"seed\(s\) \[3\] not in this study; its seeds are \[1, 2\]"):
        study_lib.select(study_lib.plan(study), seeds=[3])


def test_a_reexport_keeps_only_final_policies_and_carries_a_failure_record(tmp_path):
    out, dest = tmp_path / "study", tmp_path / "export"
    runner.run_local(tiny_study(methods=["mtsac"]), out, workers=1, progress=False)
    run, exported = out / "reach-v3/mtsac/seed1", dest / "reach-v3/mtsac/seed1"
    export(out, dest, weights=True)
    assert (exported / "policy.safetensors").exists() and (exported / "policy.json").exists()
    # The study grows: the run is now short of its steps, and its policy of step 40 is no final policy any more.
    config = json.loads((run / "config.json").read_text())
    (run / "config.json").write_text(json.dumps({**config, "steps": 60}))
    (run / "failure.json").write_text(json.dumps({"step": 20, "resumed_with": []}))
    export(out, dest, weights=True)
    assert not (exported / "policy.safetensors").exists() and not (exported / "policy.json").exists()
    assert json.loads((exported / "failure.json").read_text())["step"] == 20
    (run / "failure.json").unlink()  # trained anew since: the next export must not keep the old record
    export(out, dest)
    assert not (exported / "failure.json").exists()


def _states(study, out):
    return [{"run": str(s.path), "state": state} for s, state, _ in study_lib.status(study, out)]


def test_study_folder_refuses_another_config_or_study(tmp_path):
    out = tmp_path / "study"
    runner.run_local(tiny_study(methods=["mtsac"]), out, workers=1, progress=False)
    changed = tiny_study(methods=["mtsac"], overrides={**TINY, "sac.tau": 0.5})
    with pytest.raises(ConfigError, match="holds study 'tiny', which differs in \\['overrides'\\]"):
        runner.run_local(changed, out, workers=1, progress=False)
    with pytest.raises(ConfigError, match="differs in .*benchmarks \\(dropped \\['reach-v3'\\]\\)"):
        runner.run_local(tiny_study(methods=["mtsac"], benchmarks=["push-v3"]), out, workers=1, progress=False)
    # Each run folder is checked too (a study.json edited by hand, or a run copied in from elsewhere).
    with pytest.raises(ConfigError, match="another config than the study asks for: sac.tau: 0.005 -> 0.5"):
        study_lib.run_state(out / "reach-v3/mtsac/seed1", study_lib.plan(changed)[0].config)


def _corrupt_run(study, out, index):
    """A run folder with the study's config and a corrupt checkpoint: that run fails when it resumes."""
    spec = study_lib.plan(study)[index]
    bad = out / spec.path
    bad.mkdir(parents=True)
    (bad / "config.json").write_text(json.dumps(study_lib.config_lib.to_dict(spec.config)))
    (bad / "checkpoint.pt").write_bytes(b"not a checkpoint")
    return bad


def test_failed_run_is_reported_and_the_others_finish(tmp_path):
    out = tmp_path / "study"
    study = tiny_study()
    bad = _corrupt_run(study, out, index=1)
    with pytest.raises(runner.StudyError, match="1 of 2 runs failed:\nreach-v3/tsac/seed1: .*train.log"):
        runner.run_local(study, out, workers=2, progress=False)
    assert study_lib.trained_steps(out / "reach-v3/mtsac/seed1") == 40
    assert "Traceback" in (bad / "train.log").read_text()


def test_cli_study_lists_runs_and_runs_a_json_study(tmp_path, capsys):
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(tiny_study(methods=["mtsac"]).to_dict()))
    out = tmp_path / "out"
    assert cli.main(["study", str(spec), "--out", str(out), "--list"]) == 0
    assert "reach-v3/mtsac/seed1" in capsys.readouterr().out and not out.exists()
    assert cli.main(["study", str(spec), "--out", str(out), "--workers", "1", "--no-progress"]) == 0
    assert "trained" in capsys.readouterr().out
    assert cli.main(["study", str(spec), "--out", str(out), "--list"]) == 0
    listed = capsys.readouterr().out
    assert re.search(r"reach-v3/mtsac/seed1 +complete +40 +\d\.\d{3} +\d\.\d{3} +— +— +1 ", listed), listed
    # A grown study lists the order its runs go in: the one begun (mtsac, now short of 60 steps) before tsac.
    grown = tiny_study(methods=["tsac", "mtsac"], steps=60)
    spec.write_text(json.dumps(grown.to_dict()))
    assert cli.main(["study", str(spec), "--out", str(out), "--list"]) == 0
    listed = capsys.readouterr().out
    queue = {m.group(1): int(m.group(2)) for m in re.finditer(r"^(reach-v3/\S+) .* (\d)\s*$", listed, re.M)}
    assert queue == {"reach-v3/mtsac/seed1": 1, "reach-v3/tsac/seed1": 2}, listed
    # the run short of the grown horizon is partial, with its pace and the hours left to 60 steps at that pace
    assert re.search(r"reach-v3/mtsac/seed1 +partial +40 +\d\.\d{3} +\d\.\d{3} +\d+\.\d +\d+\.\d +1 ", listed), listed
    spec.write_text(json.dumps(tiny_study(methods=["mtsac"]).to_dict()))
    assert cli.main(["study", "--list"]) == 0
    assert "paper-long" in capsys.readouterr().out
    assert cli.main(["study", "nope"]) == 2
    assert "neither a built-in study" in capsys.readouterr().err
    assert cli.main(["study", "paper-short", "--device", "tpu", "--list"]) == 2
    assert "device: 'tpu'" in capsys.readouterr().err
    # Flags that would do nothing where they are given are refused, and nothing is written.
    assert cli.main(["study", str(spec), "--out", str(tmp_path / "x"), "--weights"]) == 2
    assert "--weights adds the final policies to an export" in capsys.readouterr().err
    assert cli.main(["study", str(spec), "--out", str(tmp_path / "x"), "--gpus-per-run", "0.5",
                     "--ray-address", "auto"]) == 2
    assert "--ray-address, --gpus-per-run apply only to a study on Ray" in capsys.readouterr().err
    assert cli.main(["study", str(spec), "--out", str(tmp_path / "x"), "--workers", "0"]) == 2
    assert "workers=0: a study needs at least 1 worker" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    assert cli.main(["train", "--bogus", "1"]) == 2
    assert "python -m tsac_lite train --help" in capsys.readouterr().err  # the help of the command in question


def test_ray_runs_the_same_study_on_a_local_instance(tmp_path):
    out = tmp_path / "ray"
    done = runner.run_ray(tiny_study(methods=["mtsac"]), out, progress=False)
    assert [(r["run"], r["status"], r["steps"]) for r in done] == [("reach-v3/mtsac/seed1", "trained", 40)]
    assert study_lib.trained_steps(out / "reach-v3/mtsac/seed1") == 40


def test_a_study_may_grow_but_not_shrink(tmp_path):
    out = tmp_path / "study"
    base = tiny_study(methods=["mtsac"], seeds=(1,), overrides={**TINY, "sac.hidden_sizes": (16, 16)})
    runner.run_local(base, out, workers=1, progress=False)
    # Tuples and lists are the same study; a new description, a second seed and a second benchmark only add runs.
    grown = tiny_study(methods=["mtsac"], seeds=[1, 2], benchmarks=["reach-v3", "push-v3"], description="more")
    assert [state for _, state, _ in study_lib.status(grown, out)] == ["complete", "new", "new", "new"]
    study_lib.write_study(grown, out)
    with pytest.raises(ConfigError, match="steps may only grow"):
        study_lib.write_study(tiny_study(methods=["mtsac"], seeds=[1, 2], benchmarks=["reach-v3", "push-v3"],
                                          steps=20), out)
    with pytest.raises(ConfigError, match="seeds \\(dropped \\['2'\\]\\)"):
        study_lib.write_study(tiny_study(methods=["mtsac"], benchmarks=["reach-v3", "push-v3"]), out)


def test_exclude_leaves_pairs_out():
    study = tiny_study(benchmarks=["reach-v3", "push-v3"], exclude=[["tsac", "push-v3"]])
    assert [(s.method, s.benchmark) for s in study_lib.plan(study)] == [
        ("mtsac", "reach-v3"), ("tsac", "reach-v3"), ("mtsac", "push-v3")]
    long = study_lib.plan(STUDIES["paper-long"])
    assert ("pcgrad", "MT50") not in {(s.method, s.benchmark) for s in long} and len(long) == 4 * (5 + 4)
    with pytest.raises(ConfigError, match="exclude entry \\['sac', 'MT10'\\]"):
        study_lib.plan(tiny_study(exclude=[["sac", "MT10"]]))


def test_one_worker_reports_failures_after_finishing_the_others(tmp_path, capsys):
    out = tmp_path / "study"
    study = tiny_study()
    _corrupt_run(study, out, index=0)  # mtsac comes first: tsac must still train
    with pytest.raises(runner.StudyError, match="1 of 2 runs failed:\nreach-v3/mtsac/seed1: "):
        runner.run_local(study, out, workers=1, progress=False)
    assert study_lib.trained_steps(out / "reach-v3/tsac/seed1") == 40
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps(study.to_dict()))
    assert "run failed (the study goes on with the others): reach-v3/mtsac/seed1" in capsys.readouterr().err  # at once
    assert cli.main(["study", str(spec), "--out", str(out), "--workers", "1", "--no-progress"]) == 1
    assert "1 of 2 runs failed" in capsys.readouterr().err
    assert cli.main(["study", str(spec), "--out", str(out), "--export", str(tmp_path / "exported")]) == 0
    assert (tmp_path / "exported" / "reach-v3/tsac/seed1/metrics.csv").exists()


def test_start_over_if_changed_keeps_a_grown_study_and_deletes_another(tmp_path):
    out = tmp_path / "study"
    base = tiny_study(methods=["mtsac"], steps=40, seeds=[1, 2])
    assert not runner.start_over_if_changed(base, out)
    runner.run_local(base, out, workers=1, progress=False)
    assert not runner.start_over_if_changed(tiny_study(methods=["mtsac"], steps=60, seeds=[1, 2, 3]), out)
    assert out.exists()
    with pytest.raises(ConfigError, match="warmup_steps"):  # an invalid study deletes nothing
        runner.start_over_if_changed(tiny_study(methods=["mtsac"], steps=20), out)
    # The same study, smaller (a notebook re-run at its short defaults): kept, and said so.
    kept = r"holds a larger or longer version of study 'tiny' \(seeds \(dropped \['2'\]\)\).*it is kept"
    with pytest.raises(ConfigError, match=kept):
        runner.start_over_if_changed(tiny_study(methods=["mtsac"], steps=40, seeds=[1]), out)
    assert study_lib.trained_steps(out / "reach-v3/mtsac/seed2") == 40
    another = tiny_study(methods=["mtsac"], steps=40, overrides={**TINY, "sac.tau": 0.5})
    # Another study: deleted, but never while a study process trains in the folder.
    (out / runner.LOCK_FILE).write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname(),
                                                       "started": "2026-01-01T00:00:00+00:00"}))
    with pytest.raises(FileExistsError, match=f"is in use: .*pid {os.getppid()} on "):
        runner.start_over_if_changed(another, out)
    assert out.exists()
    (out / runner.LOCK_FILE).unlink()
    assert runner.start_over_if_changed(another, out)
    assert not out.exists()


def test_a_second_study_process_on_one_folder_is_refused_and_a_stale_lock_is_taken_over(tmp_path):
    out = tmp_path / "study"
    study = tiny_study(methods=["mtsac"])
    out.mkdir()
    lock = out / runner.LOCK_FILE
    lock.write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname(), "started": "then"}))
    with pytest.raises(FileExistsError, match=f"{out} is in use: a study has trained there since then .*delete"):
        runner.run_local(study, out, workers=1, progress=False)
    assert not (out / study_lib.STUDY_FILE).exists()  # refused before writing anything
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    lock.write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname(), "started": "then"}))
    seen = []
    original = runner.execute

    def execute(spec, out_, **kwargs):
        seen.append(json.loads(lock.read_text())["pid"])
        return original(spec, out_, **kwargs)

    runner.execute = execute
    try:
        runner.run_local(study, out, workers=1, progress=False)
    finally:
        runner.execute = original
    assert seen == [os.getpid()] and not lock.exists()  # held while training, released after
    # This process's own pid with a token it never wrote (a container restarted with the same pid): stale.
    lock.write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": "then", "token": "x"}))
    runner.run_local(study, out, workers=1, progress=False)
    assert not lock.exists()
    # A lock that cannot be read yet is one being written: respected until it is a minute old.
    lock.write_text("")
    with pytest.raises(FileExistsError, match="is in use: a study has trained there since a moment ago"):
        runner.run_local(study, out, workers=1, progress=False)
    os.utime(lock, (0, 0))
    runner.run_local(study, out, workers=1, progress=False)
    assert not lock.exists()


def test_a_study_goes_on_from_its_export_on_another_machine(tmp_path):
    import shutil

    first = tmp_path / "first"
    runner.run_local(tiny_study(methods=["mtsac"], steps=40), first, workers=1, progress=False)
    export(first, tmp_path / "export")
    assert not (tmp_path / "export" / "reach-v3/mtsac/seed1/checkpoint.pt").exists()
    shutil.copytree(tmp_path / "export", tmp_path / "second")
    done = runner.run_local(tiny_study(methods=["mtsac"], steps=40), tmp_path / "second", workers=1,
                               progress=False)
    assert done[0]["status"] == "skipped (complete)"
    # A longer horizon: the run has no checkpoint here, so it trains again from step 0.
    done = runner.run_local(tiny_study(methods=["mtsac"], steps=60), tmp_path / "second", workers=1,
                               progress=False)
    run = tmp_path / "second" / "reach-v3/mtsac/seed1"
    assert done[0]["status"] == "resumed" and study_lib.trained_steps(run) == 60
    rows = RunDir(run).metrics().rows()
    assert [int(r["env_steps"]) for r in rows] == [20, 40, 60]


@pytest.mark.parametrize("name", sorted(p.name for p in (Path(__file__).parents[1] / "data/results").iterdir()
                                        if (p / study_lib.STUDY_FILE).exists()))
def test_published_studies_are_what_their_builtin_study_trains_today(name):
    """A default changed since a study was published must not change what its runs are: the built-in study of the
    same name still plans, for every published run, the config that run was trained with, and it still accepts the
    published folder (so ``study NAME`` goes on from the export)."""
    folder = Path(__file__).parents[1] / "data/results" / name
    study = STUDIES[name]
    assert study_lib.study_changes(study, folder) == []
    checked = 0
    for spec in study_lib.plan(study):
        saved = folder / spec.path / "config.json"
        if saved.exists():
            cfg = from_dict(TrainConfig, json.loads(saved.read_text()))
            assert resume_differences(cfg, spec.config) == [], spec.path
            checked += 1
    assert checked > 0


def test_study_bar_counts_earlier_sessions_as_its_start_and_rates_this_one(tmp_path):
    """The bar starts at the steps trained before (not counted in its rate) and follows the runs' metrics."""
    from tsac_lite.run.metrics import MetricsLog

    study = tiny_study(steps=40)
    specs = study_lib.plan(study)
    log = MetricsLog(tmp_path / specs[0].path / "metrics.csv")
    log.path.parent.mkdir(parents=True)
    log.append({"env_steps": 20, "eval_success": 0.0})
    with runner._StudyBar(study, specs, tmp_path, enabled=True) as bar:
        assert (bar.bar.n, bar.bar.format_dict["initial"]) == (20, 20)
        log.append({"env_steps": 40, "eval_success": 0.0})
        bar.refresh()
        assert bar.bar.n == 40 and bar.bar.total == 80


def test_provenance_reads_the_source_commit_once_per_process(monkeypatch):
    """A study worker's runs name the commit it imported: git is asked once, whatever the tree does after."""
    from tsac_lite.run import origin

    calls = []

    def fake_git(args, **kwargs):
        calls.append(args)
        return origin.subprocess.CompletedProcess(args, 0, stdout="abc123\n" if "rev-parse" in args else "")

    monkeypatch.setattr(origin.subprocess, "run", fake_git)
    origin.source_state.cache_clear()
    try:
        first = origin.provenance()
        monkeypatch.setattr(origin.subprocess, "run", lambda *a, **k: pytest.fail("git asked again"))
        assert (first["commit"], first["dirty"]) == ("abc123", False) and len(calls) == 2
        assert origin.provenance()["commit"] == "abc123"
    finally:
        origin.source_state.cache_clear()


def test_provenance_of_a_dirty_tree_names_a_hash_of_its_diff(monkeypatch):
    """A run trained from a tree with changes records which changes: the SHA-256 of ``git diff HEAD``."""
    import hashlib

    from tsac_lite.run import origin

    out = {"rev-parse": "abc123\n", "status": " M src/x.py\n", "diff": "diff --git a/src/x.py b/src/x.py\n"}
    monkeypatch.setattr(origin.subprocess, "run", lambda args, **k: origin.subprocess.CompletedProcess(
        args, 0, stdout=next(v for key, v in out.items() if key in args)))
    origin.source_state.cache_clear()
    try:
        state = origin.source_state()
    finally:
        origin.source_state.cache_clear()
    assert state == {"commit": "abc123", "dirty": True,
                     "diff_sha256": hashlib.sha256(out["diff"].strip().encode()).hexdigest()}


def _first_seed_policies() -> list[Path]:
    """The folder of the first seed's final policy of each method that a committed study exported (the lowest seed,
    in path order)."""
    from tsac_lite.run.policy import POLICY_WEIGHTS_FILE

    first = {}
    for path in sorted((Path(__file__).parents[1] / "data/results").glob(f"*/*/*/seed*/{POLICY_WEIGHTS_FILE}")):
        first.setdefault(path.parents[1], path.parent)
    return list(first.values())


FIRST_SEED_POLICIES = _first_seed_policies()


def test_the_table1_study_exported_final_policies():
    assert any("table1-mt10-cpu" in str(p) for p in FIRST_SEED_POLICIES)  # the Table I study's finished runs


@pytest.fixture(scope="module")
def evaluation_envs():
    """The evaluation envs of the policy checks in this pytest process, one per benchmark, seed and env options, each
    built as its run built it (``evaluation.evaluation_env``, with the training env's fixed goals). Building an MT10
    pair of envs is most of a check (Meta-World draws every task's goals when it builds one); under fixed goals an
    evaluation episode is the same whatever the env ran before (``test_mtrl_setting``), as in the run, whose one
    evaluation env served all its evaluations."""
    envs = {}
    yield envs
    for env in envs.values():
        env.close()


@pytest.mark.parametrize("folder", FIRST_SEED_POLICIES,
                         ids=[str(p.relative_to(p.parents[3])) for p in FIRST_SEED_POLICIES])
def test_committed_final_policies_give_their_runs_last_evaluation_again(folder, evaluation_envs):
    """The first seed's final policy of each method a committed study exported, evaluated as its run evaluates it
    (fixed goals, deterministic policy: the same episodes), solves the tasks and earns the return that the run's last
    evaluation records: the committed weights are the ones that made the committed numbers. Exactly so on the kind of
    machine that trained the run (and with no setting that changes the instructions its kernels use, such as
    ``ATEN_CPU_CAPABILITY``); on another CPU, floating-point differences may tip one borderline task and move the
    return a little, and no more."""
    from tsac_lite.run.evaluation import env_options, evaluate, evaluation_env, training_env
    from tsac_lite.run.metrics import load_metrics
    from tsac_lite.run.origin import provenance
    from tsac_lite.run.policy import load_policy

    here = provenance()["machine"] if not this_machine()["isa_settings"] else None
    policy = load_policy(folder)
    metrics = load_metrics(folder)
    assert policy.step == policy.config.steps == int(metrics["env_steps"][-1]), folder
    assert policy.config.goals == "fixed" and policy.config.eval_episodes == 1, folder
    cfg = policy.config
    key = (cfg.benchmark, cfg.seed, json.dumps(env_options(cfg), sort_keys=True))
    if key not in evaluation_envs:
        with training_env(cfg) as train_env:
            evaluation_envs[key] = evaluation_env(cfg, train_env)
    evaluation = evaluate(policy.agent, evaluation_envs[key], cfg.eval_episodes)
    recorded = np.array([metrics[f"eval_success/{t}"][-1] for t in policy.task_names])
    if read_sessions(folder)[-1]["machine"] == here:
        np.testing.assert_array_equal(evaluation["success"], recorded, err_msg=str(folder))
        assert evaluation["return"].mean() == pytest.approx(metrics["eval_return"][-1], rel=1e-9), folder
    else:
        assert (evaluation["success"] != recorded).sum() <= 1, (folder, evaluation["success"], recorded)
        assert evaluation["return"].mean() == pytest.approx(metrics["eval_return"][-1], rel=0.1), folder


@pytest.mark.parametrize("setting, message", [
    ("nope", "--set 'nope' is not FIELD=VALUE"),
    ("pcgrad.gradient_method=vmap", "pcgrad.gradient_method: 'vmap' is not one of \\['one-pass', 'loop', 'batched'\\]"),
    ("pcgrad.nope=1", "pcgrad.nope: 'nope' is not a field of PCGradConfig"),
])
def test_study_time_refuses_a_bad_setting_before_it_trains(setting, message):
    script = Path(__file__).parents[1] / "benchmarks" / "study_time.py"
    done = subprocess.run([sys.executable, str(script), "table1-mt10-cpu", "--methods", "pcgrad", "--set", setting],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and re.search(message, done.stderr), done.stderr
    assert "runs measured" not in done.stdout and " pcgrad " not in done.stdout  # nothing was measured
