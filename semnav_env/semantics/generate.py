"""Grid warehouse maps written as semnav Turtle.

A warehouse here is a grid of intersections (square areas) joined by straight corridor areas,
each lined by thin walls on its open sides. The paper's environment (about 20 x 23 m, corridors
2 m wide, several 4-way intersections) is ``paper_warehouse()``; ``maps/warehouse.ttl`` is its
output (``python -m semnav_env.semantics.generate maps/warehouse.ttl``).

Names: intersection ``X_c_r`` at column ``c``, row ``r``; horizontal corridor ``H_c_r`` between
``X_c_r`` and ``X_{c+1}_r``; vertical corridor ``V_c_r`` between ``X_c_r`` and ``X_c_{r+1}``;
interface ``I_<A>_<B>`` with objective ``O_<A>_<B>`` and event ``E_<A>_<B>``; wall
``W_<area>_<side>`` with side one of ``n e s w``.
"""

from __future__ import annotations

import argparse
import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from rdflib import BNode, Graph, Literal, Namespace, URIRef
from rdflib.namespace import GEO, RDF

from semnav_env.semantics.model import Route, WorldModel
from semnav_env.semantics.vocab import SEMNAV

Edge = tuple[tuple[int, int], tuple[int, int]]


@dataclass(frozen=True, kw_only=True)
class GridWarehouse:
    """A grid of intersections and corridors.

    Example:
        >>> g = GridWarehouse(columns_x_m=(1.0, 10.0), rows_y_m=(1.0, 8.0)).to_graph()
        >>> len(set(g.subjects(predicate=None, object=SEMNAV.Area)))
        8
    """

    columns_x_m: Sequence[float]  # x of each intersection column's centre line
    rows_y_m: Sequence[float]  # y of each intersection row's centre line
    corridor_width_m: float = 2.0
    wall_thickness_m: float = 0.2
    removed_edges: frozenset[Edge] = frozenset()  # ((c, r), (c2, r2)) pairs without a corridor
    name: str = "warehouse"

    def __post_init__(self) -> None:
        half = self.corridor_width_m / 2.0
        for label, centres in (("columns_x_m", self.columns_x_m), ("rows_y_m", self.rows_y_m)):
            if len(centres) < 1:
                raise ValueError(f"GridWarehouse.{label} must not be empty")
            gaps = [b - a for a, b in itertools.pairwise(centres)]
            if any(g <= 2 * half for g in gaps):
                raise ValueError(
                    f"GridWarehouse.{label} must increase by more than the corridor width "
                    f"({self.corridor_width_m} m), got {list(centres)}"
                )
        if self.corridor_width_m <= 0 or self.wall_thickness_m <= 0:
            raise ValueError("GridWarehouse: corridor_width_m and wall_thickness_m must be > 0")

    def _edges(self) -> list[Edge]:
        nc, nr = len(self.columns_x_m), len(self.rows_y_m)
        edges: list[Edge] = []
        for r in range(nr):
            edges += [((c, r), (c + 1, r)) for c in range(nc - 1)]
        for c in range(nc):
            edges += [((c, r), (c, r + 1)) for r in range(nr - 1)]
        removed = {tuple(sorted(e)) for e in self.removed_edges}
        return [e for e in edges if e not in removed]

    def to_graph(self) -> Graph:
        """Build the semantic map as an rdflib graph."""
        ns = Namespace(f"https://w3id.org/semnav/maps/{self.name}#")
        g = Graph()
        g.bind("sn", SEMNAV)
        g.bind("geo", GEO)
        g.bind("", ns)
        h, t = self.corridor_width_m / 2.0, self.wall_thickness_m
        xs, ys = self.columns_x_m, self.rows_y_m

        def geometry(node: URIRef | BNode, wkt: str) -> None:
            geom = BNode()
            g.add((node, GEO.hasGeometry, geom))
            g.add((geom, GEO.asWKT, Literal(wkt, datatype=GEO.wktLiteral)))

        def area(name: str, box: tuple[float, float, float, float]) -> None:
            g.add((ns[name], RDF.type, SEMNAV.Area))
            geometry(ns[name], _polygon_wkt(box))

        def wall(area_name: str, side: str, box: tuple[float, float, float, float]) -> None:
            w = ns[f"W_{area_name}_{side}"]
            g.add((w, RDF.type, SEMNAV.Wall))
            geometry(w, _polygon_wkt(box))
            g.add((ns[area_name], SEMNAV.hasBoundary, w))

        def interface(
            a: str, b: str, line: tuple[tuple[float, float], tuple[float, float]]
        ) -> None:
            suffix = f"{a}_{b}"
            i, o, e = ns[f"I_{suffix}"], ns[f"O_{suffix}"], ns[f"E_{suffix}"]
            g.add((i, RDF.type, SEMNAV.Interface))
            geometry(i, _line_wkt(line))
            g.add((o, RDF.type, SEMNAV.Objective))
            g.add((e, RDF.type, SEMNAV.Event))
            g.add((i, SEMNAV.hasObjective, o))
            g.add((i, SEMNAV.hasEvent, e))
            g.add((ns[a], SEMNAV.hasInterface, i))
            g.add((ns[b], SEMNAV.hasInterface, i))

        edges = self._edges()
        open_sides: dict[tuple[int, int], set[str]] = {}
        for (c, r), (c2, r2) in edges:
            horizontal = r == r2
            open_sides.setdefault((c, r), set()).add("e" if horizontal else "n")
            open_sides.setdefault((c2, r2), set()).add("w" if horizontal else "s")

        for c, x in enumerate(xs):
            for r, y in enumerate(ys):
                name = f"X_{c}_{r}"
                area(name, (x - h, y - h, x + h, y + h))
                # Walls on closed sides, extended by the thickness to seal the outer corners.
                closed = {"n", "e", "s", "w"} - open_sides.get((c, r), set())
                sides = {
                    "n": (x - h - t, y + h, x + h + t, y + h + t),
                    "s": (x - h - t, y - h - t, x + h + t, y - h),
                    "e": (x + h, y - h - t, x + h + t, y + h + t),
                    "w": (x - h - t, y - h - t, x - h, y + h + t),
                }
                for side in sorted(closed):
                    wall(name, side, sides[side])

        for (c, r), (c2, r2) in edges:
            a, b = f"X_{c}_{r}", f"X_{c2}_{r2}"
            if r == r2:  # horizontal corridor from x_c + h to x_c2 - h
                name = f"H_{c}_{r}"
                x0, x1, y = xs[c] + h, xs[c2] - h, ys[r]
                area(name, (x0, y - h, x1, y + h))
                wall(name, "n", (x0, y + h, x1, y + h + t))
                wall(name, "s", (x0, y - h - t, x1, y - h))
                interface(a, name, ((x0, y - h), (x0, y + h)))
                interface(name, b, ((x1, y - h), (x1, y + h)))
            else:  # vertical corridor from y_r + h to y_r2 - h
                name = f"V_{c}_{r}"
                y0, y1, x = ys[r] + h, ys[r2] - h, xs[c]
                area(name, (x - h, y0, x + h, y1))
                wall(name, "e", (x + h, y0, x + h + t, y1))
                wall(name, "w", (x - h - t, y0, x - h, y1))
                interface(a, name, ((x - h, y0), (x + h, y0)))
                interface(name, b, ((x - h, y1), (x + h, y1)))
        return g

    def to_turtle(self) -> str:
        header = (
            f"# Generated by semnav_env.semantics.generate ({self.name}): "
            f"columns x = {list(self.columns_x_m)} m, rows y = {list(self.rows_y_m)} m, "
            f"corridor width {self.corridor_width_m} m.\n"
        )
        return header + self.to_graph().serialize(format="turtle")


def paper_warehouse() -> GridWarehouse:
    """The paper's environment: 20 x 23 m, corridors 2 m wide, 3 x 4 intersections.

    The two interior intersections ``X_1_1`` and ``X_1_2`` are 4-way; the others are T-junctions
    and corners.
    """
    return GridWarehouse(columns_x_m=(1.0, 10.0, 19.0), rows_y_m=(1.0, 8.0, 15.0, 22.0))


def random_scenario(
    world: WorldModel,
    *,
    agents: int,
    seed: int,
    min_length_m: float = 15.0,
    max_length_m: float = 60.0,
    max_tries: int = 10_000,
) -> tuple[Route, ...]:
    """Random routes: shortest paths over the area graph between distinct start and goal areas.

    Path length is measured along the area centroids. Starts are distinct corridor areas (areas
    with two interfaces, so start poses have room), and so are goals; no route enters a keep-out
    area. Seeded: the same arguments give the same routes.

    Example:
        >>> import semnav_env.semantics as sem
        >>> world = sem.load_map(sem.maps_dir() / "warehouse.ttl").world
        >>> [len(r.areas) > 1 for r in random_scenario(world, agents=2, seed=0)]
        [True, True]
    """
    import networkx as nx
    import numpy as np

    graph = nx.Graph()
    centre = {n: np.mean(np.asarray(a.polygon), axis=0) for n, a in world.areas.items()}
    for i in world.interfaces.values():
        a, b = i.areas
        if not (world.areas[a].keep_out or world.areas[b].keep_out):
            graph.add_edge(a, b, length=float(np.linalg.norm(centre[a] - centre[b])))
    corridors = sorted(n for n in graph if len(world.areas[n].interfaces) == 2)
    if len(corridors) < 2 * agents:
        raise ValueError(
            f"random_scenario: {world.source} has {len(corridors)} corridor areas, "
            f"too few for {agents} agents with distinct starts and goals"
        )
    lengths = dict(nx.all_pairs_dijkstra_path_length(graph, weight="length"))
    rng = np.random.default_rng(seed)
    routes: list[Route] = []
    used: set[str] = set()
    for _ in range(max_tries):
        if len(routes) == agents:
            break
        start, goal = (corridors[k] for k in rng.choice(len(corridors), size=2, replace=False))
        if (
            start in used
            or goal in used
            or not (min_length_m <= lengths[start].get(goal, np.inf) <= max_length_m)
        ):
            continue
        path = nx.dijkstra_path(graph, start, goal, weight="length")
        routes.append(Route(agent=f"robot_{len(routes)}", areas=tuple(path)))
        used.update((start, goal))
    if len(routes) < agents:
        raise ValueError(
            f"random_scenario: found {len(routes)} of {agents} routes of "
            f"{min_length_m}-{max_length_m} m in {world.source}"
        )
    return tuple(routes)


def scenario_toml(
    name: str, description: str, map_file: str, routes: Sequence[Route], max_cycles: int
) -> str:
    """A scenario file (the format of ``maps/README.md``) for the given routes."""
    import tomli_w

    return tomli_w.dumps(
        {
            "name": name,
            "description": description,
            "map": map_file,
            "max_cycles": max_cycles,
            "agents": [{"name": r.agent, "route": list(r.areas)} for r in routes],
        }
    )


def _polygon_wkt(box: tuple[float, float, float, float]) -> str:
    x0, y0, x1, y1 = box
    ring = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]  # counter-clockwise
    return "POLYGON ((" + ", ".join(f"{_num(x)} {_num(y)}" for x, y in ring) + "))"


def _line_wkt(line: Iterable[tuple[float, float]]) -> str:
    return "LINESTRING (" + ", ".join(f"{_num(x)} {_num(y)}" for x, y in line) + ")"


def _num(v: float) -> str:
    return f"{round(v, 6):g}"


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description="Write a grid warehouse map as Turtle (default: the paper's environment)."
    )
    parser.add_argument("output", type=Path, help="the .ttl file to write")
    parser.add_argument("--columns", type=int, help="intersection columns (aisles)")
    parser.add_argument("--rows", type=int, help="intersection rows (cross-aisles)")
    parser.add_argument("--spacing-x", type=float, default=9.0, help="column spacing [m]")
    parser.add_argument("--spacing-y", type=float, default=7.0, help="row spacing [m]")
    parser.add_argument("--corridor-width", type=float, default=2.0, help="corridor width [m]")
    args = parser.parse_args(argv)
    if args.columns is None and args.rows is None:
        warehouse = paper_warehouse()
    else:
        if not (args.columns and args.rows):
            parser.error("--columns and --rows go together")
        warehouse = GridWarehouse(
            columns_x_m=tuple(1.0 + args.spacing_x * c for c in range(args.columns)),
            rows_y_m=tuple(1.0 + args.spacing_y * r for r in range(args.rows)),
            corridor_width_m=args.corridor_width,
            name=args.output.stem,
        )
    args.output.write_text(warehouse.to_turtle(), encoding="utf-8")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
