"""What a study folder records of its runs: where each planned run stands, and how each training session ended."""

import json

from study_folders import write_run

from tsac_lite.experiments import sessions, study_record
from tsac_lite.experiments import study as study_lib
from tsac_lite.run.config import to_dict
from tsac_lite.run.metrics import MetricsLog


def test_progress_and_provenance_tell_finished_stopped_and_cut_off_sessions_apart(tmp_path):
    """A run evaluated to its horizon whose last session never finished (killed between its last row and its final
    checkpoint) is resumed, so it is partial, as the study's run_state has it; a session stopped on request says
    so."""
    study = study_lib.Study("p", {"mtsac": {"algo": "mtsac"}}, ["reach-v3"], [1, 2, 3, 4, 5], 3_000)
    (tmp_path / study_lib.STUDY_FILE).write_text(json.dumps(study.to_dict()))
    specs = {spec.seed: spec for spec in study_lib.plan(study)}
    session = {"commit": "abc", "machine": "m", "started": "t0"}
    ends = {1: {"finished": "t1", "to_step": 3_000}, 2: {}, 3: {"stopped": "t3", "to_step": 2_000}, 4: None}
    for seed, end in ends.items():
        steps = [1_500] if seed == 3 else [1_500, 3_000]
        write_run(tmp_path, "reach-v3", "mtsac", seed, steps, [(0.5, 0.5)] * len(steps))
        (tmp_path / specs[seed].path / "config.json").write_text(json.dumps(to_dict(specs[seed].config)))
        if end is not None:  # seed 4 was trained outside a study: no sessions on record
            sessions.write_sessions(tmp_path / specs[seed].path, [{**session, **end}])
    progress = {r["run"]: r["state"] for r in study_record.progress_table(tmp_path)}
    assert list(progress.values()) == ["complete", "partial", "partial", "complete", "not started"]
    for spec in specs.values():
        state = study_lib.run_state(tmp_path / spec.path, spec.config)
        assert progress[str(spec.path)] == {"new": "not started"}.get(state, state)
    ended = {r["run"]: r["finished"] for r in study_record.provenance_table(tmp_path)}
    assert ended == {"reach-v3/mtsac/seed1": "t1", "reach-v3/mtsac/seed2": "running or killed",
                     "reach-v3/mtsac/seed3": "stopped at step 2,000, t3", "reach-v3/mtsac/seed4": ""}


def test_loss_spikes_are_the_stretches_far_above_a_runs_median_critic_loss(tmp_path):
    loss = [20.0, 22.0, 9_000.0, 2.0e6, 30.0, 21.0, 25_000.0, 24.0, float("nan")]
    log = MetricsLog(tmp_path / "MT10" / "care" / "seed1" / "metrics.csv")
    log.path.parent.mkdir(parents=True)
    for k, value in enumerate(loss, start=1):
        log.append({"env_steps": 3_000 * k, "eval_success": 0.0, "critic_loss": value})
    quiet = MetricsLog(tmp_path / "MT10" / "tsac" / "seed1" / "metrics.csv")
    quiet.path.parent.mkdir(parents=True)
    for k in range(1, 5):
        quiet.append({"env_steps": 3_000 * k, "eval_success": 0.0, "critic_loss": 20.0 + k})
    # the median of the finite losses is 27: the spikes are the rows above 2,700
    assert study_record.loss_spikes(tmp_path) == [
        {"method": "care", "benchmark": "MT10", "seed": 1, "from": 9_000, "to": 12_000, "peak": 2.0e6,
         "peak_at": 12_000},
        {"method": "care", "benchmark": "MT10", "seed": 1, "from": 21_000, "to": 21_000, "peak": 25_000.0,
         "peak_at": 21_000}]
    assert study_record.loss_spikes(tmp_path, factor=1e4) == [
        {"method": "care", "benchmark": "MT10", "seed": 1, "from": 12_000, "to": 12_000, "peak": 2.0e6,
         "peak_at": 12_000}]


def test_a_partial_runs_pace_and_hours_left_come_from_its_last_rows_wall_time(tmp_path):
    """steps/s over the last ``last`` rows of wall_time (the earlier, slower rows left out), and the hours to the
    horizon at that pace; NaN for a complete run, for one not started and for rows without wall_time."""
    study = study_lib.Study("p", {"mtsac": {"algo": "mtsac"}}, ["reach-v3"], [1, 2, 3, 4], 30_000)
    (tmp_path / study_lib.STUDY_FILE).write_text(json.dumps(study.to_dict()))
    specs = {spec.seed: spec for spec in study_lib.plan(study)}
    # seed 1: 2,000 steps in 900 s, then 2,000 steps per 400 s (5 steps/s) in each of its last three rows
    rows = {1: [(1_000, 100.0), (3_000, 1_000.0), (5_000, 1_400.0), (7_000, 1_800.0), (9_000, 2_200.0)],
            2: [(1_000, None), (3_000, None)],
            3: [(k, 10.0 * k) for k in range(3_000, 33_000, 3_000)]}
    for seed, points in rows.items():
        log = MetricsLog(tmp_path / specs[seed].path / "metrics.csv")
        log.path.parent.mkdir(parents=True)
        for steps, wall in points:
            log.append({"env_steps": steps, "eval_success": 0.5, **({} if wall is None else {"wall_time": wall})})
        (tmp_path / specs[seed].path / "config.json").write_text(json.dumps(to_dict(specs[seed].config)))
    sessions.write_sessions(tmp_path / specs[3].path, [{"commit": "c", "started": "t", "finished": "t2",
                                                        "to_step": 30_000}])
    table = {row["run"]: row for row in study_record.progress_table(tmp_path, last=3)}
    one = table[str(specs[1].path)]
    assert one["state"] == "partial" and one["rate"] == 5.0
    assert abs(one["hours_left"] - (30_000 - 9_000) / 5.0 / 3600) < 1e-12
    assert study_record.progress_table(tmp_path, last=5)[0]["rate"] == 8_000 / 2_100  # fewer rows: from the first
    for seed, state in ((2, "partial"), (3, "complete"), (4, "not started")):
        row = table[str(specs[seed].path)]
        assert row["state"] == state and row["rate"] != row["rate"] and row["hours_left"] != row["hours_left"], seed
