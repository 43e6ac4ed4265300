"""Benchmark of the semantic-map queries (part of every MPC reconfiguration).

Prints, per map: load + validate time, one run-time edit (re-derive snapshot), Algorithm 1 cold
(uncached: SPARQL for every area and interface of the horizon) and warm (cached) per call, and
Algorithm 2 per call.

Usage::

    python benchmarks/bench_queries.py                    # example.ttl and warehouse.ttl if present
    python benchmarks/bench_queries.py maps/example.ttl   # one map
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from semnav_env.semantics import coordinating_sets, load_map, maps_dir
from semnav_env.semantics import queries as q
from semnav_env.semantics.semantic_map import SemanticMap


def _time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(median, max) wall time of ``fn`` in milliseconds."""
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples), max(samples)


def _routes(m: SemanticMap, n: int, length: int) -> dict[str, list[str]]:
    """``n`` deterministic walks of ``length`` areas through the map's adjacency."""
    w = m.world
    areas = sorted(a for a in w.areas if not w.areas[a].keep_out)
    routes = {}
    for k in range(n):
        route = [areas[(k * 7) % len(areas)]]
        while len(route) < length:
            nxt = [a for a in w.neighbours(route[-1]) if a not in route and not w.areas[a].keep_out]
            if not nxt:
                break
            route.append(nxt[(k + len(route)) % len(nxt)])
        routes[f"robot_{k}"] = route
    return routes


def bench(path: Path, repeat: int) -> None:
    t_load, t_load_max = _time(lambda: load_map(path), max(3, repeat // 20))
    m = load_map(path)
    w = m.world
    print(
        f"\n{path.name}: {len(w.areas)} areas, {len(w.interfaces)} interfaces, "
        f"{len(w.boundaries)} boundaries, {len(m.graph)} triples"
    )
    print(
        f"  load + validate (parse, terms, SHACL, geometry): {t_load:8.2f} ms median "
        f"({t_load_max:.2f} max)"
    )

    routes = _routes(m, 8, 6)
    calls = [(r, mode) for r in routes.values() for mode in range(len(r))]

    def cold() -> None:
        # No memo at all: every area/interface question is a SPARQL evaluation.
        lookup = q.GraphLookup(m.graph, m.iri, memo=False)
        for route, mode in calls:
            window, pos = q.route_window(route, mode, 2)
            q.relevant_elements_for_window(m.world, lookup, window, pos, 2)

    def warm() -> None:
        for route, mode in calls:
            m.relevant_elements("a", route, mode, 2)

    warm()  # fill the cache
    c, c_max = _time(cold, max(3, repeat // 10))
    h, h_max = _time(warm, repeat)
    n = len(calls)
    print(
        f"  Algorithm 1, N_h=2, cold (SPARQL, uncached): {c / n:8.3f} ms/call median "
        f"({c_max / n:.3f} max; {n} calls per sample)"
    )
    print(
        f"  Algorithm 1, N_h=2, warm (cached):           {h / n * 1e3:8.2f} µs/call median "
        f"({h_max / n * 1e3:.2f} max)"
    )

    modes = {a: 0 for a in routes}
    for size in (4, 8):
        sub = dict(list(routes.items())[:size])
        sub_modes = {a: modes[a] for a in sub}
        a2, a2_max = _time(lambda sub=sub, sm=sub_modes: coordinating_sets(sub, sm, 1), repeat)
        print(
            f"  Algorithm 2, {size} agents, N_hA=1:             {a2 * 1e3:8.2f} µs/call median "
            f"({a2_max * 1e3:.2f} max)"
        )

    area = min(w.areas)
    flip = [1.0]

    def edit() -> None:
        flip[0] = 1.5 - flip[0]
        m.set_area_label(area, speed_limit_mps=flip[0])

    e, e_max = _time(edit, max(10, repeat // 5))
    print(f"  run-time edit (set_area_label, re-derive):   {e:8.3f} ms median ({e_max:.3f} max)")

    def first_after_edit() -> None:
        m.set_area_label(area, clearance_m=0.5)
        route, mode = calls[0]
        m.relevant_elements("a", route, mode, 2)

    f, f_max = _time(first_after_edit, max(10, repeat // 5))
    print(f"  edit + first Algorithm 1 call after it:      {f:8.3f} ms median ({f_max:.3f} max)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("maps", nargs="*", type=Path, help="map files (default: built-in maps)")
    parser.add_argument("--repeat", type=int, default=200, help="samples per warm figure")
    args = parser.parse_args(argv)
    paths = args.maps or [
        p for p in (maps_dir() / "example.ttl", maps_dir() / "warehouse.ttl") if p.exists()
    ]
    for p in paths:
        bench(p, args.repeat)


if __name__ == "__main__":
    main()
