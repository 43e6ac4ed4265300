"""The paper's Algorithms 1 and 2.

Algorithm 1 (relevant elements of agent i over its semantic horizon) asks the graph, through the
SPARQL files in ``queries/`` (prepared once at import, bound with ``initBindings``, each wrapped by
one typed function below). Algorithm 2 (coordinating sets) needs only routes and modes, so it is a
pure function (see :func:`coordinating_sets`).

Readings (also in ``api_contract.md``):

* horizon areas of agent i at mode m with semantic horizon N_h: ``P_i[m .. m + N_h]`` inclusive,
  clipped at the route's end (the paper's loop ``for j = m_i to m_i + N_h``);
* ``V_{i,j}`` (inactive interfaces, constrained as virtual boundaries): the interfaces of ``P[j]``
  that join neither ``P[j-1]`` nor ``P[j+1]`` (there is no ``P[-1]``: the index never wraps), plus
  every interface of ``P[j]`` into a keep-out area. An interface that is active elsewhere in the
  same horizon (a route that revisits an area) is not also made inactive, unless it leads into a
  keep-out area; then it is both, and the agent stops in front of it;
* ``I_{i,j}`` (active interfaces): the interfaces joining ``P[j]`` and ``P[j+1]``, for each horizon
  position j with ``j + 1`` in the route (so the last horizon area's exit is active too);
* ``O``/``E``: objectives and events of the active interfaces, in route order;
* ``legs``: every crossing of the horizon in route order (from area, to area, interface), with
  repeats: a route into a dead-end bay and back out crosses the bay's interface once each way.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from typing import cast

from rdflib import Graph, Literal, URIRef
from rdflib.plugins.sparql import prepareQuery
from rdflib.plugins.sparql.sparql import Query
from rdflib.query import ResultRow

from semnav_env.semantics.model import HorizonLeg, RelevantElements, WorldModel
from semnav_env.semantics.vocab import SEMNAV_IRI


def _prepare(name: str) -> Query:
    folder = resources.files("semnav_env.semantics").joinpath("queries")
    text = folder.joinpath(name).read_text("utf-8")
    return prepareQuery(text, initNs={"sn": SEMNAV_IRI})


# Prepared once at import: parsing and algebra translation cost more than evaluating these.
AREA_BOUNDARIES = _prepare("area_boundaries.rq")
AREA_INTERFACES = _prepare("area_interfaces.rq")
INTERFACE_OUTCOMES = _prepare("interface_outcomes.rq")


def _rows(result: object) -> Iterable[ResultRow]:
    """A SELECT query's rows (rdflib types ``Graph.query`` for every query form)."""
    return cast("Iterable[ResultRow]", result)


def _name(iri: object) -> str:
    s = str(iri)
    return s.rsplit("#", 1)[1] if "#" in s else s.rsplit("/", 1)[-1]


@dataclass(frozen=True, slots=True)
class InterfaceLink:
    """One interface of an area, as seen from that area."""

    interface: str
    other_area: str
    other_keep_out: bool


def area_boundaries(graph: Graph, area: URIRef) -> tuple[str, ...]:
    """Names of the boundaries related to ``area`` (SPARQL ``area_boundaries.rq``), sorted.

    Example:
        >>> from semnav_env.semantics import load_map
        >>> m = load_map("example.ttl")
        >>> area_boundaries(m.graph, m.iri("S0"))
        ('W0', 'W1')
    """
    rows = _rows(graph.query(AREA_BOUNDARIES, initBindings={"area": area}))
    return tuple(sorted(_name(r[0]) for r in rows))


def area_interfaces(graph: Graph, area: URIRef) -> tuple[InterfaceLink, ...]:
    """Interfaces of ``area`` with the area on the other side (``area_interfaces.rq``), sorted.

    Example:
        >>> from semnav_env.semantics import load_map
        >>> m = load_map("example.ttl")
        >>> [(x.interface, x.other_area) for x in area_interfaces(m.graph, m.iri("S1"))]
        [('I1', 'S0'), ('I2', 'S2')]
    """
    rows = _rows(graph.query(AREA_INTERFACES, initBindings={"area": area}))
    links = {
        InterfaceLink(
            interface=_name(r[0]),
            other_area=_name(r[1]),
            other_keep_out=isinstance(r[2], Literal) and r[2].toPython() is True,
        )
        for r in rows
    }
    return tuple(sorted(links, key=lambda x: (x.interface, x.other_area)))


def interface_outcomes(graph: Graph, interface: URIRef) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(objectives, events)`` names of ``interface`` (``interface_outcomes.rq``), each sorted.

    Example:
        >>> from semnav_env.semantics import load_map
        >>> m = load_map("example.ttl")
        >>> interface_outcomes(m.graph, m.iri("I1"))
        (('O1',), ('E1',))
    """
    objectives, events = set(), set()
    rows = _rows(graph.query(INTERFACE_OUTCOMES, initBindings={"interface": interface}))
    for objective, event in rows:
        if objective is not None:
            objectives.add(_name(objective))
        if event is not None:
            events.add(_name(event))
    return tuple(sorted(objectives)), tuple(sorted(events))


class GraphLookup:
    """Algorithm 1's three questions to the graph, memoised per node.

    One instance is valid for one graph version: :class:`SemanticMap` drops it on every edit.
    Memoising per area (not only per route window) means a window seen for the first time mostly
    reuses answers about areas other windows already asked for.
    """

    def __init__(self, graph: Graph, iri: Callable[[str], URIRef], *, memo: bool = True) -> None:
        self._graph = graph
        self._iri = iri
        self._memo = memo
        self._boundaries: dict[str, tuple[str, ...]] = {}
        self._interfaces: dict[str, tuple[InterfaceLink, ...]] = {}
        self._outcomes: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}

    def boundaries(self, area: str) -> tuple[str, ...]:
        hit = self._boundaries.get(area)
        if hit is None:
            hit = area_boundaries(self._graph, self._iri(area))
            if self._memo:
                self._boundaries[area] = hit
        return hit

    def interfaces(self, area: str) -> tuple[InterfaceLink, ...]:
        hit = self._interfaces.get(area)
        if hit is None:
            hit = area_interfaces(self._graph, self._iri(area))
            if self._memo:
                self._interfaces[area] = hit
        return hit

    def outcomes(self, interface: str) -> tuple[tuple[str, ...], tuple[str, ...]]:
        hit = self._outcomes.get(interface)
        if hit is None:
            hit = interface_outcomes(self._graph, self._iri(interface))
            if self._memo:
                self._outcomes[interface] = hit
        return hit


def route_window(route: Sequence[str], mode: int, horizon: int) -> tuple[tuple[str, ...], int]:
    """The part of the route Algorithm 1 depends on, and the mode's position in it.

    That is ``P[m-1 .. m+N_h+1]`` (clipped): the horizon plus one area either side, because
    whether an interface of a horizon area is inactive depends on its neighbours in the route.
    Two agents at different modes (or on different routes) with the same window get the same
    elements, which is what makes it the cache key.

    Example:
        >>> route_window(["A", "B", "C", "D", "E"], 1, 1)
        (('A', 'B', 'C', 'D'), 1)
    """
    start = max(0, mode - 1)
    return tuple(route[start : mode + horizon + 2]), mode - start


def check_route_args(route: Sequence[str], mode: int, horizon: int) -> None:
    """Raise ValueError on an empty route, a mode outside it or a negative horizon."""
    if isinstance(route, str):
        raise ValueError(f"route must be a sequence of area names, not the string {route!r}")
    if len(route) == 0:
        raise ValueError("route is empty")
    if isinstance(mode, bool) or not isinstance(mode, int) or not 0 <= mode < len(route):
        raise ValueError(f"mode {mode!r} is not an index into the route (length {len(route)})")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be an int >= 0, got {horizon!r}")


def relevant_elements_for_window(
    world: WorldModel,
    lookup: GraphLookup,
    window: tuple[str, ...],
    pos: int,
    horizon: int,
    *,
    agent: str = "",
    mode: int = 0,
) -> RelevantElements:
    """Algorithm 1 on a route window (see :func:`route_window`); ``window[pos]`` is the mode.

    Raises:
        ValueError: an unknown area in the window, or consecutive areas without an interface.
    """
    for a in window:
        if a not in world.areas:
            raise ValueError(f"{world.source}: route names unknown area {a!r}")
    last = min(len(window) - 1, pos + horizon)
    horizon_areas = window[pos : last + 1]

    boundaries: dict[str, None] = {}  # dicts as ordered sets: route position first, then name
    inactive: dict[str, bool] = {}  # name -> leads into a keep-out area
    active: dict[str, None] = {}
    legs: list[tuple[int, str, str, str]] = []  # (horizon position, from, to, interface)
    for j in range(pos, last + 1):
        area = window[j]
        prev = window[j - 1] if j > 0 else None  # never window[-1]: the index must not wrap
        nxt = window[j + 1] if j + 1 < len(window) else None
        for b in lookup.boundaries(area):  # B_{i,j}
            boundaries.setdefault(b)
        links = lookup.interfaces(area)
        for link in links:  # V_{i,j}
            if link.other_keep_out:
                inactive[link.interface] = True
            elif link.other_area != prev and link.other_area != nxt:
                inactive.setdefault(link.interface, False)
        if nxt is not None:  # I_{i,j}
            joining = [x.interface for x in links if x.other_area == nxt]
            if not joining:
                raise ValueError(
                    f"{world.source}: consecutive route areas {area!r} and {nxt!r} share no "
                    "interface"
                )
            for i in joining:
                active.setdefault(i)
                legs.append((j - pos, area, nxt, i))
    inactive_names = [i for i, keep_out in inactive.items() if keep_out or i not in active]
    objectives: list[str] = []
    events: list[str] = []
    for i in active:  # O_{i,j}, E_{i,j}
        o, e = lookup.outcomes(i)
        objectives += o
        events += e
    w = world
    return RelevantElements(
        agent=agent,
        mode=mode,
        horizon_areas=horizon_areas,
        boundaries=tuple(w.boundaries[b] for b in boundaries),
        inactive_interfaces=tuple(w.interfaces[i] for i in inactive_names),
        active_interfaces=tuple(w.interfaces[i] for i in active),
        objectives=tuple(w.objectives[o] for o in dict.fromkeys(objectives)),
        events=tuple(w.events[e] for e in dict.fromkeys(events)),
        legs=tuple(
            HorizonLeg(
                position=k, from_area=a, to_area=b, interface=i, objectives=lookup.outcomes(i)[0]
            )
            for k, a, b, i in legs
        ),
    )


# ----------------------------------------------------------------------------------- Algorithm 2
def route_horizon(route: Sequence[str], mode: int, horizon: int) -> tuple[str, ...]:
    """``P[m .. m + N_hA]`` inclusive, clipped at the route's end (the current area plus the next
    ``N_hA``).

    Example:
        >>> route_horizon(["A", "B", "C"], 0, 1)
        ('A', 'B')
    """
    return tuple(route[mode : mode + horizon + 1])


def coordinating_sets(
    routes: Mapping[str, Sequence[str]], modes: Mapping[str, int], horizon: int = 1
) -> tuple[frozenset[str], ...]:
    """Algorithm 2: partition the agents into sets that must share one MPC.

    Why no SPARQL: the algorithm's inputs are the routes (area sequences), the modes and
    ``N_hA``; it compares sets of area *names* and never asks the graph about an element, so the
    graph adds nothing and the function is pure (and cheap enough to run every step).

    Reading: agent i's route horizon is ``P_i[m_i .. m_i + N_hA]`` inclusive, clipped at the
    route's end — the current area plus the next ``N_hA`` (the same bounds as Algorithm 1's loop),
    so ``N_hA = 0`` compares current areas only and ``N_hA = 1`` covers current + next. Two agents
    form a couple when their route horizons share an area. The paper's fixed-point loop merges
    couples that share an agent until nothing changes, i.e. it takes the connected components of
    the overlap graph (closure under transitive overlap: A~B and B~C gives {A, B, C} even if A and
    C do not overlap); union-find computes the same components in near-linear time. Agents
    without any overlap are singletons ("add agents without overlap").

    Args:
        routes: agent -> route (area names). The partition covers exactly these agents.
        modes: agent -> index into its route of the current area.
        horizon: N_hA >= 0.

    Returns:
        Disjoint frozensets covering every agent of ``routes``, sorted by their smallest agent
        name (independent of the mappings' order).

    Raises:
        ValueError: a missing mode, a mode outside the route, an empty route, horizon < 0.

    Example:
        >>> sets = coordinating_sets({"a": ["X", "Y"], "b": ["Y", "Z"], "c": ["Q"]},
        ...                          {"a": 0, "b": 0, "c": 0}, horizon=1)
        >>> [sorted(s) for s in sets]
        [['a', 'b'], ['c']]
    """
    agents = sorted(routes)
    parent = {a: a for a in agents}

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]  # path halving
            a = parent[a]
        return a

    # Index agents by area: two agents overlap iff they appear under one area, so the pairwise
    # comparison of the paper's double loop becomes one pass over the horizons.
    first_in_area: dict[str, str] = {}
    for agent in agents:
        if agent not in modes:
            raise ValueError(f"coordinating_sets: no mode for agent {agent!r}")
        check_route_args(routes[agent], modes[agent], horizon)
        for area in route_horizon(routes[agent], modes[agent], horizon):
            other = first_in_area.setdefault(area, agent)
            if other != agent:
                ra, rb = find(agent), find(other)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    groups: dict[str, set[str]] = {}
    for agent in agents:
        groups.setdefault(find(agent), set()).add(agent)
    return tuple(sorted((frozenset(g) for g in groups.values()), key=min))


__all__ = [
    "AREA_BOUNDARIES",
    "AREA_INTERFACES",
    "INTERFACE_OUTCOMES",
    "GraphLookup",
    "InterfaceLink",
    "area_boundaries",
    "area_interfaces",
    "coordinating_sets",
    "interface_outcomes",
    "relevant_elements_for_window",
    "route_horizon",
    "route_window",
]
