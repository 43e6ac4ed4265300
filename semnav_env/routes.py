"""A route's geometry and the rule for entering its next area, shared by the env and sandboxes.

A route is a sequence of areas; :func:`route_legs` gives its interfaces as
:class:`~semnav_env.api.RouteLeg` records, and :func:`advance` applies the env's rule: an
agent's mode increments when the segment between its centre's positions at the start and the
end of a control step crosses the active interface line and ends on the next area's side
(several crossings in one step all count).

Example:
    >>> from semnav_env.semantics import load_map
    >>> world = load_map("example.ttl").world
    >>> legs = route_legs(world, ("S0", "S1", "S2"))
    >>> [leg.area for leg in legs]
    ['S1', 'S2']
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from semnav_env.api import RouteLeg
from semnav_env.semantics.model import GoalPose, Point, WorldModel


def cross(o: np.ndarray | Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    """``cross(a - o, b - o)``: positive when ``b`` is left of the line ``o -> a``."""
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def point_in_polygon(p: Sequence[float] | np.ndarray, poly: Sequence[Point]) -> bool:
    """Even-odd test of a point against a polygon ring (not closed)."""
    x, y = p
    inside = False
    n = len(poly)
    for i in range(n):
        x0, y0 = poly[i]
        x1, y1 = poly[(i + 1) % n]
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


def route_legs(
    world: WorldModel, route: Sequence[str], goal: GoalPose | None = None
) -> tuple[RouteLeg, ...]:
    """The route's interfaces, ``legs[j]`` from ``route[j]`` into ``route[j + 1]``.

    Raises:
        ValueError: two consecutive route areas share no interface (naming them).
    """
    legs = []
    for j in range(len(route) - 1):
        iface = world.interface_between(route[j], route[j + 1])
        if iface is None:
            raise ValueError(
                f"{world.source}: route areas {route[j]!r} and {route[j + 1]!r} share no interface"
            )
        p0, p1 = iface.line
        mx, my = (p0[0] + p1[0]) / 2, (p0[1] + p1[1]) / 2
        nx, ny = -(p1[1] - p0[1]), p1[0] - p0[0]
        norm = math.hypot(nx, ny) or 1.0
        q = (mx + 0.05 * nx / norm, my + 0.05 * ny / norm)
        inside = point_in_polygon(q, world.areas[route[j + 1]].polygon)
        side = 1.0 if inside else -1.0
        legs.append(RouteLeg(iface.name, route[j + 1], p0, p1, side, 0.0))
    # Distance to go beyond each interface: midpoint to midpoint to the last one (and on
    # to the goal position, where there is one).
    last = legs[-1]
    togo = (
        0.0
        if goal is None
        else math.dist(
            ((last.p0[0] + last.p1[0]) / 2, (last.p0[1] + last.p1[1]) / 2), goal.position
        )
    )
    out = []
    for j in range(len(legs) - 1, -1, -1):
        leg = legs[j]
        out.append(RouteLeg(leg.interface, leg.area, leg.p0, leg.p1, leg.side, togo))
        if j > 0:
            prev = legs[j - 1]
            togo += math.dist(
                ((leg.p0[0] + leg.p1[0]) / 2, (leg.p0[1] + leg.p1[1]) / 2),
                ((prev.p0[0] + prev.p1[0]) / 2, (prev.p0[1] + prev.p1[1]) / 2),
            )
    return tuple(out[::-1])


def crosses(p: Sequence[float], q: Sequence[float], leg: RouteLeg) -> bool:
    """Does the motion p -> q cross the leg's interface line into the next area?"""
    a, b = leg.p0, leg.p1
    dq = cross(a, b, q)
    if dq * leg.side <= 0.0:  # q is not on the next area's side
        return False
    dp = cross(a, b, p)
    if dp * leg.side > 0.0:  # p was already on that side: no crossing in this step
        return False
    # p -> q crosses the infinite line; is the crossing point within the segment?
    t = dp / (dp - dq)
    x = p[0] + t * (q[0] - p[0])
    y = p[1] + t * (q[1] - p[1])
    ex, ey = b[0] - a[0], b[1] - a[1]
    u = ((x - a[0]) * ex + (y - a[1]) * ey) / (ex * ex + ey * ey)
    return -1e-9 <= u <= 1.0 + 1e-9


def advance(
    legs: Sequence[RouteLeg], mode: int, p: Sequence[float], q: Sequence[float]
) -> tuple[int, list[RouteLeg]]:
    """The mode after the motion ``p -> q`` from ``mode``, and the legs crossed, in order."""
    crossed = []
    while mode < len(legs):
        leg = legs[mode]
        if not crosses(p, q, leg):
            break
        mode += 1
        crossed.append(leg)
    return mode, crossed


__all__ = ["advance", "cross", "crosses", "point_in_polygon", "route_legs"]
