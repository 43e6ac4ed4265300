"""Contracts between the env, the policies and the benchmark: small, typed, dependency-free.

It holds the values that cross those boundaries, so that producers and consumers agree on
them by type rather than by spelling:

* :class:`WorldView`: what a controller may read of the world (the env's
  :class:`semnav_env.world_view.WorldView` and test sandboxes implement it);
* :class:`Policy`: what acts (the MPC, RL policies, heuristics);
* :class:`RouteLeg`: one interface of an agent's route;
* :class:`SolveStatus` and :class:`Telemetry`: what a policy reports beside its actions.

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
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, TypedDict, runtime_checkable

if TYPE_CHECKING:  # annotations only: this module stays free of heavy imports
    import numpy as np

    from semnav_env.moving import MovingObstacle
    from semnav_env.robot import RobotParams, Timing
    from semnav_env.semantics.model import GoalPose, RelevantElements, WorldModel
    from semnav_env.semantics.semantic_map import SemanticMap

__all__ = ["Policy", "RouteLeg", "SolveStatus", "Telemetry", "WorldView"]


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
    # per set that started inside the hard radius: how deep [m]
    started_inside: Mapping[str, float]
    solve_time_max_s: float  # max over sets [s]
    solve_time_sum_s: float  # sum over sets [s]


@dataclass(frozen=True)
class RouteLeg:
    """Geometry of one route step: the interface from ``route[j]`` into ``route[j + 1]``.

    Read-only (frozen); the world view hands them out (``WorldView.legs``).

    Attributes:
        interface: Name of the interface.
        area: The area it leads into (``route[j + 1]``).
        p0: First endpoint of the interface line, metres.
        p1: Second endpoint, metres.
        side: Sign of ``cross(p1 - p0, q - p0)`` for points ``q`` in ``area``.
        togo_after: Distance to go from this interface's midpoint to the goal, metres
            (midpoint to midpoint over the later interfaces).

    Example:
        >>> import semnav_env
        >>> env = semnav_env.parallel_env("scenario1")
        >>> leg = env.world_view.legs("robot_0")[0]
        >>> leg.area == env.world_view.route("robot_0")[1]
        True
    """

    interface: str
    area: str
    p0: tuple[float, float]
    p1: tuple[float, float]
    side: float
    togo_after: float


@runtime_checkable
class WorldView(Protocol):
    """What controllers may read of the world: live, read-only (``semnav_env/env_contract.md``).

    The env's :class:`semnav_env.world_view.WorldView` implements it, and so does the MPC's test
    sandbox (``controllers.mpc.sandbox.SandboxView``). States are copies; the world model is a
    frozen snapshot with moving obstacles where they are now.
    """

    @property
    def robot(self) -> RobotParams: ...

    @property
    def timing(self) -> Timing: ...

    @property
    def world(self) -> WorldModel: ...

    @property
    def semantic_map(self) -> SemanticMap: ...

    @property
    def graph_version(self) -> int: ...

    @property
    def step_count(self) -> int: ...

    @property
    def agents(self) -> tuple[str, ...]: ...

    @property
    def possible_agents(self) -> tuple[str, ...]: ...

    @property
    def moving_obstacles(self) -> Mapping[str, MovingObstacle]: ...

    def route(self, agent: str) -> tuple[str, ...]: ...

    def legs(self, agent: str) -> tuple[RouteLeg, ...]: ...

    def goal(self, agent: str) -> GoalPose | None: ...

    def mode(self, agent: str) -> int: ...

    def state(self, agent: str) -> np.ndarray: ...

    def states(self) -> dict[str, np.ndarray]: ...

    def relevant_elements(self, agent: str, horizon: int = 2) -> RelevantElements: ...


@runtime_checkable
class Policy(Protocol):
    """What the env's evaluation loop calls (``semnav_bench.rollout.run_episode``).

    A policy that holds resources (the MPC's set-solver workers) may also have ``close()``;
    whoever made it calls it when done (``semnav_bench.sweep.run_job`` does).

    Example:
        >>> import numpy as np
        >>> class Brake:
        ...     def reset(self, view): pass
        ...     def predict(self, observations, view):
        ...         return {a: np.zeros(2, np.float32) for a in observations}, {}
        >>> isinstance(Brake(), Policy)
        True
    """

    def reset(self, view: WorldView) -> None:
        """Called after ``env.reset``, with the env's read-only world view."""

    def predict(
        self, observations: Mapping[str, np.ndarray], view: WorldView
    ) -> tuple[dict[str, np.ndarray], Mapping[str, Any]]:
        """Actions ``{agent: [a, omega] float32}`` for the active agents, and the telemetry
        (:class:`Telemetry`'s keys)."""
