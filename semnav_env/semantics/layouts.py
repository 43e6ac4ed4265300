"""Seeded layout families: the maps people have, as a test and benchmark suite for navigation.

Each family draws its geometry, robot count and routes from ``numpy.random.default_rng(seed)``
and describes the map as a :class:`~semnav_env.semantics.builder.FloorPlan` (area polygons and
obstacles); the map builder derives interfaces on shared edges, walls on unshared ones,
objectives and events. Robots are 0.3 m discs; corridors are 1.6-2.4 m wide.

========== ============================================================== ========
family     layout                                                         robots
========== ============================================================== ========
office     corridor with rooms on both sides, 0.2 m deep door areas        2-8
obstacles  corridor 1.8-2.4 m with obstacles narrowing it to one lane      1-6
ring       ring corridor around a block, optional spokes to hubs           4-8
junctions  a tree of Y- (non-right angles) and T-junctions                 3-8
queue      one 20-30 m corridor, a queue one way and oncoming robots       4-8
hall       open hall of cells (no walls between them) with pillars         4-12
mixed      office wing + hall + corridor with obstacles                    6-12
========== ============================================================== ========

The robot count is always drawn first, so ``robots=`` changes the routes but not the map.

Command line: ``python -m semnav_env.semantics.layouts office --seed 3 -o out/layouts`` writes
``office_s3.ttl`` and ``office_s3.toml``; ``all --seeds 0..9`` writes every family and seed.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import MultiPoint, Polygon
from shapely.strtree import STRtree

from semnav_env.semantics.builder import (
    AreaSpec,
    FloorPlan,
    ObstacleSpec,
    build_map,
    build_turtle,
)
from semnav_env.semantics.generate import scenario_toml
from semnav_env.semantics.model import Point, Route

FAMILIES: tuple[str, ...] = ("office", "obstacles", "ring", "junctions", "queue", "hall", "mixed")

ROBOT_RANGE: dict[str, tuple[int, int]] = {
    "office": (2, 8),
    "obstacles": (1, 6),
    "ring": (4, 8),
    "junctions": (3, 8),
    "queue": (4, 8),
    "hall": (4, 12),
    "mixed": (6, 12),
}

DOOR_DEPTH_M = 0.2  # a door is a thin area the size of the wall it passes through
_ROBOT_RADIUS_M = 0.3
_START_CLEARANCE_M = 0.15  # the env's default: r_soft 0.45 m minus the 0.3 m footprint
_SPEED_MPS = 0.5  # for max_cycles: a slow average speed ...
_STEP_S = 0.25  # ... at the env's control period ...
_CYCLE_MARGIN = 3.0  # ... and three times the time that takes
_MIN_CYCLES = 300


@dataclass(frozen=True, kw_only=True)
class Layout:
    """One generated map with its scenario.

    Attributes:
        family: One of :data:`FAMILIES`.
        seed: The seed it was generated from.
        name: ``<family>_s<seed>`` (plus ``_r<robots>`` when the robot count was given).
        plan: The floor plan for the map builder.
        routes: One route per robot, ``robot_0`` ...; area sequences of the plan.
        max_cycles: Episode length in control steps (generous: 3x the longest route at 0.5 m/s).
        description: What the layout is and which interactions its routes create.
    """

    family: str
    seed: int
    name: str
    plan: FloorPlan
    routes: tuple[Route, ...]
    max_cycles: int
    description: str


# -- geometry helpers ------------------------------------------------------------------------------


def _r(v: float) -> float:
    """Coordinates in millimetres: every shared vertex is computed once and reused exactly."""
    return round(float(v), 3) + 0.0  # + 0.0 turns -0.0 into 0.0 (stable text)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    """A dimension in centimetres, uniform in [lo, hi]."""
    return round(float(rng.uniform(lo, hi)), 2)


def _floor2(v: float) -> float:
    """A cap in centimetres, rounded down so that what is placed under it still fits."""
    return math.floor(round(v * 100, 6)) / 100


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[Point]:
    return [(_r(x0), _r(y0)), (_r(x1), _r(y0)), (_r(x1), _r(y1)), (_r(x0), _r(y1))]


def _pt(p: Iterable[float]) -> Point:
    x, y = p
    return (_r(x), _r(y))


def _dir(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


@dataclass
class _Draft:
    """A plan under construction: named area polygons and obstacles, plus family notes."""

    areas: dict[str, list[Point]] = field(default_factory=dict)
    obstacles: dict[str, list[Point]] = field(default_factory=dict)
    notes: dict[str, Any] = field(default_factory=dict)

    def area(self, name: str, pts: Sequence[Iterable[float]]) -> str:
        if name in self.areas:
            raise RuntimeError(f"layout bug: area {name!r} twice")
        self.areas[name] = [_pt(p) for p in pts]
        return name

    def obstacle(self, name: str, pts: Sequence[Iterable[float]]) -> str:
        self.obstacles[name] = [_pt(p) for p in pts]
        return name

    def merge(self, other: _Draft, prefix: str, dx: float, dy: float) -> None:
        """Add ``other`` shifted by (dx, dy) with every name prefixed."""
        for name, pts in other.areas.items():
            self.area(prefix + name, [(x + dx, y + dy) for x, y in pts])
        for name, pts in other.obstacles.items():
            self.obstacle(prefix + name, [(x + dx, y + dy) for x, y in pts])

    def bbox(self) -> tuple[float, float, float, float]:
        pts = [p for poly in self.areas.values() for p in poly]
        xs, ys = zip(*pts, strict=True)
        return min(xs), min(ys), max(xs), max(ys)


def _area_graph(draft: _Draft) -> nx.Graph:
    """The area adjacency of a draft: an edge where two areas share one straight segment.

    Also checks the tiling the builder relies on: no two areas overlap, and every shared boundary
    is a single straight segment (a layout bug otherwise, never a user error).
    """
    names = list(draft.areas)
    polys = [Polygon(draft.areas[n]) for n in names]
    graph = nx.Graph()
    graph.add_nodes_from(names)
    tree = STRtree(polys)
    for i, j in zip(*tree.query(polys, predicate="intersects"), strict=True):
        if i >= j:
            continue
        a, b = polys[i], polys[j]
        if a.intersection(b).area > 1e-9:
            raise RuntimeError(f"layout bug: areas {names[i]} and {names[j]} overlap")
        shared = a.boundary.intersection(b.boundary)
        if shared.length < 1e-6:
            continue  # touching at a corner only
        line = shapely.line_merge(shared) if shared.geom_type != "LineString" else shared
        if line.geom_type != "LineString" or shapely.simplify(line, 1e-6).coords.__len__() != 2:
            raise RuntimeError(
                f"layout bug: areas {names[i]} and {names[j]} share a boundary that is not one "
                f"straight segment: {shared.wkt}"
            )
        (x0, y0), (x1, y1) = line.coords[0], line.coords[-1]
        graph.add_edge(names[i], names[j], mid=((x0 + x1) / 2, (y0 + y1) / 2), width=line.length)
    for n, (x, y) in zip(names, (p.centroid.coords[0] for p in polys), strict=True):
        graph.nodes[n]["centre"] = (x, y)
    for a, b, data in graph.edges(data=True):
        ca, cb, m = graph.nodes[a]["centre"], graph.nodes[b]["centre"], data["mid"]
        # Integer centimetres so that equal paths (grid cells) tie exactly in all_shortest_paths.
        data["cost"] = round(100 * (math.dist(ca, m) + math.dist(m, cb)))
    return graph


def _path(
    graph: nx.Graph, a: str, b: str, rng: np.random.Generator | None = None, **kw: Any
) -> list[str]:
    """A shortest area path (by centre-to-interface length); ``rng`` picks among equal ones."""
    if rng is None:
        return cast("list[str]", nx.shortest_path(graph, a, b, weight="cost"))
    paths = sorted(nx.all_shortest_paths(graph, a, b, weight="cost"))
    return cast("list[str]", paths[int(rng.integers(len(paths)))])


def _route_length_m(graph: nx.Graph, route: Sequence[str]) -> float:
    pts = [graph.nodes[route[0]]["centre"]]
    pts += [graph.edges[a, b]["mid"] for a, b in itertools.pairwise(route)]
    pts.append(graph.nodes[route[-1]]["centre"])
    return sum(math.dist(p, q) for p, q in itertools.pairwise(pts))


def _start_capacity(draft: _Draft, area: str, *, loose: bool = False) -> int:
    """How many robots may start in ``area`` so that the env's start sampling cannot get stuck.

    The env draws starts one by one, uniformly in the first route area, at least r + clearance
    (0.45 m) from the area's edges and every boundary and d = 2 r + clearance (0.75 m) from the
    robots placed before; whatever it drew first may block the rest. Robots placed d apart form a
    d-covering once nothing fits, and a d-covering has at least as many points as a packing of
    points 2 d apart; so with fewer robots than such a packing (here 2 d + 0.2 m apart, found by
    greedy placement on random points) some spot at least 0.1 m inside the free region always
    remains, whatever came first. Everything outside the area is at least as far as its edges,
    so only obstacles overlapping it matter. A fixed internal seed keeps the count (and so the
    layout) deterministic.

    ``loose``: half of what greedy placement d apart fits instead (typical, not guaranteed; for
    packed queues when the guaranteed count leaves no room anywhere).
    """
    poly = Polygon(draft.areas[area])
    edge = r = _ROBOT_RADIUS_M + _START_CLEARANCE_M
    apart = 2 * _ROBOT_RADIUS_M + _START_CLEARANCE_M
    spacing = apart if loose else 2 * apart + 0.2
    obstacles = [Polygon(o) for o in draft.obstacles.values()]
    near = shapely.union_all([o for o in obstacles if o.distance(poly) < edge])
    rng = np.random.default_rng(12345)
    x0, y0, x1, y1 = poly.bounds
    pts = np.column_stack([rng.uniform(x0, x1, 2000), rng.uniform(y0, y1, 2000)])
    ok = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    ok &= shapely.distance(poly.exterior, shapely.points(pts)) >= edge
    if not near.is_empty:
        ok &= shapely.distance(near, shapely.points(pts)) >= r
    pts = pts[ok]
    # Greedy in draw order: take the first free point, drop the points too close to it.
    free = np.ones(len(pts), dtype=bool)
    placed = 0
    while free.any():
        p = pts[int(np.argmax(free))]
        placed += 1
        free &= np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1]) >= spacing
    return placed // 2 if loose else placed


class _Starts:
    """Start areas in use, each within its :func:`_start_capacity`.

    Guaranteed capacities first; once a family finds no room anywhere it calls :meth:`relax`
    and the loose (typical) capacities apply from then on.
    """

    def __init__(self, draft: _Draft) -> None:
        self._draft = draft
        self._cap: dict[tuple[str, bool], int] = {}
        self.used: dict[str, int] = {}
        self.loose = False

    def relax(self) -> bool:
        """Switch to loose capacities; False if they were in use already."""
        was, self.loose = self.loose, True
        return not was

    def room(self, area: str) -> int:
        key = (area, self.loose)
        if key not in self._cap:
            strict = _start_capacity(self._draft, area)
            self._cap[key] = (
                max(strict, _start_capacity(self._draft, area, loose=True))
                if self.loose
                else strict
            )
        return self._cap[key] - self.used.get(area, 0)

    def take(self, area: str) -> bool:
        if self.room(area) <= 0:
            return False
        self.used[area] = self.used.get(area, 0) + 1
        return True

    def least_used(self, areas: Sequence[str], rng: np.random.Generator) -> str | None:
        """A random one of the candidate areas with the fewest starts that still has room."""
        free = [a for a in areas if self.room(a) > 0]
        if not free:
            return None
        low = min(self.used.get(a, 0) for a in free)
        best = [a for a in free if self.used.get(a, 0) == low]
        return best[int(rng.integers(len(best)))]


# -- office ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Room:
    name: str
    side: str  # "N" or "S" of the corridor
    x0: float
    x1: float
    y0: float
    y1: float
    door: tuple[float, float]  # x range of its door to the corridor


def _office_geometry(rng: np.random.Generator) -> _Draft:
    """Corridor along +x (y 0..w), rooms north and south behind 0.2 m door areas.

    Neighbouring rooms on one side are 0.2 m apart (a wall), so they are not joined unless a
    door area fills part of that gap. The corridor is cut between the door positions so that
    every door joins one room and one corridor segment.
    """
    d = _Draft()
    w = _u(rng, 1.8, 2.2)
    counts = {"N": int(rng.integers(2, 5)), "S": int(rng.integers(2, 5))}
    rooms: list[_Room] = []
    for side in ("N", "S"):
        x = _u(rng, 0.5, 2.0)
        for k in range(counts[side]):
            rw, rd = _u(rng, 3.0, 5.0), _u(rng, 3.0, 5.0)
            x0, x1 = x, _r(x + rw)
            y0, y1 = (_r(w + DOOR_DEPTH_M), _r(w + DOOR_DEPTH_M + rd))
            if side == "S":
                y0, y1 = _r(-DOOR_DEPTH_M - rd), _r(-DOOR_DEPTH_M)
            dw = _u(rng, 0.9, 1.5)
            xd = _u(rng, x0 + 0.3, x1 - 0.3 - dw)
            rooms.append(_Room(f"R{side}{k}", side, x0, x1, y0, y1, (xd, _r(xd + dw))))
            x = _r(x1 + DOOR_DEPTH_M)
    length = _r(max(r.x1 for r in rooms) + _u(rng, 1.0, 2.5))

    # Corridor cuts: halfway between clusters of doors (doors whose x ranges, widened by 0.3 m,
    # overlap -- e.g. facing doors -- stay on one segment).
    spans = sorted((r.door[0] - 0.3, r.door[1] + 0.3) for r in rooms)
    clusters = [list(spans[0])]
    for lo, hi in spans[1:]:
        if lo <= clusters[-1][1]:
            clusters[-1][1] = max(clusters[-1][1], hi)
        else:
            clusters.append([lo, hi])
    cuts = [0.0] + [_r((a[1] + b[0]) / 2) for a, b in itertools.pairwise(clusters)]
    cuts.append(length)
    segments = [
        d.area(f"C{k}", _rect(a, 0.0, b, w)) for k, (a, b) in enumerate(itertools.pairwise(cuts))
    ]
    for room in rooms:
        d.area(room.name, _rect(room.x0, room.y0, room.x1, room.y1))
        xa, xb = room.door
        if room.side == "N":
            d.area(f"D{room.name}", _rect(xa, w, xb, room.y0))
        else:
            d.area(f"D{room.name}", _rect(xa, room.y1, xb, 0.0))
    # Doors between neighbouring rooms of one side, through the 0.2 m wall between them.
    room_doors: list[tuple[str, str]] = []
    for side in ("N", "S"):
        row = [r for r in rooms if r.side == side]
        for a, b in itertools.pairwise(row):
            if rng.random() >= 0.45:
                continue
            lo, hi = max(a.y0, b.y0), min(a.y1, b.y1)
            dw = _u(rng, 0.9, 1.5)
            ya = _u(rng, lo + 0.3, hi - 0.3 - dw)
            d.area(f"D{a.name}_{b.name}", _rect(a.x1, ya, b.x0, ya + dw))
            room_doors.append((a.name, b.name))
    d.notes.update(width=w, rooms=rooms, room_doors=room_doors, segments=segments, length=length)
    return d


def _office(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    d = _office_geometry(rng)
    g = _area_graph(d)
    rooms: list[_Room] = d.notes["rooms"]
    names = [r.name for r in rooms]
    starts = _Starts(d)
    routes: list[list[str]] = []
    kinds: list[str] = []

    def pair(a: str, b: str, kind: str) -> None:
        if len(routes) + 2 > robots or starts.room(a) < 1 or starts.room(b) < 1 or a == b:
            return
        starts.take(a)
        starts.take(b)
        routes.append(_path(g, a, b))
        routes.append(_path(g, b, a))
        kinds.append(kind)

    north = [r for r in rooms if r.side == "N"]
    south = [r for r in rooms if r.side == "S"]
    facing = min(
        ((n, s) for n in north for s in south),
        key=lambda ns: abs(sum(ns[0].door) - sum(ns[1].door)),
    )
    far = (rooms[int(rng.integers(len(rooms)))], rooms[int(rng.integers(len(rooms)))])
    options: list[tuple[str, str, str]] = [
        (facing[0].name, facing[1].name, "facing doors across the corridor swap rooms"),
        (far[0].name, far[1].name, "two robots swap rooms along the corridor"),
    ]
    if d.notes["room_doors"]:
        a, b = d.notes["room_doors"][int(rng.integers(len(d.notes["room_doors"])))]
        options.append((a, b, "two robots swap rooms through the door between them"))
    for k in rng.permutation(len(options)):
        pair(*options[int(k)])
    while len(routes) < robots:  # the rest: room to another room
        a = starts.least_used(names, rng)
        if a is None and starts.relax():
            a = starts.least_used(names, rng)
        if a is None:
            raise RuntimeError("layout bug: office rooms full")
        starts.take(a)
        b = names[int(rng.integers(len(names)))]
        while b == a:
            b = names[int(rng.integers(len(names)))]
        routes.append(_path(g, a, b))
    doors = [f"{r.name} {r.door[1] - r.door[0]:.2f}" for r in rooms]
    desc = (
        f"Office: corridor {d.notes['width']:.2f} x {d.notes['length']:.2f} m in "
        f"{len(d.notes['segments'])} segments; rooms (door width m) {', '.join(doors)}; "
        f"doors between rooms {d.notes['room_doors'] or 'none'}. Routes room to room; "
        f"{'; '.join(kinds) or 'no designed pair'}; the others to random rooms."
    )
    return d, routes, desc


# -- corridor with obstacles -----------------------------------------------------------------------


def _obstacle_corridor_geometry(rng: np.random.Generator, *, bay: bool | None = None) -> _Draft:
    """Corridor along +x in 4-6 segments; obstacles against either wall leave 0.9-1.2 m free.

    Obstacles sit in interior segments (the end segments stay free for starts); one may straddle
    the cut between two segments. ``bay``: a dead-end bay off one interior segment (None: drawn).
    """
    d = _Draft()
    w = _u(rng, 1.8, 2.4)
    n = int(rng.integers(4, 7))
    xs = [0.0]
    for _ in range(n):
        xs.append(_r(xs[-1] + _u(rng, 3.0, 5.0)))
    segs = [d.area(f"C{k}", _rect(xs[k], 0.0, xs[k + 1], w)) for k in range(n)]
    interior = list(range(1, n - 1))
    with_bay = bool(rng.random() < 0.5) if bay is None else bay
    bay_seg = int(rng.choice(interior)) if with_bay else None
    free_segs = [k for k in interior if k != bay_seg]
    n_obs = int(rng.integers(1, min(3, len(free_segs)) + 1))
    obs_segs = sorted(int(k) for k in rng.choice(free_segs, size=n_obs, replace=False))
    sides = [str(s) for s in rng.choice(["N", "S"], size=n_obs)]
    if n_obs >= 2 and len(set(sides)) == 1:
        sides[-1] = "N" if sides[-1] == "S" else "S"  # both sides: each is someone's right hand
    narrow: list[tuple[str, float, str]] = []
    for j, (k, side) in enumerate(zip(obs_segs, sides, strict=True)):
        free = _u(rng, 0.9, 1.2)
        depth = _r(w - free)
        seg_len = xs[k + 1] - xs[k]
        ol = min(_u(rng, 0.6, 2.0), _floor2(seg_len - 0.6))
        nxt = k + 1
        straddle = nxt in free_segs and nxt not in obs_segs and rng.random() < 0.3
        x0 = _r(xs[k + 1] - ol / 2) if straddle else _u(rng, xs[k] + 0.3, xs[k + 1] - 0.3 - ol)
        ya, yb = (0.0, depth) if side == "S" else (_r(w - depth), w)
        d.obstacle(f"OB{j}", _rect(x0, ya, x0 + ol, yb))
        narrow.append((segs[k], free, side))
    if bay_seg is not None:
        side = str(rng.choice(["N", "S"]))
        seg_len = xs[bay_seg + 1] - xs[bay_seg]
        bw = min(_u(rng, 1.6, 2.4), _floor2(seg_len - 0.6))
        bd = _u(rng, 1.5, 3.0)
        bx = _u(rng, xs[bay_seg] + 0.3, xs[bay_seg + 1] - 0.3 - bw)
        ya, yb = (w, w + bd) if side == "N" else (-bd, 0.0)
        d.area("BAY", _rect(bx, ya, bx + bw, yb))
        d.notes["bay"] = (segs[bay_seg], side, bw, bd)
    d.notes.update(width=w, segments=segs, narrow=narrow, xs=xs)
    return d


def _corridor_starts(starts: _Starts, order: Sequence[str], blocked: set[str]) -> int | None:
    """Index of the first area along ``order`` (skipping ``blocked``) with room for a start."""
    for i, a in enumerate(order[:-1]):
        if a not in blocked and starts.take(a):
            return i
    return None


def _obstacles(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    d = _obstacle_corridor_geometry(rng)
    segs: list[str] = d.notes["segments"]
    blocked = {s for s, _, _ in d.notes["narrow"]}
    starts = _Starts(d)
    routes: list[list[str]] = []
    roles: list[str] = []
    east_first = bool(rng.random() < 0.5)
    bay: Any = d.notes.get("bay")
    plan = ["east", "west"] if east_first else ["west", "east"]
    plan = (plan * robots)[:robots]
    if bay is not None:
        plan[plan.index("east") if "east" in plan else 0] = "bay"
        if robots >= 3 and rng.random() < 0.5:
            plan[-1] = "bay_out"
    for role in plan:
        if role == "bay_out" and starts.take("BAY"):
            k = segs.index(bay[0])
            routes.append(["BAY", *reversed(segs[: k + 1])])
            roles.append(role)
            continue
        order = list(reversed(segs)) if role == "west" else segs
        i = _corridor_starts(starts, order, blocked)  # starts clear of obstacles first ...
        if i is None:
            i = _corridor_starts(starts, order, set())  # ... else beside one
        if i is None and starts.relax():
            i = _corridor_starts(starts, order, set())
        if i is None:
            raise RuntimeError("layout bug: no start room in the corridor")
        route = order[i:]
        if role == "bay" and bay is not None and bay[0] in route:
            k = route.index(bay[0])
            route = [*route[: k + 1], "BAY", *route[k:]]
        routes.append(route)
        roles.append("bay" if "BAY" in route else ("west" if role == "west" else "east"))
    narrow = ", ".join(f"{s} {f:.2f} m free ({side} wall)" for s, f, side in d.notes["narrow"])
    bay_txt = (
        f"dead-end bay {bay[2]:.2f} x {bay[3]:.2f} m off {bay[0]} ({bay[1]})" if bay else "no bay"
    )
    desc = (
        f"Corridor with obstacles: {d.notes['width']:.2f} m wide, {len(segs)} segments, "
        f"{d.notes['xs'][-1]:.2f} m long; narrowed at {narrow}; {bay_txt}. Robots east/west "
        f"(head-on when both, following when several one way; 'bay' drives into the bay and back "
        f"out, revisiting its segment): {', '.join(roles)}."
    )
    return d, routes, desc


# -- ring ------------------------------------------------------------------------------------------


def _ring(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    """Ring corridor around a block: corners, sides (1-2 pieces), optional spokes and hubs."""
    d = _Draft()
    w = _u(rng, 1.6, 2.4)
    bx, by = _u(rng, 6.0, 12.0), _u(rng, 5.0, 10.0)
    lengths = {"S": bx, "E": by, "N": bx, "W": by}
    mode = str(rng.choice(["none", "outer", "inner"], p=[0.25, 0.35, 0.4]))
    hub_size = _u(rng, 2.5, 3.5)
    t_sides: dict[str, tuple[float, float]] = {}  # side -> (lo, hi) of its T-junction piece
    if mode == "inner":
        axis = "NS" if by - hub_size >= 2.5 else "EW"
        along = bx if axis == "NS" else by
        ws = min(_u(rng, 1.6, 2.4), _floor2(along - 3.2))
        lo = max(1.5 + ws / 2, 0.4 + hub_size / 2)
        hi = min(along - 1.5 - ws / 2, along - 0.4 - hub_size / 2)
        c = _u(rng, lo, hi)
        t_sides = dict.fromkeys(axis, (_r(c - ws / 2), _r(c + ws / 2)))
    elif mode == "outer":
        for s in rng.choice(["S", "E", "N", "W"], size=int(rng.integers(1, 3)), replace=False):
            along = lengths[str(s)]
            ws = min(_u(rng, 1.6, 2.4), _floor2(along - 3.2))
            lo = _u(rng, 1.5, along - 1.5 - ws)
            t_sides[str(s)] = (lo, _r(lo + ws))

    def piece(side: str, a: float, b: float) -> list[Point]:
        """The ring polygon of ``side`` between positions a..b along it (x or y)."""
        return {
            "S": _rect(a, -w, b, 0.0),
            "E": _rect(bx, a, bx + w, b),
            "N": _rect(a, by, b, by + w),
            "W": _rect(-w, a, 0.0, b),
        }[side]

    corners = {
        "S": ("K_sw", _rect(-w, -w, 0.0, 0.0)),
        "E": ("K_se", _rect(bx, -w, bx + w, 0.0)),
        "N": ("K_ne", _rect(bx, by, bx + w, by + w)),
        "W": ("K_nw", _rect(-w, by, 0.0, by + w)),
    }
    cycle: list[str] = []
    parts: list[str] = []  # side pieces without a junction: the start and goal areas
    for side in ("S", "E", "N", "W"):  # counter-clockwise
        cycle.append(d.area(*corners[side]))
        length = lengths[side]
        if side in t_sides:
            lo, hi = t_sides[side]
            cuts = [(0.0, lo, f"{side}0"), (lo, hi, f"T_{side}"), (hi, length, f"{side}1")]
        elif rng.random() < 0.5 and length >= 7.0:
            m = _u(rng, 0.4 * length, 0.6 * length)
            cuts = [(0.0, m, f"{side}0"), (m, length, f"{side}1")]
        else:
            cuts = [(0.0, length, f"{side}0")]
        if side in ("N", "W"):  # counter-clockwise runs towards smaller x / y here
            cuts = cuts[::-1]
        for a, b, name in cuts:
            cycle.append(d.area(name, piece(side, a, b)))
            if not name.startswith("T_"):
                parts.append(name)
    hubs: list[str] = []
    if mode == "inner":
        (sa, sb), half = next(iter(t_sides.values())), hub_size / 2
        if "N" in t_sides:
            c, m = (sa + sb) / 2, by / 2
            d.area("SP_S", _rect(sa, 0.0, sb, m - half))
            d.area("HUB", _rect(c - half, m - half, c + half, m + half))
            d.area("SP_N", _rect(sa, m + half, sb, by))
        else:
            c, m = (sa + sb) / 2, bx / 2
            d.area("SP_W", _rect(0.0, sa, m - half, sb))
            d.area("HUB", _rect(m - half, c - half, m + half, c + half))
            d.area("SP_E", _rect(m + half, sa, bx, sb))
        hubs.append("HUB")
    elif mode == "outer":
        for side, (sa, sb) in t_sides.items():
            ls, half, c = _u(rng, 2.0, 4.0), hub_size / 2, (sa + sb) / 2
            if side == "S":
                sp, hub = (
                    _rect(sa, -w - ls, sb, -w),
                    _rect(c - half, -w - ls - hub_size, c + half, -w - ls),
                )
            elif side == "N":
                sp = _rect(sa, by + w, sb, by + w + ls)
                hub = _rect(c - half, by + w + ls, c + half, by + w + ls + hub_size)
            elif side == "E":
                sp = _rect(bx + w, sa, bx + w + ls, sb)
                hub = _rect(bx + w + ls, c - half, bx + w + ls + hub_size, c + half)
            else:
                sp, hub = (
                    _rect(-w - ls, sa, -w, sb),
                    _rect(-w - ls - hub_size, c - half, -w - ls, c + half),
                )
            d.area(f"SP_{side}", sp)
            hubs.append(d.area(f"HUB_{side}", hub))
    g = _area_graph(d)
    starts = _Starts(d)
    n = len(cycle)
    routes: list[list[str]] = []
    kinds: list[str] = []

    def arc(a: str, b: str) -> list[str]:
        i, j = cycle.index(a), cycle.index(b)
        return [cycle[(i + k) % n] for k in range((j - i) % n + 1)]

    roles = ["pair"] + [
        str(rng.choice(["pair", "follow", "hub"] if hubs else ["pair", "follow"]))
        for _ in range(robots)
    ]
    last_arc: list[str] | None = None
    for role in roles:
        left = robots - len(routes)
        if left <= 0:
            break
        if role == "pair" and left >= 2:
            pick = None
            for _ in range(50):
                s = starts.least_used(parts, rng)
                if s is None:
                    break
                goals = [
                    p
                    for p in parts
                    if 3 <= (cycle.index(p) - cycle.index(s)) % n <= n - 3 and starts.room(p) > 0
                ]
                if goals:
                    pick = (s, goals[int(rng.integers(len(goals)))])
                    break
            if pick is not None:
                s, g_ = pick
                starts.take(s)
                starts.take(g_)
                last_arc = arc(s, g_)
                routes += [last_arc, last_arc[::-1]]
                kinds.append(f"head-on {s}<->{g_}")
                continue
        if role == "follow" and last_arc is not None:
            behind = [p for p in parts if p not in last_arc]
            s = starts.least_used(behind, rng) if behind else None
            if s is not None and starts.take(s):
                routes.append(arc(s, last_arc[-1]))
                kinds.append(f"follower {s}->{last_arc[-1]}")
                continue
        if role == "hub" and hubs:
            h = hubs[int(rng.integers(len(hubs)))]
            p = parts[int(rng.integers(len(parts)))]
            src, dst = (h, p) if rng.random() < 0.5 else (p, h)
            if mode == "inner" and rng.random() < 0.5:
                # Across the block: from one spoke's side to the other's; through the hub is
                # the shorter way (an alternative to going round).
                side_a, side_b = sorted(t_sides)
                src = str(rng.choice([q for q in parts if q[0] == side_a]))
                dst = str(rng.choice([q for q in parts if q[0] == side_b]))
            if src != dst and starts.take(src):
                routes.append(_path(g, src, dst))
                kinds.append(f"hub {src}->{dst}")
                continue
        s = starts.least_used(parts, rng)
        if s is None and starts.relax():
            s = starts.least_used(parts, rng)
        if s is None:
            raise RuntimeError("layout bug: ring full")
        starts.take(s)
        goal = parts[(parts.index(s) + 1 + int(rng.integers(len(parts) - 1))) % len(parts)]
        routes.append(_path(g, s, goal))
        kinds.append(f"{s}->{goal}")
    hub_txt = {
        "none": "no spokes",
        "outer": f"spokes to outer hubs {hubs}",
        "inner": "two spokes to an inner hub",
    }[mode]
    desc = (
        f"Ring: corridor {w:.2f} m around a {bx:.2f} x {by:.2f} m block, {n} ring areas, "
        f"{hub_txt}. Routes: {'; '.join(kinds)}."
    )
    return d, routes, desc


# -- junctions -------------------------------------------------------------------------------------


def _y_polygon(
    back: tuple[Point, Point] | None, centre: np.ndarray, dirs: Sequence[float], w: float
) -> tuple[list[Point], list[tuple[Point, Point]]]:
    """A convex junction where corridors of width ``w`` meet at the angles ``dirs``.

    Each arm's start edge (right point, left point as seen along the arm) sits at distance d
    from the centre, far enough that it is a whole edge of the convex hull of all start edges
    (d > w/2 cot(angle/2) for every pair of arms) plus a margin so that neighbouring arms are
    not joined at a corner. ``back`` is the given start edge of the arm towards the parent.
    """
    all_dirs = list(dirs)
    gaps = [
        abs(math.remainder(a - b, 2 * math.pi))
        for i, a in enumerate(all_dirs)
        for b in all_dirs[i + 1 :]
    ]
    d = max(w / 2 / math.tan(g / 2) for g in gaps) + 0.35
    edges = []
    for theta in dirs:
        u, nrm = _dir(theta), _dir(theta + math.pi / 2)
        edges.append((_pt(centre + d * u - w / 2 * nrm), _pt(centre + d * u + w / 2 * nrm)))
    if back is not None:
        edges[0] = back
    hull = MultiPoint([p for e in edges for p in e]).convex_hull
    ring = [(_r(x), _r(y)) for x, y in hull.exterior.coords[:-1]]
    if len(ring) != 2 * len(edges):
        raise ValueError("junction start edges are not all edges of the hull")
    return ring, edges


def _junctions_try(rng: np.random.Generator, d: _Draft) -> dict[str, Any]:
    w = _u(rng, 1.6, 2.4)
    rot = float(rng.uniform(0, 2 * math.pi)) if rng.random() < 0.5 else 0.0
    counter = iter(range(1000))
    leaves: list[str] = []  # dead-end arm tips: starts and goals
    stems: list[str] = []  # the arm areas before them: starts when the tips are full
    kinds: dict[str, str] = {}

    def corridor(
        edge: tuple[Point, Point], theta: float, length: float
    ) -> tuple[str, tuple[Point, Point]]:
        a, b = edge
        v = _dir(theta) * length
        fa, fb = _pt(np.array(a) + v), _pt(np.array(b) + v)
        name = d.area(f"A{next(counter)}", [a, fa, fb, b])
        return name, (fa, fb)

    def leaf(edge: tuple[Point, Point], theta: float) -> None:
        inner, far = corridor(edge, theta, _u(rng, 2.0, 3.0))
        tip, _ = corridor(far, theta, _u(rng, 2.5, 4.0))
        leaves.append(tip)
        stems.append(inner)

    def junction(
        name: str, kind: str, back: tuple[Point, Point], theta: float
    ) -> list[tuple[tuple[Point, Point], float]]:
        """A junction entered along ``theta`` through ``back``; its outgoing arms (edge, dir)."""
        kinds[name] = kind
        fa, fb = (np.array(p) for p in back)
        u = _dir(theta)
        if kind.startswith("T"):
            # A square: the arm's far edge and the same edge moved w along the arm.
            ga, gb = _pt(fa + w * u), _pt(fb + w * u)
            d.area(name, [back[0], ga, gb, back[1]])
            arms = {
                "straight": ((ga, gb), theta),
                "left": ((gb, back[1]), theta + math.pi / 2),
                "right": ((back[0], ga), theta - math.pi / 2),
            }
            keep = (
                ("left", "right")
                if kind == "T_stem"
                else ("straight", str(rng.choice(["left", "right"])))
            )
            return [arms[k] for k in keep]
        b1, b2 = math.radians(_u(rng, 25.0, 55.0)), math.radians(_u(rng, 25.0, 55.0))
        dirs = [theta + math.pi, theta + b1, theta - b2]
        centre = (fa + fb) / 2 + u * (w / 2 / math.tan((b1 + b2) / 2) + 0.35)
        for _ in range(5):  # move the centre out until the back edge is where the hull wants it
            ring, edges = _y_polygon(back, centre, dirs, w)
            dist = float(np.dot((fa + fb) / 2 - centre, -u))
            need = (
                max(w / 2 / math.tan(g / 2) for g in (math.pi - b1, math.pi - b2, b1 + b2)) + 0.35
            )
            if dist >= need - 1e-9:
                break
            centre = centre + u * (need - dist)
        d.area(name, ring)
        return [(edges[1], dirs[1]), (edges[2], dirs[2])]

    # J0: a Y at the origin with a main arm and two branches.
    b1, b2 = math.radians(_u(rng, 25.0, 55.0)), math.radians(_u(rng, 25.0, 55.0))
    dirs0 = [rot + math.pi, rot + b1, rot - b2]
    ring0, edges0 = _y_polygon(None, np.zeros(2), dirs0, w)
    d.area("J0", ring0)
    kinds["J0"] = "Y"
    arms0 = list(zip(edges0, dirs0, strict=True))
    # Branch 1 always leads to a T; branch 2 to a Y or T sometimes; the main arm to a T sometimes.
    plan = [("J1", str(rng.choice(["T_stem", "T_side"])))]
    plan.append(("J2", str(rng.choice(["Y", "T_side"]))) if rng.random() < 0.5 else ("", ""))
    plan.insert(0, ("J3", "T_side") if rng.random() < 0.3 else ("", ""))
    for (edge, theta), (jname, kind) in zip(arms0, plan, strict=True):
        if not jname:
            leaf(edge, theta)
            continue
        _, far = corridor(edge, theta, _u(rng, 2.5, 4.0))
        for e2, t2 in junction(jname, kind, far, theta):
            leaf(e2, t2)
    return {"width": w, "leaves": leaves, "stems": stems, "kinds": kinds, "rot": rot}


def _junction_plan_ok(d: _Draft) -> bool:
    """No overlaps, and areas that are not joined keep 0.45 m apart (room for two walls)."""
    try:
        g = _area_graph(d)
    except RuntimeError:
        return False
    names = list(d.areas)
    polys = {n: Polygon(d.areas[n]) for n in names}
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if g.has_edge(a, b) or set(g[a]) & set(g[b]):
                continue  # joined, or two arms of one junction (may touch at its corner)
            if polys[a].distance(polys[b]) < 0.45:
                return False
    return True


def _junctions(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    for _ in range(200):
        d = _Draft()
        try:
            notes = _junctions_try(rng, d)
        except ValueError:
            continue
        if _junction_plan_ok(d):
            break
    else:
        raise RuntimeError("layout bug: no junction tree without overlaps in 200 tries")
    d.notes.update(notes)
    g = _area_graph(d)
    leaves: list[str] = notes["leaves"]
    starts = _Starts(d)
    focus = "J0" if rng.random() < 0.5 else "J1"
    routes: list[list[str]] = []
    for _ in range(robots):
        s = starts.least_used(leaves, rng) or starts.least_used(notes["stems"], rng)
        if s is None and starts.relax():
            s = starts.least_used(leaves, rng) or starts.least_used(notes["stems"], rng)
        if s is None:
            raise RuntimeError("layout bug: junction arms full")
        starts.take(s)
        others = [x for x in leaves if x != s]
        through = [x for x in others if focus in _path(g, s, x)]
        pool = through or others
        routes.append(_path(g, s, pool[int(rng.integers(len(pool)))]))
    kinds = ", ".join(f"{k} {v}" for k, v in notes["kinds"].items())
    desc = (
        f"Junctions: corridors {notes['width']:.2f} m, junctions {kinds} (J0 a Y with "
        f"non-right angles, rotated {math.degrees(notes['rot']):.0f} deg); {len(leaves)} dead-end "
        f"arms. Robots start at arm ends and converge on {focus} where they can."
    )
    return d, routes, desc


# -- queue -----------------------------------------------------------------------------------------


def _queue(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    d = _Draft()
    w = _u(rng, 1.6, 2.4)
    total = _u(rng, 20.0, 30.0)
    n = int(rng.integers(5, 9))
    extra = rng.dirichlet(np.ones(n)) * (total - 2.5 * n)
    xs = [0.0]
    for k in range(n - 1):
        xs.append(_r(xs[-1] + 2.5 + extra[k]))
    xs.append(total)
    segs = [d.area(f"C{k}", _rect(xs[k], 0.0, xs[k + 1], w)) for k in range(n)]
    n_west = int(rng.integers(1, max(1, robots // 3) + 1))
    starts = _Starts(d)
    routes: list[list[str]] = []
    for role in ["east"] * (robots - n_west) + ["west"] * n_west:
        order = segs if role == "east" else segs[::-1]
        i = _corridor_starts(starts, order, set())
        if i is None and starts.relax():
            i = _corridor_starts(starts, order, set())
        if i is None:
            raise RuntimeError("layout bug: queue full")
        routes.append(order[i:])
    desc = (
        f"Queue: one corridor {w:.2f} x {total:.2f} m in {n} segments; {robots - n_west} robots "
        f"queued eastward (packed from C0 on), {n_west} coming westward from the far end."
    )
    return d, routes, desc


# -- hall ------------------------------------------------------------------------------------------


def _hall_geometry(
    rng: np.random.Generator, *, sides: Sequence[str] = ("W", "E", "S", "N"), min_cell: float = 2.5
) -> _Draft:
    """An open hall of cells with pillars; 2-6 entry corridors on the given sides."""
    d = _Draft()
    side = _u(rng, 10.0, 16.0)
    size = (side, float(np.clip(_u(rng, 0.85 * side, 1.15 * side), 10.0, 16.0)))
    lines = []
    for s in size:
        # Cells of 2.5-5 m: lines jittered by up to 8 % of the pitch keep cells >= min_cell.
        lo, hi = max(3, math.ceil(s / 5.0)), min(5, math.floor(s * 0.84 / min_cell))
        k = int(rng.integers(lo, max(lo, hi) + 1))
        step = s / k
        inner = [_r(step * i + rng.uniform(-0.08, 0.08) * step) for i in range(1, k)]
        lines.append([0.0, *inner, s])
    xs, ys = lines
    nx_, ny_ = len(xs) - 1, len(ys) - 1
    pillars = []
    for i in range(nx_):
        for j in range(ny_):
            d.area(f"H{i}_{j}", _rect(xs[i], ys[j], xs[i + 1], ys[j + 1]))
            if rng.random() < 0.45:
                p = _u(rng, 0.4, 0.8)
                px = _u(rng, xs[i] + 0.6, xs[i + 1] - 0.6 - p)
                py = _u(rng, ys[j] + 0.6, ys[j + 1] - 0.6 - p)
                d.obstacle(f"P{i}_{j}", _rect(px, py, px + p, py + p))
                pillars.append(p)
    # One entry on each side, then a few more on random free slots (sides and cells).
    counts = {s: nx_ if s in "SN" else ny_ for s in sides}
    picked = {(s, int(rng.integers(counts[s]))) for s in sides}
    slots = sorted({(s, k) for s in sides for k in range(counts[s])} - picked)
    extra = min(len(slots), int(rng.integers(0, len(sides) + 1)))
    picked |= {slots[int(k)] for k in rng.choice(len(slots), size=extra, replace=False)}
    entries: dict[str, tuple[str, str]] = {}  # corridor -> (side, cell)
    for e, (edge_side, k) in enumerate(sorted(picked)):
        lo_m, hi_m = (xs[k], xs[k + 1]) if edge_side in "SN" else (ys[k], ys[k + 1])
        cw = min(_u(rng, 1.6, 2.4), _floor2(hi_m - lo_m - 0.6))
        a = _u(rng, lo_m + 0.3, hi_m - 0.3 - cw)
        b, cl = _r(a + cw), _u(rng, 3.0, 5.0)
        poly = {
            "W": _rect(-cl, a, 0.0, b),
            "E": _rect(xs[-1], a, xs[-1] + cl, b),
            "S": _rect(a, -cl, b, 0.0),
            "N": _rect(a, ys[-1], b, ys[-1] + cl),
        }[edge_side]
        cell = {
            "W": f"H0_{k}",
            "E": f"H{nx_ - 1}_{k}",
            "S": f"H{k}_0",
            "N": f"H{k}_{ny_ - 1}",
        }[edge_side]
        entries[d.area(f"E{e}", poly)] = (edge_side, cell)
    d.notes.update(xs=xs, ys=ys, pillars=pillars, entries=entries, cells=(nx_, ny_))
    return d


_OPPOSITE = {"W": "E", "E": "W", "S": "N", "N": "S"}


def _hall(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    d = _hall_geometry(rng)
    g = _area_graph(d)
    entries: dict[str, tuple[str, str]] = d.notes["entries"]
    nx_, ny_ = d.notes["cells"]
    edge_cells = {
        "W": [f"H0_{j}" for j in range(ny_)],
        "E": [f"H{nx_ - 1}_{j}" for j in range(ny_)],
        "S": [f"H{i}_0" for i in range(nx_)],
        "N": [f"H{i}_{ny_ - 1}" for i in range(nx_)],
    }
    starts = _Starts(d)
    routes: list[list[str]] = []
    from_cells = 0
    for _ in range(robots):
        cells = sorted({c for side in edge_cells.values() for c in side})
        s = starts.least_used(sorted(entries), rng)
        if s is None:  # entries full: start in a cell at the hall's edge
            s = starts.least_used(cells, rng)
            if s is None and starts.relax():
                s = starts.least_used(sorted(entries), rng) or starts.least_used(cells, rng)
            if s is None:
                raise RuntimeError("layout bug: hall full")
        if s in entries:
            side = entries[s][0]
        else:
            side = next(sd for sd in sorted(edge_cells) if s in edge_cells[sd])
            from_cells += 1
        starts.take(s)
        across = [e for e, (sd, _) in entries.items() if sd == _OPPOSITE[side]]
        other = [e for e, (sd, _) in entries.items() if sd != side]
        pool = sorted(across if across and rng.random() < 0.7 else other)
        goal = pool[int(rng.integers(len(pool)))]
        routes.append(_path(g, s, goal, rng))
    xs, ys = d.notes["xs"], d.notes["ys"]
    desc = (
        f"Hall: {xs[-1]:.2f} x {ys[-1]:.2f} m in {nx_} x {ny_} cells (no walls between them), "
        f"{len(d.notes['pillars'])} pillars 0.4-0.8 m, {len(entries)} entry corridors "
        f"({''.join(sorted(s for s, _ in entries.values()))}). Robots cross the hall from entry "
        f"to entry (mostly the opposite side) on random shortest cell paths"
        f"{f'; {from_cells} start in edge cells' if from_cells else ''}."
    )
    return d, routes, desc


# -- mixed -----------------------------------------------------------------------------------------


def _mixed(rng: np.random.Generator, robots: int) -> tuple[_Draft, list[list[str]], str]:
    """An office wing west of a hall, a corridor with obstacles east of it."""
    office = _office_geometry(rng)
    hall = _hall_geometry(rng, sides=("S", "N"), min_cell=2.8)
    corr = _obstacle_corridor_geometry(rng)
    d = _Draft()
    d.merge(office, "OF_", 0.0, 0.0)
    ow, length = office.notes["width"], office.notes["length"]
    xs, ys = hall.notes["xs"], hall.notes["ys"]
    ny_ = len(ys) - 1
    # The office corridor's east end joins a west hall cell; the obstacle corridor an east one.
    j = int(rng.integers(ny_))
    off = _u(rng, 0.2, ys[j + 1] - ys[j] - ow - 0.2)
    hy = _r(-ys[j] - off)
    d.merge(hall, "HA_", length, hy)
    cw = corr.notes["width"]
    candidates = [k for k in range(ny_) if ys[k + 1] - ys[k] - cw >= 0.4]
    k = candidates[int(rng.integers(len(candidates)))]
    coff = _u(rng, 0.2, ys[k + 1] - ys[k] - cw - 0.2)
    d.merge(corr, "OB_", _r(length + xs[-1]), _r(hy + ys[k] + coff))
    g = _area_graph(d)
    modules = {
        "office": [f"OF_{r.name}" for r in office.notes["rooms"]],
        "hall": [f"HA_{e}" for e in hall.notes["entries"]],
        "corridor": [f"OB_{corr.notes['segments'][-1]}"]
        + (["OB_BAY"] if "bay" in corr.notes else []),
    }
    module_of = {a: m for m, areas in modules.items() for a in areas}
    everything = sorted(module_of)
    starts = _Starts(d)
    routes: list[list[str]] = []
    for _ in range(robots):
        s = starts.least_used(everything, rng)
        if s is None and starts.relax():
            s = starts.least_used(everything, rng)
        if s is None:
            raise RuntimeError("layout bug: mixed layout full")
        starts.take(s)
        away = [a for a in everything if module_of[a] != module_of[s]]
        same = [a for a in modules[module_of[s]] if a != s]
        pool = away if (rng.random() < 0.75 or not same) else same
        routes.append(_path(g, s, pool[int(rng.integers(len(pool)))], rng))
    desc = (
        f"Mixed: office wing ({len(modules['office'])} rooms, corridor {ow:.2f} m) west of a "
        f"{xs[-1]:.2f} x {ys[-1]:.2f} m hall ({len(hall.notes['pillars'])} pillars, entries "
        f"north/south), a {cw:.2f} m corridor with {len(corr.notes['narrow'])} obstacles east of "
        f"it{' with a dead-end bay' if 'bay' in corr.notes else ''}. Robots start in rooms, hall "
        f"entries and the corridor end; most go to another part of the building."
    )
    return d, routes, desc


# -- public API ------------------------------------------------------------------------------------

_FAMILY_FN: dict[str, Callable[[np.random.Generator, int], tuple[_Draft, list[list[str]], str]]] = {
    "office": _office,
    "obstacles": _obstacles,
    "ring": _ring,
    "junctions": _junctions,
    "queue": _queue,
    "hall": _hall,
    "mixed": _mixed,
}


def generate_layout(family: str, seed: int, *, robots: int | None = None) -> Layout:
    """Generate one layout of a family from a seed.

    Args:
        family: One of :data:`FAMILIES`.
        seed: Non-negative integer; the same seed gives the same layout.
        robots: Number of robots within the family's range (:data:`ROBOT_RANGE`); None draws it
            from the seed. The map does not depend on it.

    Raises:
        ValueError: unknown family, negative or non-integer seed, robots out of range.

    Example:
        >>> layout = generate_layout("office", 3)
        >>> layout.name, 2 <= len(layout.routes) <= 8
        ('office_s3', True)
    """
    if family not in FAMILIES:
        raise ValueError(f"unknown layout family {family!r}; known: {', '.join(FAMILIES)}")
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    lo, hi = ROBOT_RANGE[family]
    if robots is not None and (
        not isinstance(robots, (int, np.integer))
        or isinstance(robots, bool)
        or not lo <= robots <= hi
    ):
        raise ValueError(
            f"robots for family {family!r} must be an integer in {lo}..{hi}, got {robots!r}"
        )
    rng = np.random.default_rng(int(seed))
    drawn = int(rng.integers(lo, hi + 1))  # always drawn: the geometry stream is the same
    n = drawn if robots is None else int(robots)
    name = f"{family}_s{seed}" if robots is None else f"{family}_s{seed}_r{n}"
    draft, paths, description = _FAMILY_FN[family](rng, n)
    graph = _area_graph(draft)
    for p in paths:
        if len(p) < 2 or any(not graph.has_edge(a, b) for a, b in itertools.pairwise(p)):
            raise RuntimeError(f"layout bug: {name} route {p} is not a path of the plan")
    longest = max(_route_length_m(graph, p) for p in paths)
    cycles = _CYCLE_MARGIN * longest / _SPEED_MPS / _STEP_S
    max_cycles = max(_MIN_CYCLES, math.ceil(cycles / 50.0) * 50)
    plan = FloorPlan(
        name=name,
        areas=[AreaSpec(name=a, polygon=list(p)) for a, p in draft.areas.items()],
        obstacles=[ObstacleSpec(name=o, polygon=list(p)) for o, p in draft.obstacles.items()],
    )
    routes = tuple(Route(agent=f"robot_{k}", areas=tuple(p)) for k, p in enumerate(paths))
    return Layout(
        family=family,
        seed=int(seed),
        name=name,
        plan=plan,
        routes=routes,
        max_cycles=max_cycles,
        description=description,
    )


def write_layout(layout: Layout, folder: Path) -> Path:
    """Write ``<name>.ttl`` (the built map) and ``<name>.toml`` (its scenario) into ``folder``.

    Returns:
        The path of the scenario file; its ``map`` is the Turtle file's name (relative).

    Example:
        >>> import tempfile
        >>> from semnav_env.semantics import load_scenario
        >>> folder = Path(tempfile.mkdtemp())
        >>> path = write_layout(generate_layout("queue", 0), folder)
        >>> load_scenario(path).name
        'queue_s0'
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    ttl = folder / f"{layout.name}.ttl"
    ttl.write_text(build_turtle(layout.plan), encoding="utf-8")
    toml = folder / f"{layout.name}.toml"
    toml.write_text(
        scenario_toml(layout.name, layout.description, ttl.name, layout.routes, layout.max_cycles),
        encoding="utf-8",
    )
    return toml


def _seeds(text: str) -> list[int]:
    """``"3"``, ``"0..9"`` (inclusive) or ``"1,4,7"``."""
    if ".." in text:
        a, b = text.split("..", 1)
        return list(range(int(a), int(b) + 1))
    return [int(t) for t in text.split(",") if t.strip()]


def main(argv: Sequence[str] | None = None) -> None:
    """Command line: write layouts (Turtle + scenario TOML), optionally pictures.

    Example:
        >>> import tempfile
        >>> main(["hall", "--seed", "1", "-o", tempfile.mkdtemp(), "--quiet"])
    """
    parser = argparse.ArgumentParser(
        prog="python -m semnav_env.semantics.layouts",
        description="Write seeded layout maps (.ttl) and scenarios (.toml).",
    )
    parser.add_argument("family", choices=[*FAMILIES, "all"], help="layout family or 'all'")
    parser.add_argument("--seed", type=int, help="one seed (default 0; 'all': 0..9)")
    parser.add_argument("--seeds", type=_seeds, help="seeds: N, A..B (inclusive) or A,B,C")
    parser.add_argument("--robots", type=int, help="robot count (default: drawn from the seed)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="folder to write into")
    parser.add_argument(
        "--pictures",
        nargs="?",
        const=Path("out/layouts"),
        type=Path,
        help="also draw each map with its routes as PNG (default folder out/layouts)",
    )
    parser.add_argument("--quiet", action="store_true", help="print nothing")
    args = parser.parse_args(argv)
    if args.seed is not None and args.seeds is not None:
        parser.error("--seed and --seeds exclude each other")
    if args.seeds is not None:
        seeds = args.seeds
    elif args.seed is not None:
        seeds = [args.seed]
    else:
        seeds = list(range(10)) if args.family == "all" else [0]
    families = FAMILIES if args.family == "all" else (args.family,)
    for family in families:
        for seed in seeds:
            try:
                layout = generate_layout(family, seed, robots=args.robots)
            except ValueError as exc:
                parser.error(str(exc))
            path = write_layout(layout, args.output)
            if args.pictures is not None:
                from semnav_env.plot import save_map_png  # matplotlib: only for --pictures

                world = build_map(layout.plan).world
                png = save_map_png(
                    world,
                    args.pictures / f"{layout.name}.png",
                    routes=layout.routes,
                    title=layout.name,
                )
                if not args.quiet:
                    print(f"drew {png}")
            if not args.quiet:
                print(f"wrote {path} ({len(layout.routes)} robots)")


if __name__ == "__main__":
    main()
