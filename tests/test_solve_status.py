"""The status of a solve is a typed value end to end (issue 16): every failure is counted."""

from __future__ import annotations

import json

import numpy as np
import pytest

import semnav_env
from semnav_bench.metrics import cell_metrics, failed_solve_steps, failures_by_status, infeasible
from semnav_bench.rollout import FAILURE_STATUSES, EpisodeRecord, run_episode
from semnav_env.api import SolveStatus


def test_the_enum_and_its_values():
    assert [s.value for s in SolveStatus] == ["ok", "inexact", "infeasible", "solver_failed"]
    assert frozenset({SolveStatus.INFEASIBLE, SolveStatus.SOLVER_FAILED}) == FAILURE_STATUSES
    assert json.dumps({"s": SolveStatus.INEXACT}) == '{"s": "inexact"}'


@pytest.mark.parametrize(
    ("raw", "status"),
    [
        ("ok", SolveStatus.OK),
        (SolveStatus.INEXACT, SolveStatus.INEXACT),
        ("infeasible", SolveStatus.INFEASIBLE),
        ("solver_failed", SolveStatus.SOLVER_FAILED),
        ("solver_failed: ValueError('nan in the gradient')", SolveStatus.SOLVER_FAILED),
        ("infeasible: relaxed", SolveStatus.INFEASIBLE),
        ("OK?", SolveStatus.SOLVER_FAILED),
        ("", SolveStatus.SOLVER_FAILED),
        (None, SolveStatus.SOLVER_FAILED),
        (3, SolveStatus.SOLVER_FAILED),
    ],
)
def test_parse_reads_members_values_and_detailed_values_and_fails_the_rest(raw, status):
    assert SolveStatus.parse(raw) is status
    assert status.failed == (status not in (SolveStatus.OK, SolveStatus.INEXACT))


class _Scripted:
    """A policy that brakes and reports the given status for one 'set' each step."""

    def __init__(self, statuses):
        self.statuses = list(statuses)

    def reset(self, view):
        self.k = 0

    def predict(self, observations, view):
        status = self.statuses[min(self.k, len(self.statuses) - 1)]
        self.k += 1
        return (
            {a: np.array([-0.5, 0.0], np.float32) for a in observations},
            {"status": {"robot_0+robot_1": status}, "solve_time_s": {"robot_0+robot_1": 0.0}},
        )


def test_every_failure_status_of_the_telemetry_is_counted_in_table_ii():
    env = semnav_env.parallel_env("scenario1", max_cycles=6)
    statuses = [
        SolveStatus.OK,
        "inexact",
        "solver_failed: RuntimeError('boom')",
        SolveStatus.INFEASIBLE,
        "weird",
        "ok",
    ]
    record = run_episode(
        env, _Scripted(statuses), seed=0, scenario="scenario1", configuration="scripted"
    )
    assert [(f["step"], f["status"], f.get("detail")) for f in record.solver_failures] == [
        (3, "solver_failed", "solver_failed: RuntimeError('boom')"),
        (4, "infeasible", None),
        (5, "solver_failed", "weird"),
    ]
    assert infeasible(record) and failed_solve_steps(record) == 3
    back = EpisodeRecord.from_dict(json.loads(json.dumps(record.to_dict())))
    assert failures_by_status([back]) == {SolveStatus.INFEASIBLE: 1, SolveStatus.SOLVER_FAILED: 2}
    assert cell_metrics([back]).infeasible_runs == 1


def test_records_written_before_the_enum_count_the_same():
    old = EpisodeRecord(
        scenario="s",
        configuration="c",
        seed=0,
        agents=["a"],
        solver_failures=[
            {"step": 1, "set": "a", "status": "solver_failed: x"},
            {"step": 2, "set": "a", "status": "ok"},
        ],
        solve_time_max_s=[0.1, 0.1],
    )
    assert infeasible(old) and failed_solve_steps(old) == 1
    assert cell_metrics([old]).failed_solve_fraction == 0.5
