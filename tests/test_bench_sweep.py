"""A tiny sweep end to end: records, resume, report files, and the Ray backend's equal records."""

from __future__ import annotations

import re

import pytest

from semnav_bench import sweep
from semnav_bench.report import write_report

TIMING_FIELDS = ("solve_time_max_s", "solve_time_sum_s", "config_time_s", "wall_time_s")


def _deterministic(record) -> dict:
    d = record.to_dict()
    return {k: v for k, v in d.items() if k not in TIMING_FIELDS}


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    results = tmp_path_factory.mktemp("sweep")
    jobs = sweep.plan(["scenario1"], ["never", "dynamic"], runs=2)
    records = sweep.run_sweep(jobs, results, backend="process", workers=2)
    return jobs, results, records


def test_tiny_sweep_records_every_run_and_completes(tiny_sweep):
    jobs, results, records = tiny_sweep
    assert [(r.scenario, r.configuration, r.seed) for r in records] == [j.key for j in jobs]
    assert len((results / sweep.RECORDS_FILE).read_text().splitlines()) == 4
    for r in records:
        assert r.completed, f"{r.configuration} seed {r.seed} did not complete"
        assert not r.collisions
        assert r.solve_time_max_s and r.config_time_s  # the MPC's telemetry was recorded
    # Scenario 1's routes never overlap: dynamic keeps the two agents in separate sets.
    dynamic = [r for r in records if r.configuration == "dynamic"]
    assert all(set(r.set_mean_size) == {1.0} and r.set_count[0] == 2 for r in dynamic)
    # ... so no pair exchanges plans, in dynamic or in never.
    assert all(r.coordinated_pairs and not any(r.coordinated_pairs) for r in records)


def test_rerunning_a_finished_sweep_runs_nothing(tiny_sweep, monkeypatch):
    jobs, results, records = tiny_sweep

    def must_not_run(job):
        raise AssertionError(f"{job} ran again")

    monkeypatch.setattr(sweep, "run_job", must_not_run)
    again = sweep.run_sweep(jobs, results, workers=1)
    assert [_deterministic(r) for r in again] == [_deterministic(r) for r in records]


def test_the_same_seed_gives_the_same_record(tiny_sweep):
    jobs, _results, records = tiny_sweep
    again = sweep.run_job(jobs[0])
    assert {k: v for k, v in again.items() if k not in TIMING_FIELDS} == _deterministic(records[0])


def test_report_files_are_written(tiny_sweep):
    _jobs, results, records = tiny_sweep
    report = write_report(records, results, command="semnav bench (test)")
    text = report.read_text()
    assert "Table II" in text and "Table VI" in text and "Machine:" in text
    # Table II row: ours "infeasible/collision runs" for dynamic and never, the paper's beside.
    assert re.search(r"\| scenario1 \| \d/0 \(0/0\) \| \d/0 \(0/0\) \|", text)
    for name in ("trajectories_scenario1", "solve_time", "config_time", "sets_over_time"):
        assert (results / "plots" / f"{name}.png").stat().st_size > 1000


def test_ray_backend_gives_the_same_records(tiny_sweep, tmp_path):
    pytest.importorskip("ray")
    jobs, _results, records = tiny_sweep
    ray_records = sweep.run_sweep(jobs, tmp_path, backend="ray", workers=2)
    assert [_deterministic(r) for r in ray_records] == [_deterministic(r) for r in records]


def test_mpc_config_changes_reach_the_controller_the_record_and_guard_the_folder(tmp_path):
    """``semnav bench --config``: the changes build the MPC, stand in each record's provenance,
    and a results folder refuses to resume its runs under other changes."""
    changes = '{"traffic": {"approach_m": 0.0}}'
    jobs = sweep.plan(["scenario1"], ["never"], runs=1, mpc_config=changes)
    assert jobs[0].mpc_config == sweep.mpc_config_json(changes)
    assert sweep.make_policy("dynamic", jobs[0].mpc_config).config.traffic.approach_m == 0.0
    assert sweep.make_policy("dynamic").config.traffic.approach_m is None
    (record,) = sweep.run_sweep(jobs, tmp_path, workers=1)
    assert record.provenance["mpc_config"] == {"traffic": {"approach_m": 0.0}}
    with pytest.raises(ValueError, match=r"recorded with MPC config changes.*another results"):
        sweep.run_sweep(sweep.plan(["scenario1"], ["never"], runs=1), tmp_path, workers=1)


@pytest.mark.parametrize(
    "changes, says",
    [
        ('{"traffic": {"approach": 1}}', "unknown key 'traffic.approach'"),
        ('{"traffic": {"approach_m": -1}}', "approach_m is None or >= 0"),
        ("{traffic", "not JSON"),
        ("[1]", "must be a JSON object"),
    ],
)
def test_bad_mpc_config_changes_fail_before_any_run(changes: str, says: str) -> None:
    with pytest.raises(ValueError, match=re.escape(says)):
        sweep.plan(["scenario1"], ["dynamic"], runs=1, mpc_config=changes)
