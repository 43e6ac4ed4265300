"""The shortest way through free space: the path a recovery guess follows round an obstacle.

An agent that stands still is warm-started turning towards its objective (see
``SemanticMPC._turn_guess``). Where an obstacle stands between it and the objective, that guess
drives into the obstacle, every plan comes inside ``r_v`` of it, and the robot stays put for good
(measured: a robot that yielded into the lane behind an obstacle of a one-lane passage). The
terminal cost only rewards progress across the objective line, so no local step of the SQP
leaves that pocket; a guess along the shortest path round the obstacle does.

The free space is the union of the agent's horizon areas less its constrained pieces and the
robots of its set that stand (a junction's holder nose to nose with the robot waiting where it
leaves by: 128-robot fleets), grown by a clearance; the path is the shortest one in the
visibility graph of that region's vertices (shapely for the geometry, networkx for the search).
Computed only when a guess is needed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import combinations

import networkx as nx
import numpy as np
import shapely
from shapely.geometry.polygon import orient
from shapely.ops import nearest_points

_QUAD_SEGS = 2


def free_region(
    areas: Sequence[np.ndarray],
    pieces: Sequence[np.ndarray],
    clearance: float,
    discs: Sequence[tuple[np.ndarray, float]] = (),
) -> shapely.Geometry:
    """Where a disc of radius ``clearance`` fits: the areas' union less the grown pieces
    (segments and convex polygons, as in the MPC's constraints) and less the ``discs``
    (centre, radius: standing robots) grown likewise."""
    room = shapely.union_all([shapely.Polygon(a) for a in areas]).buffer(1e-9)
    # Round joins of 2 segments a quarter circle, grown so that their chords keep the clearance.
    grow = clearance / math.cos(math.pi / (4 * _QUAD_SEGS))
    grown = [
        (shapely.LineString(p) if len(p) == 2 else shapely.Polygon(p)).buffer(
            grow, quad_segs=_QUAD_SEGS
        )
        for p in pieces
    ]
    chord = math.cos(math.pi / (4 * _QUAD_SEGS))
    grown += [shapely.Point(c).buffer(r / chord + grow, quad_segs=_QUAD_SEGS) for c, r in discs]
    return room.difference(shapely.union_all(grown)) if grown else room


def detour(region: shapely.Geometry, start: np.ndarray, goal: np.ndarray) -> np.ndarray | None:
    """Shortest polyline ``(K, 2)`` from ``start`` to ``goal`` inside ``region``, ``K >= 2``.

    A point outside the region (a robot already closer than the clearance to a wall) is
    replaced by its nearest point in the region; the goal by the nearest point of the start's
    component. None where the region is empty."""
    parts = [g for g in getattr(region, "geoms", [region]) if not g.is_empty]
    if not parts:
        return None
    s = shapely.Point(start)
    part = min(parts, key=s.distance)
    if not part.covers(s):
        s = nearest_points(part, s)[0]
    g = shapely.Point(goal)
    if not part.covers(g):
        g = nearest_points(part, g)[0]
    ends = np.array([[s.x, s.y], [g.x, g.y]])
    # A hair of slack: the region's own edges lie on its boundary.
    inside = part.buffer(1e-6)
    shapely.prepare(inside)
    if inside.covers(shapely.LineString(ends)):
        return ends
    # Shortest paths bend only at reflex corners (the region on the left of every oriented
    # ring, so a right turn).
    corners = []
    oriented = orient(part, 1.0)
    for ring in (oriented.exterior, *oriented.interiors):
        v = np.asarray(ring.coords)[:-1]
        a, b = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
        corners.append(v[a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] < 0])
    nodes = np.vstack([ends, *corners])
    pairs = np.array(list(combinations(range(len(nodes)), 2)))
    segments = shapely.linestrings(np.stack([nodes[pairs[:, 0]], nodes[pairs[:, 1]]], axis=1))
    graph = nx.Graph()
    for (i, j), ok in zip(pairs, shapely.covers(inside, segments), strict=True):
        if ok:
            graph.add_edge(int(i), int(j), weight=float(np.linalg.norm(nodes[i] - nodes[j])))
    try:
        way = nx.shortest_path(graph, 0, 1, weight="weight")
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        return None
    return np.asarray(nodes[way], dtype=float)
