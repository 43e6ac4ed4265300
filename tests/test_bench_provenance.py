"""Provenance round trip: run -> records.jsonl -> report (issue 17).

A record carries the host, machine, commit, command and package versions of the run; the
report states those of the runs it summarises (not the machine that writes it) and says when
they differ.
"""

from __future__ import annotations

import json
import shlex

import pytest

from semnav_bench import sweep
from semnav_bench.provenance import PACKAGES, provenance
from semnav_bench.report import NOT_RECORDED, provenance_summary, write_report
from semnav_bench.rollout import EpisodeRecord

COMMAND = "semnav bench --scenarios scenario1 (provenance test)"


def _fake_run(job: sweep.Job) -> dict:
    """What ``sweep.run_job`` returns, without running an episode."""
    record = EpisodeRecord(
        scenario=job.scenario,
        configuration=job.configuration,
        seed=job.seed,
        agents=["robot_0", "robot_1"],
        steps=3,
        completion_step={"robot_0": 3, "robot_1": 3},
        solve_time_max_s=[0.01, 0.02, 0.01],
        solve_time_sum_s=[0.02, 0.03, 0.02],
        config_time_s=[0.001],
        set_count=[2, 2, 2],
        set_mean_size=[1.0, 1.0, 1.0],
        min_agent_distance_m=3.0,
        min_wall_clearance_m=0.5,
        trajectories={"robot_0": [[3.0, 1.0], [3.1, 1.0]], "robot_1": [[12.0, 1.0], [12.1, 1.0]]},
    )
    record.provenance = dict(provenance())
    return record.to_dict()


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep, "run_job", _fake_run)
    jobs = sweep.plan(["scenario1"], ["never"], runs=2)
    sweep.run_sweep(jobs, tmp_path, workers=1, command=COMMAND)
    return tmp_path


def test_records_carry_provenance_through_jsonl(results):
    lines = (results / sweep.RECORDS_FILE).read_text().splitlines()
    assert len(lines) == 2
    here = provenance()
    for record in sweep.load_records(results):
        p = record.provenance
        assert p["command"] == COMMAND
        assert (p["host"], p["machine"], p["commit"]) == (
            here["host"],
            here["machine"],
            here["commit"],
        )
        assert set(p["packages"]) <= set(PACKAGES) and "numpy" in p["packages"]
        # And back: a record rebuilt from its dict is the same record.
        assert EpisodeRecord.from_dict(json.loads(json.dumps(record.to_dict()))) == record


def test_report_states_the_runs_provenance_not_todays_machine(results):
    records = sweep.load_records(results)
    records[0].provenance["machine"] = "Test CPU 9000, 64 cores"  # a run on another machine
    records[1].provenance["machine"] = "Test CPU 9000, 64 cores"
    text = write_report(records, results / "report").read_text()
    assert "- Machine: Test CPU 9000, 64 cores" in text
    assert provenance()["machine"] not in text  # today's machine is not claimed
    assert f"- Command: `{COMMAND}`" in text
    assert f"- Commit: {provenance()['commit']}" in text


def test_report_says_when_the_runs_differ(results):
    records = sweep.load_records(results)
    records[1].provenance["commit"] = "0123abc+dirty"
    records[1].provenance.pop("command")
    text = write_report(records, results / "report").read_text()
    assert "- Commit: **differs between the runs**:" in text
    assert "  - 0123abc+dirty (1 run)" in text
    assert f"  - {NOT_RECORDED} (1 run)" in text  # the command of the second run


def test_records_without_provenance_are_not_given_any():
    old = EpisodeRecord(scenario="scenario1", configuration="never", seed=0, agents=["robot_0"])
    summary = provenance_summary([old])
    assert all(list(counts) == [NOT_RECORDED] for counts in summary.values())


def test_report_of_records_without_provenance_says_they_predate_it(tmp_path):
    old = [
        EpisodeRecord(scenario="scenario1", configuration="never", seed=k, agents=["robot_0"])
        for k in range(2)
    ]
    text = write_report(old, tmp_path).read_text()
    assert "All 2 records predate the provenance fields" in text
    assert provenance()["machine"] not in text  # nothing is made up for them
    assert "on the machine that ran them (not in the records)" in text
    assert "- Machine:" not in text


def test_report_quotes_the_sweeps_own_report_for_old_records(tmp_path):
    old = [EpisodeRecord(scenario="scenario1", configuration="never", seed=0, agents=["r"])]
    sweep_report = (
        "# semnav benchmark report\n\nGenerated 2026-12-13 00:59 UTC by `semnav bench "
        "--workers 2`.\n\nMachine: Test CPU 9000, 64 cores.\n"
    )
    first = write_report(old, tmp_path / "a", earlier=sweep_report).read_text()
    quote = (
        '"Generated 2026-12-13 00:59 UTC by `semnav bench --workers 2`"; '
        '"Machine: Test CPU 9000, 64 cores"'
    )
    assert f"- The report the sweep wrote when it ran says: {quote}" in first
    # Regenerated from the regenerated report, the quote survives ...
    second = write_report(old, tmp_path / "b", earlier=first).read_text()
    assert quote in second
    # ... but a report `semnav report` wrote (the machine that wrote it) is not quoted.
    by_report = sweep_report.replace("semnav bench --workers 2", "semnav report results/bench")
    third = write_report(old, tmp_path / "c", earlier=by_report).read_text()
    assert "Test CPU 9000" not in third


def test_semnav_run_record_carries_provenance(tmp_path, monkeypatch):
    from semnav_bench import cli

    monkeypatch.setattr(
        "semnav_bench.rollout.run_episode",
        lambda env, policy, **kw: EpisodeRecord(
            scenario=kw["scenario"],
            configuration=kw["configuration"],
            seed=kw["seed"],
            agents=list(env.possible_agents),
        ),
    )
    argv = ["run", "scenario1", "--coordination", "never", "--out", str(tmp_path)]
    assert cli.main(argv) == 0
    record = json.loads((tmp_path / "scenario1_never_seed0.json").read_text())
    p = record["provenance"]
    assert p["command"] == "semnav " + shlex.join(argv)
    assert (p["machine"], p["commit"]) == (provenance()["machine"], provenance()["commit"])
    assert "numpy" in p["packages"]
