"""The typed, frozen world model that everything downstream of the graph reads.

Only ``semnav_env.semantics`` touches rdflib; these dataclasses carry plain strings (node names,
the local part of each node's IRI) and float tuples (metres), never URIRefs.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

Point = tuple[float, float]


class BoundaryKind(enum.Enum):
    WALL = "Wall"
    OBSTACLE = "Obstacle"
    VIRTUAL = "VirtualBoundary"

    @property
    def physical(self) -> bool:
        """Walls and obstacles are pymunk shapes; virtual boundaries are constraints only."""
        return self is not BoundaryKind.VIRTUAL


@dataclass(frozen=True, kw_only=True)
class Area:
    name: str
    polygon: tuple[Point, ...]  # exterior ring, counter-clockwise, not closed (first != last)
    interfaces: tuple[str, ...]  # sorted interface names
    boundaries: tuple[str, ...]  # sorted boundary names
    speed_limit_mps: float | None = None
    clearance_m: float | None = None  # soft radius r_soft inside this area
    keep_out: bool = False


@dataclass(frozen=True, kw_only=True)
class Interface:
    name: str
    line: tuple[Point, Point]
    areas: tuple[str, str]  # the two areas it joins, sorted
    objectives: tuple[str, ...]
    events: tuple[str, ...]

    def other_area(self, area: str) -> str:
        a, b = self.areas
        if area == a:
            return b
        if area == b:
            return a
        raise KeyError(f"interface {self.name!r} does not join area {area!r}")


@dataclass(frozen=True, kw_only=True)
class Boundary:
    name: str
    kind: BoundaryKind
    vertices: tuple[Point, ...]  # polygon ring (not closed) or polyline
    closed: bool  # True for a POLYGON, False for a LINESTRING


@dataclass(frozen=True, kw_only=True)
class Objective:
    name: str
    line: tuple[Point, Point]
    interface: str


@dataclass(frozen=True, kw_only=True)
class Event:
    name: str
    interface: str


def _frozen(d: Mapping[Any, Any]) -> Mapping[Any, Any]:
    return MappingProxyType(dict(d))


@dataclass(frozen=True, kw_only=True)
class WorldModel:
    """A snapshot of the semantic map. ``version`` increases with every run-time graph edit."""

    source: str  # file (or description) the map came from, for error messages
    areas: Mapping[str, Area]
    interfaces: Mapping[str, Interface]
    boundaries: Mapping[str, Boundary]
    objectives: Mapping[str, Objective]
    events: Mapping[str, Event]
    version: int = 0
    _between: Mapping[frozenset[str], str] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for name in ("areas", "interfaces", "boundaries", "objectives", "events"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
        between = {frozenset(i.areas): i.name for i in self.interfaces.values()}
        object.__setattr__(self, "_between", _frozen(between))

    def interface_between(self, a: str, b: str) -> Interface | None:
        """The interface joining areas ``a`` and ``b``, or None if they are not adjacent."""
        name = self._between.get(frozenset((a, b)))
        return None if name is None else self.interfaces[name]

    def neighbours(self, area: str) -> tuple[str, ...]:
        """Areas adjacent to ``area`` through one interface, sorted."""
        return tuple(
            sorted(self.interfaces[i].other_area(area) for i in self.areas[area].interfaces)
        )

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over all areas and boundaries."""
        pts = [p for a in self.areas.values() for p in a.polygon]
        pts += [p for b in self.boundaries.values() for p in b.vertices]
        xs, ys = zip(*pts, strict=True)
        return (min(xs), min(ys), max(xs), max(ys))


@dataclass(frozen=True, kw_only=True)
class HorizonLeg:
    """One crossing inside a semantic horizon: from ``horizon_areas[position]`` into the next
    route area through ``interface``. A route that revisits an area (into a bay and back out)
    crosses one interface twice, once each way: the legs, not the interface, say which way."""

    position: int  # index into RelevantElements.horizon_areas of the area it leaves
    from_area: str
    to_area: str
    interface: str
    objectives: tuple[str, ...]  # the interface's objectives, sorted


@dataclass(frozen=True, kw_only=True)
class RelevantElements:
    """Algorithm 1's output for one agent at one mode, over its semantic horizon.

    Tuples are ordered by route position first, then by name, so the MPC's parameter slots are
    filled deterministically.
    """

    agent: str
    mode: int
    horizon_areas: tuple[str, ...]  # P_i[m_i .. m_i + N_h], clipped at the route's end
    boundaries: tuple[Boundary, ...]  # B_i: walls, obstacles, virtual boundaries of those areas
    inactive_interfaces: tuple[Interface, ...]  # V_i: constrained as virtual boundaries
    active_interfaces: tuple[Interface, ...]  # I_i: P[j] -> P[j+1], in route order
    objectives: tuple[Objective, ...]  # O_i: of the active interfaces, in route order
    events: tuple[Event, ...]  # E_i: of the active interfaces, in route order
    legs: tuple[HorizonLeg, ...] = ()  # each crossing of the horizon, in route order

    @property
    def constraints(self) -> tuple[Boundary | Interface, ...]:
        """W_i = B_i ∪ V_i: everything the MPC keeps the agent away from."""
        return self.boundaries + self.inactive_interfaces


@dataclass(frozen=True, kw_only=True)
class GoalPose:
    """Where a route ends inside its last area: a position, optionally a heading.

    The agent finishes when its centre is within ``tolerance_m`` of ``position`` (and, with a
    heading, its heading within ``heading_tolerance_rad`` of it).
    """

    position: Point
    heading_rad: float | None = None
    tolerance_m: float = 0.2
    heading_tolerance_rad: float = 0.35


@dataclass(frozen=True, kw_only=True)
class Route:
    agent: str
    areas: tuple[str, ...]
    goal: GoalPose | None = None  # None: the route ends on entering its last area


FINISH_MODES = ("leave", "park")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """A map plus agents with routes and episode settings."""

    name: str
    source: str  # scenario file
    map_path: str
    routes: tuple[Route, ...]  # in agent order
    max_cycles: int = 400
    description: str = ""
    # What a finished agent does: "leave" the world (the paper's scenarios) or "park" where it
    # stopped and stay there as an obstacle of the map (sn:Obstacle) that others must avoid.
    finish: str = "leave"

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(r.agent for r in self.routes)
