"""A tiny closed-loop world for developing and testing the MPC without the env.

It mirrors the env's world view (``semnav_env/env_contract.md``) on a hand-built
:class:`~semnav_env.semantics.model.WorldModel` of the grid warehouse (the same names and
geometry as ``semnav_env.semantics.generate``), with a direct (non-SPARQL) Algorithm 1 and exact
unicycle integration over the 0.25 s control period.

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

from controllers.mpc.geometry import points_in_polygon
from controllers.mpc.model import unicycle_exact
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import (
    Area,
    Boundary,
    BoundaryKind,
    Event,
    Interface,
    Objective,
    RelevantElements,
    WorldModel,
)

Box = tuple[float, float, float, float]


def _ring(b: Box) -> tuple[tuple[float, float], ...]:
    x0, y0, x1, y1 = b
    return ((x0, y0), (x1, y0), (x1, y1), (x0, y1))


def grid_world(
    xs: Sequence[float] = (1.0, 10.0, 19.0),
    ys: Sequence[float] = (1.0, 8.0, 15.0, 22.0),
    width: float = 2.0,
    wall: float = 0.2,
) -> WorldModel:
    """The grid warehouse as a WorldModel (same layout and names as the lead's map)."""
    h, t = width / 2, wall
    areas: dict[str, dict[str, Any]] = {}
    boundaries: dict[str, Boundary] = {}
    interfaces: dict[str, Interface] = {}
    objectives: dict[str, Objective] = {}
    events: dict[str, Event] = {}

    def add_area(name: str, box: Box) -> None:
        areas[name] = {"polygon": _ring(box), "interfaces": [], "boundaries": []}

    def add_wall(area: str, side: str, box: Box) -> None:
        name = f"W_{area}_{side}"
        boundaries[name] = Boundary(
            name=name, kind=BoundaryKind.WALL, vertices=_ring(box), closed=True
        )
        areas[area]["boundaries"].append(name)

    def add_interface(a: str, b: str, line: tuple[tuple[float, float], tuple[float, float]]):
        sfx = f"{a}_{b}"
        name = f"I_{sfx}"
        interfaces[name] = Interface(
            name=name,
            line=line,
            areas=tuple(sorted((a, b))),
            objectives=(f"O_{sfx}",),
            events=(f"E_{sfx}",),
        )
        objectives[f"O_{sfx}"] = Objective(name=f"O_{sfx}", line=line, interface=name)
        events[f"E_{sfx}"] = Event(name=f"E_{sfx}", interface=name)
        areas[a]["interfaces"].append(name)
        areas[b]["interfaces"].append(name)

    nc, nr = len(xs), len(ys)
    edges = [((c, r), (c + 1, r)) for r in range(nr) for c in range(nc - 1)]
    edges += [((c, r), (c, r + 1)) for c in range(nc) for r in range(nr - 1)]
    open_sides: dict[tuple[int, int], set[str]] = {}
    for (c, r), (c2, r2) in edges:
        hor = r == r2
        open_sides.setdefault((c, r), set()).add("e" if hor else "n")
        open_sides.setdefault((c2, r2), set()).add("w" if hor else "s")
    for c, x in enumerate(xs):
        for r, y in enumerate(ys):
            name = f"X_{c}_{r}"
            add_area(name, (x - h, y - h, x + h, y + h))
            sides = {
                "n": (x - h - t, y + h, x + h + t, y + h + t),
                "s": (x - h - t, y - h - t, x + h + t, y - h),
                "e": (x + h, y - h - t, x + h + t, y + h + t),
                "w": (x - h - t, y - h - t, x - h, y + h + t),
            }
            for side in sorted({"n", "e", "s", "w"} - open_sides.get((c, r), set())):
                add_wall(name, side, sides[side])
    for (c, r), (c2, r2) in edges:
        a, b = f"X_{c}_{r}", f"X_{c2}_{r2}"
        if r == r2:
            name, x0, x1, y = f"H_{c}_{r}", xs[c] + h, xs[c2] - h, ys[r]
            add_area(name, (x0, y - h, x1, y + h))
            add_wall(name, "n", (x0, y + h, x1, y + h + t))
            add_wall(name, "s", (x0, y - h - t, x1, y - h))
            add_interface(a, name, ((x0, y - h), (x0, y + h)))
            add_interface(name, b, ((x1, y - h), (x1, y + h)))
        else:
            name, y0, y1, x = f"V_{c}_{r}", ys[r] + h, ys[r2] - h, xs[c]
            add_area(name, (x - h, y0, x + h, y1))
            add_wall(name, "e", (x + h, y0, x + h + t, y1))
            add_wall(name, "w", (x - h - t, y0, x - h, y1))
            add_interface(a, name, ((x - h, y0), (x + h, y0)))
            add_interface(name, b, ((x - h, y1), (x + h, y1)))
    return WorldModel(
        source="sandbox grid",
        areas={
            n: Area(
                name=n,
                polygon=d["polygon"],
                interfaces=tuple(sorted(d["interfaces"])),
                boundaries=tuple(sorted(d["boundaries"])),
            )
            for n, d in areas.items()
        },
        interfaces=interfaces,
        boundaries=boundaries,
        objectives=objectives,
        events=events,
    )


def relevant_elements(
    world: WorldModel, agent: str, route: Sequence[str], mode: int, horizon: int = 2
) -> RelevantElements:
    """Algorithm 1, directly on the WorldModel (reading of ``api_contract.md``)."""
    idx = list(range(mode, min(mode + horizon, len(route) - 1) + 1))
    areas = tuple(route[j] for j in idx)
    bnames: list[str] = []
    inactive: list[str] = []
    active: list[Interface] = []
    for j in idx:
        a = world.areas[route[j]]
        bnames += [b for b in a.boundaries if b not in bnames]
        near = {route[k] for k in (j - 1, j + 1) if 0 <= k < len(route)}
        for iname in a.interfaces:
            other = world.interfaces[iname].other_area(route[j])
            if (other not in near or world.areas[other].keep_out) and iname not in inactive:
                inactive.append(iname)
        if j + 1 < len(route):
            itf = world.interface_between(route[j], route[j + 1])
            assert itf is not None, f"route {route[j]} -> {route[j + 1]} has no interface"
            active.append(itf)
    return RelevantElements(
        agent=agent,
        mode=mode,
        horizon_areas=areas,
        boundaries=tuple(world.boundaries[b] for b in bnames),
        inactive_interfaces=tuple(world.interfaces[i] for i in inactive),
        active_interfaces=tuple(active),
        objectives=tuple(world.objectives[o] for i in active for o in i.objectives),
        events=tuple(world.events[e] for i in active for e in i.events),
    )


@dataclass
class SandboxView:
    """The env's read-only world view, on the sandbox world, plus a ``step`` to simulate."""

    world: WorldModel
    routes: dict[str, tuple[str, ...]]
    _states: dict[str, np.ndarray]
    robot: RobotParams = field(default_factory=RobotParams)
    timing: Timing = field(default_factory=Timing)
    graph_version: int = 0
    step_count: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    done: dict[str, int] = field(default_factory=dict)  # agent -> completion step
    collisions: list[dict] = field(default_factory=list)
    min_wall_clearance_m: float = np.inf
    min_agent_separation_m: float = np.inf

    def __post_init__(self) -> None:
        self.possible_agents = tuple(self.routes)
        for a in self.routes:
            self.modes.setdefault(a, 0)
        phys = [b for b in self.world.boundaries.values() if b.kind.physical]
        self._walls = shapely.polygons([list(b.vertices) for b in phys])
        self._wall_names = [b.name for b in phys]
        self._update_modes()

    # --- world view API ---
    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(a for a in self.possible_agents if a not in self.done)

    def route(self, agent: str) -> tuple[str, ...]:
        return self.routes[agent]

    def mode(self, agent: str) -> int:
        return self.modes[agent]

    def state(self, agent: str) -> np.ndarray:
        return self._states[agent].copy()

    def states(self) -> dict[str, np.ndarray]:
        return {a: self.state(a) for a in self.agents}

    def relevant_elements(self, agent: str, horizon: int = 2) -> RelevantElements:
        return relevant_elements(self.world, agent, self.routes[agent], self.modes[agent], horizon)

    # --- simulation ---
    def _update_modes(self) -> None:
        for a in self.agents:
            r = self.routes[a]
            p = self._states[a][None, :2]
            while (
                self.modes[a] + 1 < len(r)
                and points_in_polygon(
                    p, np.asarray(self.world.areas[r[self.modes[a] + 1]].polygon)
                )[0]
            ):
                self.modes[a] += 1
            if self.modes[a] == len(r) - 1:
                self.done[a] = self.step_count

    def step(self, actions: Mapping[str, np.ndarray]) -> None:
        rb, dt = self.robot, self.timing.control_period_s
        active = self.agents
        for a in active:
            u = np.clip(np.asarray(actions[a], float), rb.action_low, rb.action_high)
            self._states[a] = unicycle_exact(self._states[a], u, dt, rb.v_min_mps, rb.v_max_mps)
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
        self._update_modes()


def run_closed_loop(policy: Any, view: SandboxView, max_steps: int = 400) -> dict:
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


def _view(routes: dict[str, tuple[str, ...]], states: dict[str, Sequence[float]]) -> SandboxView:
    return SandboxView(
        world=grid_world(),
        routes=routes,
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
