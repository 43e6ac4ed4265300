"""Benchmark metrics, report and sweep mechanics on hand-made episode records."""

from __future__ import annotations

import json
import math

import pytest

from semnav_bench import sweep
from semnav_bench.metrics import Stat, cell_metrics, summarise_episode
from semnav_bench.report import markdown_tables
from semnav_bench.rollout import EpisodeRecord


def _record(
    seed: int,
    *,
    configuration: str = "dynamic",
    completion=(80, 95),
    collisions=0,
    failures=0,
    solve=(0.010, 0.020, 0.030),
    config=(0.002,),
    sets=((2, 1.0), (1, 2.0)),
    min_agent=1.0,
    min_wall=0.5,
) -> EpisodeRecord:
    agents = ["robot_0", "robot_1"]
    return EpisodeRecord(
        scenario="scenario2",
        configuration=configuration,
        seed=seed,
        agents=agents,
        steps=max(completion) if completion else 400,
        completion_step=dict(zip(agents, completion, strict=False)),
        collisions=[
            {"step": 10, "agent": "robot_0", "with": "robot_1", "kind": "agent", "depth_m": 0.01}
        ]
        * collisions,
        solver_failures=[{"step": 5, "set": "robot_0", "status": "Infeasible"}] * failures,
        solve_time_max_s=list(solve),
        solve_time_sum_s=[2 * s for s in solve],
        config_time_s=list(config),
        set_count=[c for c, _ in sets],
        set_mean_size=[z for _, z in sets],
        min_agent_distance_m=min_agent,
        min_wall_clearance_m=min_wall,
    )


def test_stat_of_values_and_of_nothing():
    s = Stat.of([3.0, 1.0, 2.0])
    assert (s.min, s.avg, s.max, s.n, s.median) == (1.0, 2.0, 3.0, 3, 2.0)
    assert s.fmt(10.0, 0) == "10, 20, 30"
    empty = Stat.of([])
    assert empty.n == 0 and math.isnan(empty.avg) and empty.fmt() == "–"


def test_coordinated_pairs_are_the_pairs_sharing_a_set_each_step():
    from semnav_bench.rollout import _record_telemetry

    record = _record(0)
    record.coordinated_pairs = []
    sets = (frozenset("abc"), frozenset("d"), frozenset("ef"))
    _record_telemetry(record, 0, {"sets": sets})  # 3 + 0 + 1 pairs
    _record_telemetry(record, 1, {"sets": (frozenset("abcdef"),)})  # 15
    assert record.coordinated_pairs == [4, 15]
    m = cell_metrics([record])
    assert (m.coordinated_pairs.min, m.coordinated_pairs.avg, m.coordinated_pairs.max) == (
        4,
        9.5,
        15,
    )


def test_task_time_is_the_last_agents_completion_and_needs_all_agents():
    assert _record(0, completion=(80, 95)).task_time_steps == 95
    incomplete = _record(1, completion=(80,))
    assert not incomplete.completed and incomplete.task_time_steps is None


def test_cell_metrics_count_failed_runs_not_failed_steps():
    records = [
        _record(0, collisions=3),  # three contacts in one run: one collision run
        _record(1, failures=2),
        _record(2, completion=(70,), solve=(0.005,), min_agent=0.5, min_wall=0.31),
        _record(3, completion=(100, 120)),
    ]
    m = cell_metrics(records)
    assert (m.runs, m.collision_runs, m.infeasible_runs, m.completed_runs) == (4, 1, 1, 3)
    # Task time over completed runs only: 95, 95, 120.
    assert (m.task_time_steps.min, m.task_time_steps.max) == (95, 120)
    assert m.task_time_steps.avg == pytest.approx((95 + 95 + 120) / 3)
    # Solve time pooled over the steps of all runs.
    assert m.solve_time_s.n == 10 and m.solve_time_s.min == 0.005 and m.solve_time_s.max == 0.03
    assert m.solve_time_sum_s.max == pytest.approx(0.06)
    assert m.set_count == pytest.approx(1.5) and m.set_size == pytest.approx(1.5)
    assert (m.min_agent_distance_m, m.min_wall_clearance_m) == (0.5, 0.31)


def test_summary_reports_gaps_between_footprints():
    summary = summarise_episode(_record(0, min_agent=0.55, min_wall=0.25))
    assert summary["min agent-agent gap [m]"] == "-0.050"  # 0.55 - 2 x 0.3: overlapping
    assert summary["min agent-wall gap [m]"] == "-0.050"
    assert summary["completed agents"] == "2/2"


def test_markdown_tables_put_the_papers_figures_beside_ours():
    records = [_record(k, configuration=c) for k in range(2) for c in ("always", "dynamic")]
    text = markdown_tables(records)
    # Table II row of scenario 2: ours 0/0, paper A 2/0 and D 1/0.
    assert "| scenario2 | 0/0 (2/0) | 0/0 (1/0) |" in text
    # Table III: ours 95 everywhere; the paper's dynamic figures in brackets.
    assert "95.0, 95.0, 95.0 (84.0, 114.0, 142.0)" in text
    # Table V converts the paper's seconds to milliseconds.
    assert "(100, 200, 370)" in text


def test_each_coordination_shows_ours_per_formulation_and_the_papers_figure():
    records = [_record(k, configuration=c) for k in range(2) for c in ("dynamic", "dynamic/paper")]
    records += [_record(2, configuration="dynamic/paper", failures=1)]
    text = markdown_tables(records)
    assert "| scenario | dynamic: fast · paper |" in text
    # Table II, scenario 2: fast 0/0 of 2 runs, paper formulation 1/0 of 3, the paper's D 1/0.
    assert "| scenario2 | 0/0 · 1/0 (1/0) |" in text


def test_record_round_trips_through_json():
    record = _record(0, min_agent=math.inf)
    back = EpisodeRecord.from_dict(json.loads(json.dumps(record.to_dict())))
    assert back == record


def test_plan_uses_the_same_seeds_for_every_configuration():
    jobs = sweep.plan(["scenario1"], ["always", "never/paper"], runs=3, base_seed=10)
    seeds = {c: [j.seed for j in jobs if j.configuration == c] for c in ("always", "never/paper")}
    assert seeds == {"always": [10, 11, 12], "never/paper": [10, 11, 12]}
    assert sweep.parse_configuration("never/paper") == ("never", "paper")
    assert sweep.parse_configuration("dynamic") == ("dynamic", "fast")
    with pytest.raises(ValueError, match="empty coordination"):
        sweep.plan(["scenario1"], ["/paper"], runs=1)


def test_interrupted_sweep_resumes_without_repeating_or_losing_runs(tmp_path, monkeypatch):
    calls: list[tuple] = []

    def fake_job(job: sweep.Job) -> dict:
        if len(calls) == 3 and not getattr(fake_job, "resumed", False):
            raise KeyboardInterrupt  # the sweep is stopped after three runs
        calls.append(job.key)
        return _record(job.seed, configuration=job.configuration).to_dict() | {
            "scenario": job.scenario
        }

    monkeypatch.setattr(sweep, "run_job", fake_job)
    jobs = sweep.plan(["scenario1", "scenario2"], ["always", "dynamic"], runs=2)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(jobs, tmp_path, workers=1)
    assert len(sweep.load_records(tmp_path)) == 3

    # An interruption may also cut the last line short; that run is simply done again.
    path = tmp_path / sweep.RECORDS_FILE
    path.write_text(path.read_text() + '{"scenario": "scen', encoding="utf-8")

    fake_job.resumed = True
    records = sweep.run_sweep(jobs, tmp_path, workers=1)
    assert [(r.scenario, r.configuration, r.seed) for r in records] == [j.key for j in jobs]
    assert sorted(calls) == sorted(j.key for j in jobs)  # each job ran exactly once
    lines = path.read_text().splitlines()
    assert len(lines) == len(jobs)


def test_unknown_backend_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown backend 'slurm'"):
        sweep.run_sweep(sweep.plan(["scenario1"], ["always"], runs=1), tmp_path, backend="slurm")


def test_solves_that_start_inside_r_v_are_recorded_with_their_depth():
    from semnav_bench.rollout import _record_telemetry

    record = _record(0)
    _record_telemetry(record, 3, {"started_inside": {"robot_0+robot_1": 0.043}})
    _record_telemetry(record, 4, {"started_inside": {}})
    assert record.started_inside == [{"step": 3, "set": "robot_0+robot_1", "depth_m": 0.043}]
    assert type(record.started_inside[0]["depth_m"]) is float  # JSON-serialisable
    again = EpisodeRecord.from_dict(json.loads(json.dumps(record.to_dict())))
    assert again.started_inside == record.started_inside
