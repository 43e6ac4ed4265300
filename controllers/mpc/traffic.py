"""Right of way at junctions: a first-come-first-served grant per junction area.

Not in the paper; our fix for the symmetric deadlock of scenario 4 (four agents entering a
4-way intersection from four sides at once: the linearised agent-agent constraints of a joint
problem then form a cycle -- everybody waits for somebody -- and with ``v >= 0`` nobody can back
off once inside). The rule is the usual one of multi-robot traffic management (a junction is a
mutually exclusive resource, granted in arrival order), stated on the semantic map only:

* a *junction* is an area with at least ``MPCConfig.traffic.junction_min_interfaces`` (3) interfaces
  whose largest inscribed circle is narrower than ``junction_max_size_m`` (by default
  ``6 r_soft``: a confluence too small for robots to go round each other, not an open hall's
  cell), or a *narrow passage*: an area with two interfaces whose free width (its narrowest
  span across a way in, less what obstacles in it take: :func:`free_width`) is below
  ``passing_width_m`` (by default ``4 r_v``: two robots abreast, each its hard radius clear of
  the walls and of the other), such as a door area, or a corridor narrowed by a
  pallet or a parked robot to one lane -- not a room behind a narrow door, where robots pass
  each other. Robots from opposite sides cannot pass each other there, so it is granted like
  a junction, one side at a time;
* an agent asks for the *chain* of exclusive areas it is about to enter (consecutive on its
  route: a door, the corridor junction behind it, the door across), granted whole or not at
  all. Granted one at a time, two agents each holding one area of the other's chain wait for
  each other for good (a door and the corridor of an office floor);
* agent ``a`` *approaches* junction ``X`` when ``X`` is the next area of its route; its *entry*
  is the interface between its current area and ``X``, its distance is the distance to that
  interface's line;
* an approaching agent is *committed* when it cannot stop before the line any more (distance
  ``< v^2 / (2 |a_min|) + r_soft + margin``) or is inside ``X``;
* every junction keeps a queue of agents holding the grant. Each step, agents that left ``X``
  drop out; agents inside join; then the approaching agents, nearest first (ties by name), join
  if no holder of their coordinating set entered, or enters, from another side (agents from the
  same side follow each other and do not conflict). Committed agents get no exception (strict
  first come, first served): one that cannot stop before the line any more still gets the stop
  line and brakes -- letting it in whenever it was committed jammed scenario 4 (seed 7);
* an approaching agent without the grant gets its entry line as an extra virtual boundary (a
  stop line) in its MPC problem, until it holds the grant. Agents of one set waiting at the
  same entry queue up: each one's line lies behind where the one in front of it stops, so
  they wait one behind the other in their lane, never abreast across the corridor that the
  junction's holders leave by (that gridlocked a 32-robot fleet). The first one waiting for a
  narrow passage stops one robot diameter behind its entry (as far as its area and its
  braking allow), so the robot coming out has room to leave the passage's mouth: waiting
  right at a door, it blocked the door for the robot it waited for (office floors). So does
  the first one waiting for a junction from an area without keep-right lanes (an open hall's
  cell, a room; :meth:`JunctionArbiter.has_lanes`): nothing there keeps it on its side of the
  way, and standing in the mouth of an office corridor that opens into a hall, it blocked the
  robots leaving the corridor for good (mixed layouts);
* grants bind the whole fleet (``shared``), not only the agent's coordinating set: granted per
  set, two robots not yet in one set took the two halves of each other's chain (a door and
  the corridor behind it) and, once in one set, waited for each other for good. Only a
  strategy that shares nothing (``never``, the paper's configuration N) stays blind.

Because the grant order is a queue (a total order, never revised while an agent holds it)
there is no cycle of agents waiting for each other at a junction.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import shapely
from shapely.geometry import Polygon

from semnav_env.api import WorldView
from semnav_env.semantics.model import BoundaryKind, WorldModel


def _seg_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


class JunctionArbiter:
    """Grants junction areas to agents; :meth:`stop_lines` gives the virtual boundaries.

    Example:
        >>> from controllers.mpc.sandbox import intersection_case
        >>> view = intersection_case()
        >>> arb = JunctionArbiter(min_interfaces=3, a_brake=0.5, margin=0.3)
        >>> sets = (frozenset(view.agents),)
        >>> r_soft = {a: 0.45 for a in view.agents}
        >>> lines = arb.stop_lines(view.world, view, view.states(), sets, r_soft)
        >>> sorted(lines)  # the nearest agent (robot_0) goes, the others wait
        ['robot_1', 'robot_2', 'robot_3']
    """

    def __init__(
        self,
        min_interfaces: int,
        a_brake: float,
        margin: float,
        passing_width_m: float = 0.0,
        junction_max_size_m: float = float("inf"),
        chain_max: int = 4,
        shared: bool = True,
        look_ahead_m: float = 0.0,
    ) -> None:
        self.min_interfaces = min_interfaces
        self.a_brake = abs(a_brake)
        self.margin = margin
        self.passing_width_m = passing_width_m
        self.junction_max_size_m = junction_max_size_m
        self.chain_max = chain_max
        self.shared = shared  # grants bind robots of other sets too (else only one's own set)
        self.look_ahead_m = look_ahead_m  # see _approach
        self._exclusive: dict[str, str | None] = {}  # area -> kind, for the world version below
        self._version = -1
        self.queues: dict[str, list[str]] = {}
        self.entry: dict[tuple[str, str], str] = {}  # (agent, junction) -> entry interface

    def reset(self) -> None:
        self.queues.clear()
        self.entry.clear()

    def stop_lines(
        self,
        world: WorldModel,
        view: WorldView,
        states: Mapping[str, np.ndarray],
        sets: Iterable[frozenset[str]],
        r_soft: Mapping[str, float],
    ) -> dict[str, np.ndarray]:
        """``agent -> (2, 2)`` stop line for every approaching agent without the grant."""
        set_of = {a: s for s in sets for a in s}
        # Where is everybody with respect to the exclusive areas?
        inside: dict[str, list[str]] = {}
        chain: dict[str, list[str]] = {}  # agent -> the exclusive areas it is about to enter
        dist: dict[str, float] = {}  # agent -> distance to the entry of its chain
        before: dict[str, str] = {}  # agent -> the area in front of that entry
        for a in states:
            route, m = view.route(a), int(view.mode(a))
            cur = route[m]
            if self._is_junction(world, cur):
                inside.setdefault(cur, []).append(a)
                if m > 0 and (a, cur) not in self.entry:
                    itf = world.interface_between(route[m - 1], cur)
                    if itf is not None:
                        self.entry[(a, cur)] = itf.name
            ahead: list[str] = []
            k = self._approach(world, route, m, np.asarray(states[a], dtype=float), r_soft[a])
            while k < len(route) and len(ahead) < self.chain_max:
                x = route[k]
                if x == cur or x in ahead or not self._is_junction(world, x):
                    break
                itf = world.interface_between(route[k - 1], x)
                if itf is None:
                    break
                self.entry[(a, x)] = itf.name
                ahead.append(x)
                k += 1
            if ahead:
                chain[a] = ahead
                before[a] = route[k - len(ahead) - 1]
                entry_line = world.interfaces[self.entry[(a, ahead[0])]].line
                p0, p1 = (np.asarray(p, dtype=float) for p in entry_line)
                dist[a] = _seg_distance(np.asarray(states[a], dtype=float)[:2], p0, p1)
        for x in list(self.queues):
            here = set(inside.get(x, ())) | {a for a, c in chain.items() if x in c}
            q = [a for a in self.queues[x] if a in here]
            if q:
                self.queues[x] = q
            else:
                del self.queues[x]
        for x in sorted(inside):
            q = self.queues.setdefault(x, [])
            q.extend(a for a in sorted(inside[x]) if a not in q)
        lines: dict[str, np.ndarray] = {}
        # Strictly first come, first served, nearest first: a committed agent (it can no longer
        # stop before the line) does *not* jump the queue when an agent of its set holds an
        # area of its chain from another side -- it gets the stop line and brakes (the hard
        # radius then yields to the relaxed solution / fallback braking); letting it in jammed
        # scenario 4. A chain is granted whole or not at all.
        # Agents waiting at one entry queue up, r_soft + r_soft apart. With one line for all,
        # the joint problem pushes the front one aside to bring the next one nearer the line,
        # and two abreast block the corridor that the holders leave by.
        # (side, set) -> (line shift, agent) of the last one queued there
        last: dict[tuple[str, frozenset[str]], tuple[float, str]] = {}
        for d, a in sorted((dist[a], a) for a in chain):
            areas = chain[a]
            if all(a in self.queues.get(x, ()) for x in areas):
                continue
            mine = set_of.get(a, ())
            conflict = any(
                b != a
                and (self.shared or b in mine)
                and self.entry.get((b, x)) != self.entry[(a, x)]
                for x in areas
                for b in self.queues.get(x, ())
            )
            if not conflict:
                for x in areas:
                    q = self.queues.setdefault(x, [])
                    if a not in q:
                        q.append(a)
                continue
            side = self.entry[(a, areas[0])]
            line = np.asarray(world.interfaces[side].line, dtype=float)
            key = (side, set_of[a])
            shift = 0.0
            away = self._away(line, states[a])  # unit normal towards the agent's side
            room = d - self._braking_m(states[a]) - r_soft[a]  # where it can stop
            if key in last:  # stop behind the one in front (where it stops), not beside it
                s_ahead, b = last[key]
                shift = max(min(s_ahead + 2.0 * r_soft[b], room), 0.0)
            else:
                front = before[a]
                if self.kind(world, areas[0]) == "passage" or not self.has_lanes(world, front):
                    back = self._set_back_m(world, front, line, away, r_soft[a])
                    shift = max(min(back, room), 0.0)
            lines[a] = line + shift * away
            last[key] = (shift, a)
        return lines

    def _approach(
        self, world: WorldModel, route: Sequence[str], m: int, state: np.ndarray, r_soft: float
    ) -> int:
        """Route position of the first area an agent at route position ``m`` approaches: the
        next one, or an exclusive area further on whose entry lies within ``look_ahead_m +
        r_soft`` of it (through the areas between, at most ``chain_max``). A robot at full
        speed must hear of a stop line while it can still stop before it: counted from the next
        area only, it heard as it entered a spoke 1.26 m deep in front of a ring's junction,
        where stopping from 1 m/s r_soft + the commit margin short of the line takes 1.75 m,
        and ran the line (ring seed 4)."""
        k = m + 1
        if self.look_ahead_m <= 0.0:
            return k
        j = k
        while (
            j < len(route)
            and j - k < self.chain_max
            and route[j] != route[m]
            and not self._is_junction(world, route[j])
        ):
            j += 1
        if j == k or j >= len(route) or not self._is_junction(world, route[j]):
            return k
        itf = world.interface_between(route[j - 1], route[j])
        if itf is None:
            return k
        p0, p1 = (np.asarray(p, dtype=float) for p in itf.line)
        near = _seg_distance(state[:2], p0, p1) <= self.look_ahead_m + r_soft
        return j if near else k

    def _braking_m(self, state: np.ndarray) -> float:
        """Distance to stop from the state's speed at ``a_brake``."""
        v = max(float(state[3]), 0.0)
        return v * v / (2 * self.a_brake)

    @staticmethod
    def _away(line: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Unit normal of ``line`` on the side of ``state``."""
        t = line[1] - line[0]
        n: np.ndarray = np.array([-t[1], t[0]]) / max(float(np.linalg.norm(t)), 1e-12)
        side = float(np.dot(np.asarray(state[:2], dtype=float) - line[0], n))
        return n if side >= 0.0 else -n

    def _is_junction(self, world: WorldModel, area: str) -> bool:
        """Junction or narrow passage (see the module docstring)."""
        return self.kind(world, area) is not None

    def kind(self, world: WorldModel, area: str) -> str | None:
        """``"junction"``, ``"passage"`` or None; cached per graph version."""
        if world.version != self._version:
            self._exclusive.clear()
            self._version = world.version
        if area not in self._exclusive:
            a = world.areas[area]
            kind = None
            if len(a.interfaces) >= self.min_interfaces:
                # A confluence too small for robots to go round each other: an open hall's
                # cells, where they can, are no junctions.
                if (
                    self.junction_max_size_m == float("inf")
                    or inscribed_diameter(a.polygon) < self.junction_max_size_m
                ):
                    kind = "junction"
            elif len(a.interfaces) == 2 and free_width(world, area) < self.passing_width_m:
                kind = "passage"
            self._exclusive[area] = kind
        return self._exclusive[area]

    def has_lanes(self, world: WorldModel, area: str) -> bool:
        """Does ``area`` have keep-right lanes (``SemanticMPC._lane``)? A corridor: two
        interfaces and no narrow passage, or a dead end whose one interface spans its whole
        width (a corridor's last segment, a bay); not a room behind a narrower door, not an open
        hall's cell."""
        a = world.areas[area]
        if len(a.interfaces) == 2:
            return self.kind(world, area) != "passage"
        if len(a.interfaces) != 1:
            return False
        line = np.asarray(world.interfaces[a.interfaces[0]].line, dtype=float)
        along = (line[1] - line[0]) / max(float(np.linalg.norm(line[1] - line[0])), 1e-12)
        span = np.asarray(a.polygon, dtype=float) @ along
        return float(abs((line[1] - line[0]) @ along)) >= float(span.max() - span.min()) - 1e-6

    def _set_back_m(
        self, world: WorldModel, area: str, line: np.ndarray, away: np.ndarray, r: float
    ) -> float:
        """How far behind an entry line a robot waits: one robot diameter, so that a robot
        coming out has room to leave the mouth, but no farther than its area allows (``away``:
        the line's unit normal on the robot's side). At a passage's entry (waiting right at a
        door, it blocked the door for the one it waited for), and wherever the robot waits in an
        area without lanes (:meth:`has_lanes`): nothing there keeps it on its side of the way,
        and standing in a junction's mouth it blocked the robots leaving it (an office corridor
        opening into a hall, mixed layouts)."""
        polygon = np.asarray(world.areas[area].polygon, dtype=float)
        depth = float(np.max((polygon - line[0]) @ away))
        return float(np.clip(min(2.0 * r, depth - 2.0 * r - self.margin), 0.0, None))


def inscribed_diameter(polygon: Sequence[Sequence[float]]) -> float:
    """Diameter of the largest circle inside ``polygon`` (a ring of points), metres.

    Example:
        >>> round(inscribed_diameter([(0, 0), (2, 0), (2, 3), (0, 3)]), 2)
        2.0
    """
    poly = Polygon(polygon)
    return 2.0 * float(shapely.maximum_inscribed_circle(poly, 1e-3).length)


def free_width(world: WorldModel, area: str) -> float:
    """Free width of an area: the narrowest of its spans across the ways in, each along an
    interface's line (the span across the way that enters through it), less the widest share of
    that span an obstacle in the area takes (metres). Its interfaces' widths do not count: a room
    behind a narrow door is no narrow passage (robots pass each other inside it); the door area
    is. Measured along each way in, a corner is as wide as the corridors it joins (measured
    along the line between its interfaces' midpoints, a corner of a one-lane ring was its
    diagonal, 1.4 times that: no passage, and robots waiting in it blocked the one coming out).

    Example:
        >>> from controllers.mpc.sandbox import sandbox_map
        >>> round(free_width(sandbox_map().world, "H_0_0"), 3)  # a 2 m corridor
        2.0
    """
    a = world.areas[area]
    polygon = np.asarray(a.polygon, dtype=float)
    obstacles = [
        np.asarray(world.boundaries[name].vertices, dtype=float)
        for name in a.boundaries
        if world.boundaries[name].kind is BoundaryKind.OBSTACLE
    ]
    widths = []
    for name in a.interfaces:
        line = np.asarray(world.interfaces[name].line, dtype=float)
        v = (line[1] - line[0]) / max(float(np.linalg.norm(line[1] - line[0])), 1e-12)
        across = polygon @ v
        lo, hi = float(across.min()), float(across.max())
        taken = 0.0
        for vertices in obstacles:
            span = vertices @ v
            taken = max(taken, min(float(span.max()), hi) - max(float(span.min()), lo))
        widths.append(hi - lo - taken)
    return min(widths, default=float("inf"))
