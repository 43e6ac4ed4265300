"""Algorithm 1 (SPARQL) on the Fig. 2 example, Algorithm 2, and run-time edits."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semnav_env.semantics import (
    BoundaryKind,
    MapError,
    RelevantElements,
    SemanticMap,
    WorldModel,
    coordinating_sets,
    load_map,
    load_map_from_string,
)
from semnav_env.semantics import queries as q

FULL = ["S_out", "S0", "S1", "S2", "S_end"]


@pytest.fixture
def m() -> SemanticMap:
    return load_map("example.ttl")  # a fresh map per test: edits must not leak


def names(items) -> list[str]:
    return [x.name for x in items]


def summary(r: RelevantElements) -> dict[str, list[str]]:
    return {
        "horizon": list(r.horizon_areas),
        "B": names(r.boundaries),
        "V": names(r.inactive_interfaces),
        "I": names(r.active_interfaces),
        "O": names(r.objectives),
        "E": names(r.events),
    }


# ---------------------------------------------------------------- Algorithm 1, worked by hand
# Geometry of maps/example.ttl: S_out -I0- S0 -I1- S1 -I2- S2 -I3- S_end;
# S0: W0 W1, S1: W0 W2, S2: W2 W3; each I_k has O_k and E_k.
CASES = [
    # whole Fig. 2 route, agent in S0 (mode 1), N_h = 2: every interface of the horizon joins a
    # route neighbour, so nothing is inactive; the last horizon area's exit (I3) is active.
    (
        FULL,
        1,
        2,
        {
            "horizon": ["S0", "S1", "S2"],
            "B": ["W0", "W1", "W2", "W3"],
            "V": [],
            "I": ["I1", "I2", "I3"],
            "O": ["O1", "O2", "O3"],
            "E": ["E1", "E2", "E3"],
        },
    ),
    # the paper's task "reach I3 after crossing S0, S1, S2" without the outer areas: I0 (to S_out)
    # and I3 (to S_end) lead off the route, so they are virtual boundaries.
    (
        ["S0", "S1", "S2"],
        0,
        2,
        {
            "horizon": ["S0", "S1", "S2"],
            "B": ["W0", "W1", "W2", "W3"],
            "V": ["I0", "I3"],
            "I": ["I1", "I2"],
            "O": ["O1", "O2"],
            "E": ["E1", "E2"],
        },
    ),
    # N_h = 0: the current area only, but its exit is still active.
    (
        ["S0", "S1", "S2"],
        0,
        0,
        {"horizon": ["S0"], "B": ["W0", "W1"], "V": ["I0"], "I": ["I1"], "O": ["O1"], "E": ["E1"]},
    ),
    # reversed route: route order first (S2's walls, then S1's), then names.
    (
        FULL[::-1],
        1,
        1,
        {
            "horizon": ["S2", "S1"],
            "B": ["W2", "W3", "W0"],
            "V": [],
            "I": ["I2", "I1"],
            "O": ["O2", "O1"],
            "E": ["E2", "E1"],
        },
    ),
    # clipped at the route's end: the goal area has no active interface; I3 leads off route.
    (
        ["S0", "S1", "S2"],
        2,
        2,
        {"horizon": ["S2"], "B": ["W2", "W3"], "V": ["I3"], "I": [], "O": [], "E": []},
    ),
    # at mode 0 there is no P[-1]: index -1 must not wrap to the goal (S_end would hide I3...)
    (
        ["S2", "S_end", "S2"],
        0,
        0,
        {"horizon": ["S2"], "B": ["W2", "W3"], "V": ["I2"], "I": ["I3"], "O": ["O3"], "E": ["E3"]},
    ),
    # a route revisiting S0: I1 is active (both ways) and never also inactive.
    (
        ["S0", "S1", "S0"],
        0,
        2,
        {
            "horizon": ["S0", "S1", "S0"],
            "B": ["W0", "W1", "W2"],
            "V": ["I0", "I2"],
            "I": ["I1"],
            "O": ["O1"],
            "E": ["E1"],
        },
    ),
    # the interface back to the previous area is not a constraint (the agent just crossed it).
    (
        FULL,
        2,
        0,
        {"horizon": ["S1"], "B": ["W0", "W2"], "V": [], "I": ["I2"], "O": ["O2"], "E": ["E2"]},
    ),
]


@pytest.mark.parametrize(("route", "mode", "horizon", "expected"), CASES)
def test_algorithm1_by_hand(m: SemanticMap, route, mode, horizon, expected) -> None:
    r = m.relevant_elements("robot_0", route, mode, horizon)
    assert r.agent == "robot_0" and r.mode == mode
    assert summary(r) == expected
    assert r.constraints == r.boundaries + r.inactive_interfaces
    # typed results: the same objects as the snapshot
    assert all(b is m.world.boundaries[b.name] for b in r.boundaries)


@pytest.mark.parametrize(("route", "mode", "horizon", "expected"), CASES)
def test_algorithm1_uncached_equals_cached(m: SemanticMap, route, mode, horizon, expected) -> None:
    lookup = q.GraphLookup(m.graph, m.iri, memo=False)
    window, pos = q.route_window(route, mode, horizon)
    cold = q.relevant_elements_for_window(m.world, lookup, window, pos, horizon)
    assert summary(cold) == expected


def test_default_horizon_is_two(m: SemanticMap) -> None:
    assert m.relevant_elements("a", FULL, 1).horizon_areas == ("S0", "S1", "S2")


def test_keep_out_interfaces_become_inactive(m: SemanticMap) -> None:
    before = m.relevant_elements("a", ["S_out", "S0", "S1"], 1, 1)
    assert names(before.inactive_interfaces) == ["I2"]
    m.set_area_label("S_out", keep_out=True)
    after = m.relevant_elements("a", ["S_out", "S0", "S1"], 1, 1)
    # I0 leads back into the now keep-out S_out: a virtual boundary, in route order first.
    assert names(after.inactive_interfaces) == ["I0", "I2"]
    m.set_area_label("S2", keep_out=True)
    # a route area turned keep-out at run time: its entry is active and inactive (the agent
    # drives up to it and waits).
    r = m.relevant_elements("a", ["S0", "S1", "S2"], 0, 1)
    assert "I2" in names(r.inactive_interfaces) and "I2" in names(r.active_interfaces)


@pytest.mark.parametrize(
    ("route", "mode", "horizon", "match"),
    [
        ([], 0, 2, "route is empty"),
        (["S0", "S1"], 2, 2, "mode 2"),
        (["S0", "S1"], -1, 2, "mode -1"),
        (["S0", "S1"], 0, -1, "horizon"),
        (["S0", "S9"], 0, 2, "unknown area 'S9'"),
        (["S0", "S2"], 0, 2, "'S0' and 'S2' share no interface"),
        ("S0", 0, 2, "not the string"),
    ],
)
def test_algorithm1_bad_arguments(m: SemanticMap, route, mode, horizon, match) -> None:
    with pytest.raises(ValueError, match=match):
        m.relevant_elements("a", route, mode, horizon)


def test_cache_hits_and_invalidation(m: SemanticMap, monkeypatch: pytest.MonkeyPatch) -> None:
    calls = {"n": 0}
    real = q.area_boundaries

    def counting(graph, area):
        calls["n"] += 1
        return real(graph, area)

    monkeypatch.setattr(q, "area_boundaries", counting)
    m.clear_caches()
    first = m.relevant_elements("a", FULL, 1, 2)
    n = calls["n"]
    assert n == 3  # one SPARQL query per horizon area
    again = m.relevant_elements("b", FULL, 1, 2)
    assert calls["n"] == n and again.agent == "b" and summary(again) == summary(first)
    # a different window over the same areas reuses the per-area answers
    m.relevant_elements("a", ["S0", "S1", "S2"], 0, 2)
    assert calls["n"] == n
    m.set_area_label("S0", speed_limit_mps=0.2)  # any edit invalidates
    m.relevant_elements("a", FULL, 1, 2)
    assert calls["n"] == n + 3


# ------------------------------------------------------------------------------ Algorithm 2
def test_horizon_reading_nha_one_covers_current_and_next() -> None:
    routes = {"a": ["A", "B", "C"], "b": ["B", "D"]}
    modes = {"a": 0, "b": 0}
    assert q.route_horizon(routes["a"], 0, 1) == ("A", "B")
    # N_hA = 0: current areas only (A vs B): no overlap
    assert coordinating_sets(routes, modes, horizon=0) == (frozenset("a"), frozenset("b"))
    # N_hA = 1: a covers A and B, b is in B: they coordinate
    assert coordinating_sets(routes, modes, horizon=1) == (frozenset("ab"),)


def test_horizon_looks_exactly_nha_ahead() -> None:
    routes = {"a": ["X", "Y", "Z"], "b": ["Z", "W"]}
    modes = {"a": 0, "b": 0}
    assert len(coordinating_sets(routes, modes, horizon=1)) == 2
    assert coordinating_sets(routes, modes, horizon=2) == (frozenset("ab"),)
    # the horizon moves with the mode and is clipped at the route's end
    assert coordinating_sets(routes, {"a": 2, "b": 1}, horizon=5) == (
        frozenset("a"),
        frozenset("b"),
    )


def test_transitive_merging() -> None:
    routes = {"A": ["P", "Q"], "B": ["Q", "R"], "C": ["R", "S"], "D": ["T"]}
    modes = dict.fromkeys(routes, 0)
    # A~B (Q), B~C (R), A and C share nothing: still one set
    assert coordinating_sets(routes, modes, horizon=1) == (frozenset("ABC"), frozenset("D"))


def test_sets_sorted_by_smallest_name() -> None:
    routes = {"z": ["A"], "b": ["B"], "y": ["B"], "a": ["C"]}
    got = coordinating_sets(routes, dict.fromkeys(routes, 0))
    assert got == (frozenset("a"), frozenset("by"), frozenset("z"))


def test_algorithm2_bad_arguments() -> None:
    with pytest.raises(ValueError, match="no mode for agent 'b'"):
        coordinating_sets({"a": ["A"], "b": ["B"]}, {"a": 0})
    with pytest.raises(ValueError, match="mode 3"):
        coordinating_sets({"a": ["A"]}, {"a": 3})
    with pytest.raises(ValueError, match="horizon"):
        coordinating_sets({"a": ["A"]}, {"a": 0}, horizon=-1)
    assert coordinating_sets({}, {}) == ()


def reference_sets(routes, modes, horizon) -> set[frozenset[str]]:
    """The paper's Algorithm 2 written naively: couples, then merge until a fixed point."""
    agents = sorted(routes)
    h = {a: set(routes[a][modes[a] : modes[a] + horizon + 1]) for a in agents}
    sets = [{a} for a in agents]
    for i, a in enumerate(agents):
        for b in agents[i + 1 :]:
            if h[a] & h[b]:
                sets.append({a, b})
    changed = True
    while changed:
        changed = False
        for i in range(len(sets)):
            for j in range(i + 1, len(sets)):
                if sets[i] & sets[j]:
                    sets[i] |= sets.pop(j)
                    changed = True
                    break
            if changed:
                break
    return {frozenset(s) for s in sets}


@st.composite
def fleets(draw):
    n = draw(st.integers(0, 8))
    agents = draw(
        st.lists(st.text("abcdefgh", min_size=1, max_size=3), min_size=n, max_size=n, unique=True)
    )
    routes, modes = {}, {}
    for a in agents:
        route = draw(st.lists(st.sampled_from("PQRSTUVW"), min_size=1, max_size=6))
        routes[a] = route
        modes[a] = draw(st.integers(0, len(route) - 1))
    return routes, modes, draw(st.integers(0, 3)), draw(st.randoms(use_true_random=False))


@settings(max_examples=300, deadline=None)
@given(fleets())
def test_algorithm2_is_an_order_independent_partition(fleet) -> None:
    routes, modes, horizon, rnd = fleet
    sets = coordinating_sets(routes, modes, horizon)
    # a partition of the agents
    assert all(sets)
    assert sum(len(s) for s in sets) == len(routes)
    assert frozenset().union(*sets) == frozenset(routes)
    assert [min(s) for s in sets] == sorted(min(s) for s in sets)
    # independent of the order of the agents in the mappings
    keys = list(routes)
    rnd.shuffle(keys)
    shuffled = coordinating_sets(
        {k: routes[k] for k in keys}, {k: modes[k] for k in keys[::-1]}, horizon
    )
    assert shuffled == sets
    # and the same as the paper's fixed-point formulation
    assert set(sets) == reference_sets(routes, modes, horizon)


# --------------------------------------------------------------------------- run-time edits
def test_set_area_label_updates_snapshot_and_notifies(m: SemanticMap) -> None:
    seen: list[WorldModel] = []
    m.subscribe(seen.append)
    old = m.world
    new = m.set_area_label("S1", speed_limit_mps=0.3, clearance_m=0.6)
    assert new is m.world and new is not old and m.version == 1 and new.version == 1
    assert new.areas["S1"].speed_limit_mps == 0.3 and new.areas["S1"].clearance_m == 0.6
    assert old.areas["S1"].speed_limit_mps == 0.5  # snapshots are immutable
    assert seen == [new]
    m.set_area_label("S1", speed_limit_mps=None)  # None removes the label
    assert m.world.areas["S1"].speed_limit_mps is None and m.world.areas["S1"].clearance_m == 0.6
    assert len(seen) == 2 and seen[-1].version == 2
    m.unsubscribe(seen.append)
    m.set_area_label("S1", keep_out=True)
    assert len(seen) == 2 and m.world.areas["S1"].keep_out


def test_add_move_remove_boundary_change_query_results(m: SemanticMap) -> None:
    seen: list[int] = []
    m.subscribe(lambda w: seen.append(w.version))
    route = ["S0", "S1"]
    assert names(m.relevant_elements("a", route, 0, 0).boundaries) == ["W0", "W1"]
    box = [(-3.2, 0.0), (-2.8, 0.0), (-2.8, 0.4), (-3.2, 0.4)]
    m.add_boundary("Box", BoundaryKind.OBSTACLE, box, areas=["S0"], closed=True)
    r = m.relevant_elements("a", route, 0, 0)
    assert names(r.boundaries) == ["Box", "W0", "W1"]
    assert r.boundaries[0].vertices == tuple(box) and r.boundaries[0].kind is BoundaryKind.OBSTACLE
    moved = [(x + 0.1, y + 1.0) for x, y in box]
    m.move_boundary("Box", moved)
    assert m.relevant_elements("a", route, 0, 0).boundaries[0].vertices == tuple(moved)
    m.add_boundary(
        "Line", BoundaryKind.VIRTUAL, [(-3.5, 1.0), (-3.0, 1.0)], areas=["S0", "S1"], closed=False
    )
    assert not m.world.boundaries["Line"].closed
    assert m.world.areas["S1"].boundaries == ("Line", "W0", "W2")
    m.remove_boundary("Box")
    m.remove_boundary("W1")
    assert names(m.relevant_elements("a", route, 0, 0).boundaries) == ["Line", "W0"]
    assert "Box" not in m.world.boundaries and seen == [1, 2, 3, 4, 5]
    # the graph is the source of truth: its Turtle reloads to the same world
    again = load_map_from_string(m.to_turtle()).world
    assert again.boundaries == m.world.boundaries and again.areas == m.world.areas


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda m: m.set_area_label("S9", speed_limit_mps=1.0), "'S9': unknown area"),
        (lambda m: m.set_area_label("S0", speed_limit_mps=-1.0), "speed_limit_mps"),
        (lambda m: m.set_area_label("S0", speed_limit_mps=math.nan), "finite"),
        (lambda m: m.set_area_label("S0", clearance_m="wide"), "clearance_m"),
        (lambda m: m.set_area_label("S0", keep_out=1), "keep_out must be a bool"),
        (lambda m: m.move_boundary("W9", [(0, 0), (1, 0), (1, 1)]), "'W9': unknown boundary"),
        (lambda m: m.remove_boundary("S0"), "'S0': unknown boundary"),
        (lambda m: m.move_boundary("W1", [(0, 0), (1, math.nan), (1, 1)]), "finite"),
        (lambda m: m.move_boundary("W1", [(0, 0), (1, 1), (1, 0), (0, 1)]), "Self-intersection"),
        (lambda m: m.move_boundary("W1", [(0, 0), (1, 1)]), "at least 3 vertices"),
        (lambda m: m.move_boundary("W1", [(0, 0), "ab", (1, 1)]), r"\(x, y\) numbers"),
        (
            lambda m: m.add_boundary(
                "W1", BoundaryKind.WALL, [(0, 0), (1, 0), (1, 1)], areas=["S0"], closed=True
            ),
            "already exists",
        ),
        (
            lambda m: m.add_boundary(
                "N w", BoundaryKind.WALL, [(0, 0), (1, 0), (1, 1)], areas=["S0"], closed=True
            ),
            "name must match",
        ),
        (
            lambda m: m.add_boundary(
                "N", BoundaryKind.WALL, [(0, 0), (1, 0)], areas=["S0"], closed=False
            ),
            "closed polygon",
        ),
        (
            lambda m: m.add_boundary(
                "N", BoundaryKind.WALL, [(0, 0), (1, 0), (1, 1)], areas=[], closed=True
            ),
            "non-empty",
        ),
        (
            lambda m: m.add_boundary(
                "N", BoundaryKind.WALL, [(0, 0), (1, 0), (1, 1)], areas=["S7"], closed=True
            ),
            "'S7': unknown area",
        ),
        (
            lambda m: m.add_boundary(
                "N", "Wall", [(0, 0), (1, 0), (1, 1)], areas=["S0"], closed=True
            ),
            "BoundaryKind",
        ),
    ],
)
def test_bad_edits_raise_and_change_nothing(m: SemanticMap, call, match) -> None:
    seen: list[WorldModel] = []
    m.subscribe(seen.append)
    before = m.to_turtle()
    world = m.world
    with pytest.raises(MapError, match=match) as info:
        call(m)
    assert str(info.value).startswith(m.source)
    assert m.world is world and m.version == 0 and not seen
    assert m.to_turtle() == before


def test_warehouse_queries_if_present() -> None:
    from semnav_env.semantics import load_scenario, maps_dir

    if not (maps_dir() / "warehouse.ttl").exists() or not (maps_dir() / "scenario3.toml").exists():
        pytest.skip("warehouse map or scenario3 not written yet")
    s = load_scenario("scenario3")
    m = load_map(s.map_path)
    for route in s.routes:
        for mode in range(len(route.areas)):
            r = m.relevant_elements(route.agent, route.areas, mode, 2)
            assert r.horizon_areas[0] == route.areas[mode]
            # one active interface per horizon position that has a next area
            assert len(r.active_interfaces) == min(3, len(route.areas) - 1 - mode)
    routes = {r.agent: r.areas for r in s.routes}
    sets = coordinating_sets(routes, dict.fromkeys(routes, 0), horizon=1)
    assert frozenset().union(*sets) == frozenset(routes)
