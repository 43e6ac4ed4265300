"""Contracts between the env, the policies and the benchmark: small, typed, dependency-free.

It holds the values that cross those boundaries, so that producers and consumers agree on
them by type rather than by spelling. For now: the status of a solve (:class:`SolveStatus`)
and the telemetry a policy returns with its actions (:class:`Telemetry`). The ``WorldView``
and ``Policy`` protocols will move here too.

Example:
    >>> from semnav_env.api import SolveStatus
    >>> SolveStatus.parse("solver_failed: division by zero")
    <SolveStatus.SOLVER_FAILED: 'solver_failed'>
    >>> SolveStatus.parse("ok").failed, SolveStatus.INFEASIBLE.failed
    (False, True)
    >>> SolveStatus.OK == "ok"  # a StrEnum: old string comparisons and JSON keep working
    True
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from typing import Any, TypedDict

__all__ = ["SolveStatus", "Telemetry"]


class SolveStatus(enum.StrEnum):
    """How one set's solve ended (paper, Table II counts the failures).

    * ``OK``: converged.
    * ``INEXACT``: stopped at the iteration cap with a plan that meets the constraints to the
      configured tolerance; applied, not a failure.
    * ``INFEASIBLE``: the plan comes inside the hard radius of a wall, an inactive interface or
      a robot (or the solver says infeasible); a failure.
    * ``SOLVER_FAILED``: no usable plan (the solver raised, gave NaNs or did not converge); a
      failure, the fallback is applied.

    Members are ``str`` (``enum.StrEnum``), equal to their values.
    """

    OK = "ok"
    INEXACT = "inexact"
    INFEASIBLE = "infeasible"
    SOLVER_FAILED = "solver_failed"

    @property
    def failed(self) -> bool:
        """Whether this status counts as a solver failure: everything but ok and inexact."""
        return self not in _SUCCESSES

    @classmethod
    def parse(cls, value: object) -> SolveStatus:
        """The status ``value`` stands for.

        A member, its exact value, or a value followed by ``": detail"`` (what the MPC reports
        when a solve raises: ``"solver_failed: <exception>"``) give that member. Anything else
        -- an unknown string, None, a number -- is ``SOLVER_FAILED``: a status nobody can read
        must count as a failure, never silently as a success.
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, str):
            head = value.split(":", 1)[0].strip()
            try:
                return cls(head)
            except ValueError:
                pass
        return cls.SOLVER_FAILED


_SUCCESSES = frozenset({SolveStatus.OK, SolveStatus.INEXACT})


class Telemetry(TypedDict, total=False):
    """What ``policy.predict(observations, view)`` returns beside the actions (every key is
    optional; a policy reports what it has). Keys of the per-set mappings are set keys
    (``"robot_0+robot_1"``) for the MPC, agent names for per-agent policies.

    The benchmark (``semnav_bench.rollout``) reads ``solve_time_s``, ``config_time_s``,
    ``sets`` and ``status``; renderers read ``predicted`` and ``sets``.
    """

    sets: Sequence[Sequence[str]]  # the coordinating sets this step
    solve_time_s: Mapping[str, float]  # per set (or agent): wall time of its solve [s]
    status: Mapping[str, SolveStatus | str]  # per set: a SolveStatus (or a string parse() reads)
    config_time_s: float | None  # time spent reconfiguring this step [s], None if it did not
    iterations: Mapping[str, int]  # per set: solver iterations
    predicted: Mapping[str, Any]  # per agent: predicted positions (N+1, 2)
    fallback: Mapping[str, bool]  # per agent: a fallback action was applied
    solve_time_max_s: float  # max over sets [s]
    solve_time_sum_s: float  # sum over sets [s]
