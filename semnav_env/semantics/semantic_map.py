"""The live semantic map: the rdflib graph (single source of truth) plus its typed snapshot.

Every run-time edit changes the graph, then re-derives the frozen :class:`WorldModel` from it
(version + 1), drops the query caches and notifies subscribers. Re-deriving the whole snapshot is
simple and, with parsed WKT memoised, takes about 2 ms on the 29-area warehouse map (see
``benchmarks/bench_queries.py``), so no incremental bookkeeping is needed.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from typing import NoReturn

from rdflib import RDF, BNode, Graph, Literal, URIRef
from rdflib.namespace import XSD
from rdflib.term import Node

from semnav_env.semantics.errors import MapError, Problem
from semnav_env.semantics.loader import (
    LEAF_CLASSES,
    areas_bbox,
    boundary_extent_problem,
    clearance_problem,
    derive_world,
    linestring_wkt,
    local_name,
    parse_wkt,
    polygon_wkt,
    speed_limit_problem,
)
from semnav_env.semantics.model import (
    Boundary,
    BoundaryKind,
    Point,
    RelevantElements,
    WorldModel,
)
from semnav_env.semantics.queries import (
    GraphLookup,
    check_route_args,
    relevant_elements_for_window,
    route_window,
)
from semnav_env.semantics.vocab import GEO, SEMNAV

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")  # safe as an IRI local part and in Turtle
_KIND_CLASS = {
    BoundaryKind.WALL: SEMNAV.Wall,
    BoundaryKind.OBSTACLE: SEMNAV.Obstacle,
    BoundaryKind.VIRTUAL: SEMNAV.VirtualBoundary,
}


class _Unset:
    """Marker for "leave this label as it is" (None means "remove the label")."""

    def __repr__(self) -> str:
        return "UNCHANGED"


UNCHANGED = _Unset()

Triple = tuple[Node, Node, Node]


class SemanticMap:
    """A loaded semantic map: the rdflib graph, the current snapshot, Algorithm 1, edits.

    Build it with :func:`~semnav_env.semantics.load_map`. Controllers read ``world`` and call
    ``relevant_elements``; only the env (or a user) edits.

    Example:
        >>> from semnav_env.semantics import load_map
        >>> m = load_map("example.ttl")
        >>> re = m.relevant_elements("robot_0", ["S0", "S1", "S2"], mode=0, horizon=1)
        >>> [b.name for b in re.boundaries], [i.name for i in re.active_interfaces]
        (['W0', 'W1', 'W2'], ['I1', 'I2'])
    """

    def __init__(self, graph: Graph, world: WorldModel) -> None:
        self._graph = graph
        self._world = world
        self._subscribers: list[Callable[[WorldModel], None]] = []
        self._iris: dict[str, URIRef] = {}
        self._index_names()
        self._lookup = GraphLookup(graph, self.iri)
        self._cache: dict[tuple[tuple[str, ...], int, int, int], RelevantElements] = {}
        # Areas never change at run time (only their labels), so neither does their extent.
        self._areas_bbox = areas_bbox(world)

    # ------------------------------------------------------------------------------ reading
    @property
    def source(self) -> str:
        """The map file (for error messages)."""
        return self._world.source

    @property
    def world(self) -> WorldModel:
        """The current frozen snapshot (a new object after each edit)."""
        return self._world

    @property
    def version(self) -> int:
        """``world.version``: 0 when loaded, +1 per edit."""
        return self._world.version

    @property
    def graph(self) -> Graph:
        """The live rdflib graph. Read it (e.g. your own SPARQL); edit only through the methods."""
        return self._graph

    def iri(self, name: str) -> URIRef:
        """The IRI of the node called ``name``.

        Raises:
            KeyError: no node has this name.
        """
        try:
            return self._iris[name]
        except KeyError:
            raise KeyError(f"{self.source}: no node named {name!r}") from None

    def to_turtle(self) -> str:
        """The current graph as Turtle (e.g. to save a map after run-time edits)."""
        return self._graph.serialize(format="turtle")

    def relevant_elements(
        self, agent: str, route: Sequence[str], mode: int, horizon: int = 2
    ) -> RelevantElements:
        """Algorithm 1: what agent ``agent`` must consider over its semantic horizon.

        Answers come from SPARQL (``queries/*.rq``) and are cached per (route window, position of
        the mode in it, horizon, graph version); every edit clears the cache. Reading of the
        horizon: areas ``route[mode .. mode + horizon]`` inclusive, clipped at the route's end.

        Args:
            agent: copied into the result (it does not change the answer).
            route: the agent's areas, in order.
            mode: index into ``route`` of the agent's current area.
            horizon: the semantic horizon N_h >= 0.

        Raises:
            ValueError: empty route, mode out of range, negative horizon, an unknown area or two
                consecutive areas without an interface near the mode.

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> r = m.relevant_elements("a", ["S_out", "S0", "S1", "S2", "S_end"], 1, 2)
            >>> r.horizon_areas, [i.name for i in r.active_interfaces]
            (('S0', 'S1', 'S2'), ['I1', 'I2', 'I3'])
        """
        check_route_args(route, mode, horizon)
        window, pos = route_window(route, mode, horizon)
        key = (window, pos, horizon, self._world.version)
        hit = self._cache.get(key)
        if hit is None:
            hit = relevant_elements_for_window(self._world, self._lookup, window, pos, horizon)
            self._cache[key] = hit
        # The cached value is shared by every agent/mode with this window; stamp the caller's.
        return replace(hit, agent=agent, mode=mode)

    def clear_caches(self) -> None:
        """Forget cached query answers (done automatically on every edit)."""
        self._cache.clear()
        self._lookup = GraphLookup(self._graph, self.iri)

    def subscribe(self, callback: Callable[[WorldModel], None]) -> None:
        """Call ``callback(new_world)`` after every edit (in subscription order)."""
        if not callable(callback):
            raise TypeError(f"subscribe needs a callable, got {callback!r}")
        self._subscribers.append(callback)

    def unsubscribe(self, callback: Callable[[WorldModel], None]) -> None:
        """Stop calling ``callback``; unknown callbacks are ignored."""
        if callback in self._subscribers:
            self._subscribers.remove(callback)

    # -------------------------------------------------------------------------------- edits
    def set_area_label(
        self,
        area: str,
        *,
        speed_limit_mps: float | _Unset | None = UNCHANGED,
        clearance_m: float | _Unset | None = UNCHANGED,
        keep_out: bool | _Unset = UNCHANGED,
    ) -> WorldModel:
        """Change an area's semantic labels; ``None`` removes a numeric label.

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> m.set_area_label("S1", speed_limit_mps=0.3).areas["S1"].speed_limit_mps
            0.3
        """
        node = self._area_iri(area)
        removals: list[Triple] = []
        additions: list[Triple] = []
        for pred, value, low, inclusive, label in (
            (SEMNAV.speedLimit, speed_limit_mps, 0.0, False, "speed_limit_mps"),
            (SEMNAV.clearance, clearance_m, 0.0, True, "clearance_m"),
        ):
            if isinstance(value, _Unset):
                continue
            removals += [(node, pred, o) for o in self._graph.objects(node, pred)]
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                self._fail(area, f"{label} must be a number or None, got {value!r}")
            v = float(value)
            if not math.isfinite(v) or v < low or (v == low and not inclusive):
                bound = ">=" if inclusive else ">"
                self._fail(area, f"{label} must be finite and {bound} {low}, got {value!r}")
            # The loader's bounds too: no edit can make a map that would not load.
            why = (
                speed_limit_problem(v)
                if pred == SEMNAV.speedLimit
                else clearance_problem(v, self._world.areas[area].polygon)
            )
            if why:
                self._fail(area, why)
            additions.append((node, pred, Literal(v, datatype=XSD.double)))
        if not isinstance(keep_out, _Unset):
            if not isinstance(keep_out, bool):
                self._fail(area, f"keep_out must be a bool, got {keep_out!r}")
            removals += [
                (node, SEMNAV.keepOut, o) for o in self._graph.objects(node, SEMNAV.keepOut)
            ]
            additions.append((node, SEMNAV.keepOut, Literal(keep_out)))
        return self._commit(removals, additions)

    def add_boundary(
        self,
        name: str,
        kind: BoundaryKind,
        vertices: Sequence[Point],
        *,
        areas: Sequence[str],
        closed: bool,
    ) -> WorldModel:
        """Add a wall, obstacle or virtual boundary related to ``areas``.

        Args:
            name: new node name (letters, digits, ``_ . -``; not used by any node).
            kind: the boundary kind; walls and obstacles must be closed polygons.
            vertices: polygon ring (not closed) or polyline, metres.
            areas: the areas whose constraints it joins (at least one).
            closed: True for a POLYGON, False for a LINESTRING.

        Example:
            >>> from semnav_env.semantics import load_map, BoundaryKind
            >>> m = load_map("example.ttl")
            >>> w = m.add_boundary("Box", BoundaryKind.OBSTACLE,
            ...                    [(-3.2, 0), (-2.8, 0), (-2.8, 0.4)], areas=["S0"], closed=True)
            >>> w.areas["S0"].boundaries, w.version
            (('Box', 'W0', 'W1'), 1)
        """
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            self._fail(str(name), "boundary name must match [A-Za-z_][A-Za-z0-9_.-]*")
        if name in self._iris:
            self._fail(name, "a node with this name already exists")
        if not isinstance(kind, BoundaryKind):
            self._fail(name, f"kind must be a BoundaryKind, got {kind!r}")
        if isinstance(areas, str) or not areas:
            self._fail(name, f"areas must be a non-empty sequence of area names, got {areas!r}")
        area_iris = [self._area_iri(a) for a in areas]
        wkt = self._boundary_wkt(name, kind, vertices, closed)
        node = URIRef(self._base() + name)
        geom = BNode()
        additions: list[Triple] = [
            (node, RDF.type, _KIND_CLASS[kind]),
            (node, GEO.hasGeometry, geom),
            (geom, GEO.asWKT, Literal(wkt, datatype=GEO.wktLiteral)),
        ]
        additions += [(a, SEMNAV.hasBoundary, node) for a in area_iris]
        return self._commit([], additions)

    def move_boundary(self, name: str, vertices: Sequence[Point]) -> WorldModel:
        """Replace a boundary's geometry (same kind, same open/closed form).

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> old = m.world.boundaries["W1"].vertices
            >>> new = [(x + 0.1, y) for x, y in old]
            >>> m.move_boundary("W1", new).boundaries["W1"].vertices[0] == new[0]
            True
        """
        b = self._boundary(name)
        wkt = self._boundary_wkt(name, b.kind, vertices, b.closed)
        node = self._iris[name]
        removals: list[Triple] = []
        additions: list[Triple] = []
        for geom in self._graph.objects(node, GEO.hasGeometry):
            removals += [(geom, GEO.asWKT, o) for o in self._graph.objects(geom, GEO.asWKT)]
            additions.append((geom, GEO.asWKT, Literal(wkt, datatype=GEO.wktLiteral)))
        return self._commit(removals, additions)

    def move_boundaries(self, moves: Mapping[str, Sequence[Point]]) -> WorldModel:
        """Move several boundaries in one edit: one new snapshot, one version, one notification.

        What moving obstacles need once per control step: each ``move_boundary`` call
        re-derives the whole snapshot, so ``k`` obstacles moved one by one would cost ``k``
        derivations and ``k`` reconfigurations of the controllers. All moves are validated
        before the graph is touched; an empty mapping changes nothing (no new version).

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> moves = {n: [(x + 0.1, y) for x, y in m.world.boundaries[n].vertices]
            ...          for n in ("W0", "W1")}
            >>> m.move_boundaries(moves).version
            1
        """
        if not isinstance(moves, Mapping):
            self._fail(str(moves), "move_boundaries needs a mapping name -> vertices")
        if not moves:
            return self._world
        removals: list[Triple] = []
        additions: list[Triple] = []
        moved: dict[str, Boundary] = {}
        for name, vertices in moves.items():
            b = self._boundary(name)
            wkt = self._boundary_wkt(name, b.kind, vertices, b.closed)
            node = self._iris[name]
            for geom in self._graph.objects(node, GEO.hasGeometry):
                removals += [(geom, GEO.asWKT, o) for o in self._graph.objects(geom, GEO.asWKT)]
                additions.append((geom, GEO.asWKT, Literal(wkt, datatype=GEO.wktLiteral)))
            moved[name] = replace(b, vertices=parse_wkt(wkt)[1])
        for t in removals:
            self._graph.remove(t)
        for t in additions:
            self._graph.add(t)
        # Geometry only: names, kinds and relations are unchanged, so the snapshot is the old
        # one with the moved boundaries replaced (what re-deriving would give: the vertices are
        # parsed from the same WKT) and the structural lookups stay valid. Re-deriving the whole
        # snapshot costs ~10 ms on the paper's warehouse and ~100 ms on a 7 x 7 grid; this
        # costs well under 1 ms, which is what makes one edit per control step affordable.
        world = replace(
            self._world,
            boundaries={**self._world.boundaries, **moved},
            version=self._world.version + 1,
        )
        return self._publish(world)

    def posed(self, moves: Mapping[str, Sequence[Point]], *, version: int) -> WorldModel:
        """The snapshot with boundaries ``moves`` at new vertices; the graph is not touched.

        What the env's world view gives for moving obstacles: the graph holds each one at its
        reference pose, the view a snapshot with it where it is now. The vertices are what
        :meth:`move_boundaries` would store (validated, through the same WKT), so the snapshot
        equals the one an edit would give, bit for bit, but ``version`` is the caller's.

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> moved = [(x + 0.1, y) for x, y in m.world.boundaries["W0"].vertices]
            >>> w = m.posed({"W0": moved}, version=7)
            >>> (w.version, m.version, w.boundaries["W0"] != m.world.boundaries["W0"])
            (7, 0, True)
        """
        moved: dict[str, Boundary] = {}
        for name, vertices in moves.items():
            b = self._boundary(name)
            wkt = self._boundary_wkt(name, b.kind, vertices, b.closed)
            moved[name] = replace(b, vertices=parse_wkt(wkt)[1])
        return replace(self._world, boundaries={**self._world.boundaries, **moved}, version=version)

    def remove_boundary(self, name: str) -> WorldModel:
        """Remove a boundary, its geometry and every area's link to it.

        Example:
            >>> from semnav_env.semantics import load_map
            >>> m = load_map("example.ttl")
            >>> m.remove_boundary("W1").areas["S0"].boundaries
            ('W0',)
        """
        self._boundary(name)
        node = self._iris[name]
        removals: list[Triple] = list(self._graph.triples((node, None, None)))
        removals += self._graph.triples((None, None, node))
        for geom in self._graph.objects(node, GEO.hasGeometry):
            # A geometry node used by this boundary only goes with it.
            if set(self._graph.subjects(GEO.hasGeometry, geom)) == {node}:
                removals += self._graph.triples((geom, None, None))
        return self._commit(removals, [])

    # ------------------------------------------------------------------------------ helpers
    def _index_names(self) -> None:
        self._iris = {}
        for cls in LEAF_CLASSES:
            for node in self._graph.subjects(RDF.type, cls):
                if isinstance(node, URIRef):
                    self._iris[local_name(node)] = node

    def _base(self) -> str:
        # New nodes go in the namespace of the map's areas (the ':' prefix of the file).
        first = self._iris[min(self._world.areas)]
        return str(first)[: len(str(first)) - len(local_name(first))]

    def _fail(self, node: str, message: str) -> NoReturn:
        raise MapError(self.source, [Problem(node, message)])

    def _area_iri(self, area: str) -> URIRef:
        if not isinstance(area, str) or area not in self._world.areas:
            known = ", ".join(sorted(self._world.areas)[:10])
            self._fail(
                str(area),
                f"unknown area (known: {known}{', ...' if len(self._world.areas) > 10 else ''})",
            )
        return self._iris[area]

    def _boundary(self, name: str) -> Boundary:
        b = self._world.boundaries.get(name) if isinstance(name, str) else None
        if b is None:
            self._fail(str(name), "unknown boundary")
        return b

    def _boundary_wkt(
        self, name: str, kind: BoundaryKind, vertices: Sequence[Point], closed: bool
    ) -> str:
        if not isinstance(closed, bool):
            self._fail(name, f"closed must be a bool, got {closed!r}")
        if kind.physical and not closed:
            self._fail(name, f"a {kind.value} must be a closed polygon (closed=True)")
        pts: list[Point] = []
        try:
            for v in vertices:
                x, y = v
                if isinstance(x, bool) or isinstance(y, bool):
                    raise TypeError
                pts.append((float(x), float(y)))
        except (TypeError, ValueError):
            self._fail(name, f"vertices must be a sequence of (x, y) numbers, got {vertices!r}")
        if not all(math.isfinite(c) for p in pts for c in p):
            self._fail(name, f"vertices must be finite (no NaN or inf), got {pts!r}")
        if closed and len(pts) > 1 and pts[0] == pts[-1]:
            pts.pop()
        if len(pts) < (3 if closed else 2):
            self._fail(
                name,
                f"{'a polygon' if closed else 'a polyline'} needs at least "
                f"{3 if closed else 2} vertices, got {len(pts)}",
            )
        wkt = polygon_wkt(pts) if closed else linestring_wkt(pts)
        try:
            parse_wkt(wkt)  # the same geometric checks as loading (validity, distinct points)
        except ValueError as exc:
            self._fail(name, str(exc))
        far = boundary_extent_problem(name, pts, self._areas_bbox)
        if far is not None:
            raise MapError(self.source, [far])
        return wkt

    def _commit(self, removals: list[Triple], additions: list[Triple]) -> WorldModel:
        for t in removals:
            self._graph.remove(t)
        for t in additions:
            self._graph.add(t)
        world, problems = derive_world(self._graph, self.source, self._world.version + 1)
        if world is None:  # cannot happen after the input checks; keep the graph consistent
            for t in additions:
                self._graph.remove(t)
            for t in removals:
                self._graph.add(t)
            raise MapError(self.source, problems)
        self._index_names()
        self._lookup = GraphLookup(self._graph, self.iri)
        return self._publish(world)

    def _publish(self, world: WorldModel) -> WorldModel:
        """Make ``world`` the current snapshot, drop cached answers, notify subscribers."""
        self._world = world
        self._cache.clear()
        for callback in list(self._subscribers):
            callback(world)
        return world


__all__ = ["UNCHANGED", "SemanticMap"]
