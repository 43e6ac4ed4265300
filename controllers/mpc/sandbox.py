"""A tiny closed-loop world for developing and testing the MPC without the env.

It implements the env's world view protocol (``semnav_env.api.WorldView``) on the paper's grid
warehouse (the real semantic map and its Algorithm 1), with exact unicycle integration over the
0.25 s control period instead of the physics, and the env's rule for entering the next area
(``semnav_env.routes.advance``: the centre's motion over a step crosses the active interface).

Example:
    >>> view = corridor_case()
    >>> view.route("robot_0")[:2]
    ('X_0_0', 'H_0_0')
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely

from controllers.mpc.model import unicycle_exact, wrap_angle
from semnav_env.api import Policy, RouteLeg, WorldView
from semnav_env.moving import MovingObstacle
from semnav_env.robot import RobotParams, Timing
from semnav_env.routes import advance, route_legs
from semnav_env.semantics import SemanticMap, load_map_from_string
from semnav_env.semantics.generate import paper_warehouse
from semnav_env.semantics.model import GoalPose, RelevantElements, WorldModel


def sandbox_map() -> SemanticMap:
    """The paper's grid warehouse (``semnav_env.semantics.generate``) as a live semantic map."""
    return load_map_from_string(paper_warehouse().to_turtle(), source="sandbox warehouse")


@dataclass
class SandboxView:
    """The env's read-only world view, on the sandbox world, plus a ``step`` to simulate."""

    semantic_map: SemanticMap
    routes: dict[str, tuple[str, ...]]
    _states: dict[str, np.ndarray]
    robot: RobotParams = field(default_factory=RobotParams)
    timing: Timing = field(default_factory=Timing)
    step_count: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    done: dict[str, int] = field(default_factory=dict)  # agent -> completion step
    collisions: list[dict[str, Any]] = field(default_factory=list)
    min_wall_clearance_m: float = np.inf
    min_agent_separation_m: float = np.inf

    def __post_init__(self) -> None:
        self.possible_agents = tuple(self.routes)
        for a in self.routes:
            self.modes.setdefault(a, 0)
        phys = [b for b in self.world.boundaries.values() if b.kind.physical]
        self._walls = shapely.polygons([list(b.vertices) for b in phys])
        self._wall_names = [b.name for b in phys]
        self._legs = {a: route_legs(self.world, r) for a, r in self.routes.items()}
        self._update_done()

    def as_world_view(self) -> WorldView:
        """This view as the protocol controllers take (the type checker checks it does)."""
        return self

    # --- world view API ---
    @property
    def world(self) -> WorldModel:
        return self.semantic_map.world

    @property
    def graph_version(self) -> int:
        return self.semantic_map.version

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(a for a in self.possible_agents if a not in self.done)

    @property
    def moving_obstacles(self) -> Mapping[str, MovingObstacle]:
        """The sandbox has none."""
        return {}

    @property
    def time_s(self) -> float:
        return self.step_count * self.timing.control_period_s

    def route(self, agent: str) -> tuple[str, ...]:
        return self.routes[agent]

    def legs(self, agent: str) -> tuple[RouteLeg, ...]:
        """The route's interfaces (``semnav_env.routes.route_legs``, as the env's)."""
        return self._legs[agent]

    def goal(self, agent: str) -> GoalPose | None:
        """Sandbox routes end on entering their last area (no goal poses)."""
        return None

    def mode(self, agent: str) -> int:
        return self.modes[agent]

    def state(self, agent: str) -> np.ndarray:
        return self._states[agent].copy()

    def states(self) -> dict[str, np.ndarray]:
        return {a: self.state(a) for a in self.agents}

    def relevant_elements(self, agent: str, horizon: int = 2) -> RelevantElements:
        return self.semantic_map.relevant_elements(
            agent, self.routes[agent], self.modes[agent], horizon
        )

    # --- simulation ---
    def _update_done(self) -> None:
        """An agent is done on entering its route's last area (the env without goal poses)."""
        for a in self.agents:
            if self.modes[a] == len(self.routes[a]) - 1:
                self.done[a] = self.step_count

    def step(self, actions: Mapping[str, np.ndarray]) -> None:
        rb, dt = self.robot, self.timing.control_period_s
        active = self.agents
        before = {a: self._states[a][:2].tolist() for a in active}
        for a in active:
            u = np.clip(np.asarray(actions[a], float), rb.action_low, rb.action_high)
            s = unicycle_exact(self._states[a], u, dt, rb.v_min_mps, rb.v_max_mps)
            s[2] = wrap_angle(s[2])
            self._states[a] = s
        self.step_count += 1
        r = rb.footprint_radius_m
        pts = shapely.points([self._states[a][:2] for a in active])
        for k, a in enumerate(active):
            d = shapely.distance(pts[k], self._walls)
            self.min_wall_clearance_m = min(self.min_wall_clearance_m, float(d.min()) - r)
            for j in np.nonzero(d < r)[0]:
                self.collisions.append(
                    {
                        "step": self.step_count,
                        "agent": a,
                        "kind": "wall",
                        "with": self._wall_names[j],
                        "depth_m": r - float(d[j]),
                    }
                )
            for b in active[k + 1 :]:
                dd = float(np.linalg.norm(self._states[a][:2] - self._states[b][:2]))
                self.min_agent_separation_m = min(self.min_agent_separation_m, dd - 2 * r)
                if dd < 2 * r:
                    self.collisions.append(
                        {
                            "step": self.step_count,
                            "agent": a,
                            "kind": "agent",
                            "with": b,
                            "depth_m": 2 * r - dd,
                        }
                    )
        for a in active:  # the env's rule: the motion over the step crosses the interface
            self.modes[a], _ = advance(
                self._legs[a], self.modes[a], before[a], self._states[a][:2].tolist()
            )
        self._update_done()


def run_closed_loop(policy: Policy, view: SandboxView, max_steps: int = 400) -> dict[str, Any]:
    """Run ``policy`` on ``view`` until every agent is done or ``max_steps``; return metrics."""
    policy.reset(view)
    telemetry = []
    while view.agents and view.step_count < max_steps:
        actions, tel = policy.predict({}, view)
        telemetry.append(tel)
        view.step(actions)
    return {
        "done": dict(view.done),
        "steps": view.step_count,
        "collisions": list(view.collisions),
        "min_wall_clearance_m": view.min_wall_clearance_m,
        "min_agent_separation_m": view.min_agent_separation_m,
        "telemetry": telemetry,
    }


def _view(
    routes: Mapping[str, tuple[str, ...]], states: Mapping[str, Sequence[float]]
) -> SandboxView:
    return SandboxView(
        semantic_map=sandbox_map(),
        routes=dict(routes),
        _states={a: np.asarray(s, dtype=float) for a, s in states.items()},
    )


def corridor_case() -> SandboxView:
    """One agent along the straight corridor H_0_0 from X_0_0 to X_1_0 and on to H_1_0."""
    return _view(
        {"robot_0": ("X_0_0", "H_0_0", "X_1_0", "H_1_0")}, {"robot_0": (1.0, 1.0, 0.0, 0.0)}
    )


def corner_case() -> SandboxView:
    """One agent along H_0_0, turning left at X_1_0 into V_1_0 (inner corner at (9, 2))."""
    return _view(
        {"robot_0": ("H_0_0", "X_1_0", "V_1_0", "X_1_1")}, {"robot_0": (4.0, 0.6, 0.0, 0.0)}
    )


def intersection_case(offsets_m: Sequence[float] = (2.0, 2.5, 3.0, 3.5)) -> SandboxView:
    """Four agents reach the 4-way intersection X_1_1 (10, 8) nearly together, one from each
    side, each going straight through (scenario 4's routes); ``offsets_m`` are their distances
    from the intersection's edge (all equal is a perfectly symmetric deadlock)."""
    c = np.array([10.0, 8.0])
    routes = {
        "robot_0": ("H_0_1", "X_1_1", "H_1_1", "X_2_1"),
        "robot_1": ("H_1_1", "X_1_1", "H_0_1", "X_0_1"),
        "robot_2": ("V_1_0", "X_1_1", "V_1_1", "X_1_2"),
        "robot_3": ("V_1_1", "X_1_1", "V_1_0", "X_1_0"),
    }
    d = [1.0 + o for o in offsets_m]
    states = {
        "robot_0": (c[0] - d[0], c[1] - 0.1, 0.0, 0.0),
        "robot_1": (c[0] + d[1], c[1] + 0.1, np.pi, 0.0),
        "robot_2": (c[0] + 0.1, c[1] - d[2], np.pi / 2, 0.0),
        "robot_3": (c[0] - 0.1, c[1] + d[3], -np.pi / 2, 0.0),
    }
    return _view(routes, states)
