"""Maps from polygons: the builder's derived interfaces and walls, its errors, GeoJSON and CLI."""

from __future__ import annotations

import json
import math
import pickle

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon

from semnav_bench.cli import main as cli_main
from semnav_env.semantics import BoundaryKind, load_map, load_map_from_string, maps_dir
from semnav_env.semantics.builder import (
    AreaSpec,
    FloorPlan,
    ObstacleSpec,
    PlanError,
    VirtualSpec,
    build_graph,
    build_map,
    build_turtle,
    plan_from_geojson,
    plan_to_geojson,
)

EXAMPLE = maps_dir() / "examples" / "two_rooms.geojson"


def box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def office() -> FloorPlan:
    """Two rooms joined by a door, a corridor reached through a second door, an L-shaped room
    (LA + LB) off the corridor's end, an obstacle across the corridor/L boundary, a keep-clear
    line in R2.

    ::

        +-------+ +-------+   +--+
        |  R1   D1   R2   |   |LB|        y 0..4 (LB: x 9..10, y -0.2..3)
        +--D2---+ +-------+---+  |
        |        C       [crate] LA |     y -2.2..-0.2 (LA: x 8..10)
        +---------------------------+
    """
    return FloorPlan(
        name="office",
        areas=[
            AreaSpec(name="R1", polygon=box(0, 0, 4, 4)),
            AreaSpec(name="D1", polygon=box(4, 1.5, 4.2, 2.5), speed_limit_mps=0.5),
            AreaSpec(name="R2", polygon=box(4.2, 0, 8, 4), clearance_m=0.4),
            AreaSpec(name="D2", polygon=box(1.5, -0.2, 2.5, 0)),
            AreaSpec(name="C", polygon=box(0, -2.2, 8, -0.2)),
            AreaSpec(name="LA", polygon=box(8, -2.2, 10, -0.2)),
            AreaSpec(name="LB", polygon=list(reversed(box(9, -0.2, 10, 3))), keep_out=True),
        ],
        obstacles=[ObstacleSpec(name="crate", polygon=box(7.5, -1.5, 8.5, -1.0))],
        virtual=[VirtualSpec(name="keep_clear", vertices=[(5, 3), (7, 3)])],
    )


@pytest.fixture(scope="module")
def office_map():
    return build_map(office())


def walls_of(world) -> dict[str, Polygon]:
    return {
        n: Polygon(b.vertices) for n, b in world.boundaries.items() if b.kind is BoundaryKind.WALL
    }


def shapely_union(geoms):
    return shapely.union_all(list(geoms))


def covered_by_wall(walls: dict[str, Polygon], x: float, y: float) -> bool:
    return any(w.covers(Point(x, y)) for w in walls.values())


# ------------------------------------------------------------------------------- a good plan
def test_office_builds_and_loads_from_its_turtle(office_map):
    text = build_turtle(office())
    world = load_map_from_string(text, "office.ttl").world  # SHACL + geometry, as load_map
    assert world.areas == office_map.world.areas
    assert set(world.boundaries) == set(office_map.world.boundaries)
    assert build_turtle(office()) == text  # deterministic


def test_interfaces_join_exactly_the_areas_that_share_an_edge(office_map):
    world = office_map.world
    assert sorted(world.interfaces) == [
        "I_C_D2",
        "I_C_LA",
        "I_D1_R1",
        "I_D1_R2",
        "I_D2_R1",
        "I_LA_LB",
    ]
    assert world.interfaces["I_D1_R1"].areas == ("D1", "R1")
    assert sorted(world.interfaces["I_D1_R1"].line) == [(4.0, 1.5), (4.0, 2.5)]
    assert sorted(world.interfaces["I_LA_LB"].line) == [(9.0, -0.2), (10.0, -0.2)]
    for name, iface in world.interfaces.items():
        suffix = name[2:]
        assert iface.objectives == (f"O_{suffix}",) and iface.events == (f"E_{suffix}",)
    assert world.areas["D1"].speed_limit_mps == 0.5
    assert world.areas["R2"].clearance_m == 0.4
    assert world.areas["LB"].keep_out and not world.areas["LA"].keep_out


def test_walls_never_cover_drivable_space(office_map):
    world = office_map.world
    walls = walls_of(world)
    assert walls
    for wname, wall in walls.items():
        assert wall.is_valid and not wall.interiors
        for aname, area in world.areas.items():
            assert wall.intersection(Polygon(area.polygon)).area < 1e-9, (wname, aname)


def test_every_unshared_edge_is_walled_and_no_interface_is(office_map):
    world = office_map.world
    walls = shapely_union(walls_of(world).values())
    drivable = shapely_union(Polygon(a.polygon) for a in world.areas.values())
    # A ring just outside the drivable space is wall everywhere except beyond its outer edges'
    # corners: sample points 0.1 m outside every area edge that no other area shares.
    for area in world.areas.values():
        ring = Polygon(area.polygon).exterior
        for k in range(int(ring.length / 0.05)):
            p = ring.interpolate(k * 0.05)
            for dx, dy in ((0.1, 0), (-0.1, 0), (0, 0.1), (0, -0.1)):
                q = Point(p.x + dx, p.y + dy)
                if not drivable.covers(q) and Polygon(area.polygon).distance(q) > 0.09:
                    assert walls.covers(q), (area.name, q)
    for iface in world.interfaces.values():
        line = LineString(iface.line)
        assert walls.intersection(line).length < 1e-9, iface.name


def test_l_shaped_room_has_no_wall_across_its_inner_corner(office_map):
    world = office_map.world
    walls = walls_of(world)
    # LA (x 8..10, y -2.2..-0.2) and LB (x 9..10, y -0.2..3) meet along y = -0.2, x 9..10
    assert not covered_by_wall(walls, 9.5, -0.2)
    assert not covered_by_wall(walls, 9.05, -0.15)
    # the notch of the L (outside both, at the inner corner x 8.8..9, y -0.2..0) is sealed
    assert covered_by_wall(walls, 8.9, -0.1)
    assert covered_by_wall(walls, 8.5, -0.1)  # LA's free top edge x 8..9
    assert covered_by_wall(walls, 8.9, 1.0)  # LB's left edge


def test_doors_have_jambs_and_an_open_gap(office_map):
    world = office_map.world
    walls = walls_of(world)
    for y in (0.5, 1.4, 2.6, 3.5):  # the wall between R1 and R2 beside door D1 (y 1.5..2.5)
        assert covered_by_wall(walls, 4.1, y), y
    assert not covered_by_wall(walls, 4.1, 2.0)
    assert covered_by_wall(walls, 1.0, -0.1) and covered_by_wall(walls, 3.0, -0.1)  # D2 jambs
    assert not covered_by_wall(walls, 2.0, -0.1)
    # the door area itself is bounded by its jambs
    door = Polygon(world.areas["D1"].polygon)
    jambs = [n for n in world.areas["D1"].boundaries if n in walls]
    assert len(jambs) >= 2
    assert all(walls[n].distance(door) < 1e-6 for n in jambs)


def test_boundaries_are_linked_from_every_area_they_touch(office_map):
    world = office_map.world
    for name, boundary in world.boundaries.items():
        geom = Polygon(boundary.vertices) if boundary.closed else LineString(boundary.vertices)
        touching = {
            a for a, area in world.areas.items() if Polygon(area.polygon).distance(geom) < 1e-6
        }
        linked = {a for a, area in world.areas.items() if name in area.boundaries}
        assert touching and linked == touching, name
    assert {a for a, ar in world.areas.items() if "crate" in ar.boundaries} == {"C", "LA"}
    assert [a for a, ar in world.areas.items() if "keep_clear" in ar.boundaries] == ["R2"]


def test_convex_corners_are_sealed():
    world = build_map(FloorPlan(name="one", areas=[AreaSpec(name="A", polygon=box(0, 0, 2, 1))]))
    walls = walls_of(world.world)
    assert len(walls) == 4
    for corner in ((-0.1, -0.1), (2.1, -0.1), (2.1, 1.1), (-0.1, 1.1)):
        assert covered_by_wall(walls, *corner)
    assert shapely_union(walls.values()).area == pytest.approx(2.4 * 1.4 - 2.0)


def test_point_contacts_are_fine_and_match_the_grid_warehouse():
    # The generated warehouse's corridors touch diagonally at intersection corners: rebuilding
    # it from its area polygons gives the same area pairs (interfaces) and a wall-tight map.
    warehouse = load_map(maps_dir() / "warehouse.ttl").world
    plan = FloorPlan(
        name="rebuilt",
        areas=[AreaSpec(name=n, polygon=a.polygon) for n, a in sorted(warehouse.areas.items())],
    )
    rebuilt = build_map(plan).world
    assert {i.areas for i in rebuilt.interfaces.values()} == {
        i.areas for i in warehouse.interfaces.values()
    }
    walls = shapely_union(walls_of(rebuilt).values())
    original = shapely_union(walls_of(warehouse).values())
    assert walls.symmetric_difference(original).area < 1e-6


def test_a_door_on_a_slanted_edge_is_snapped_onto_it():
    # door corners computed in floats lie ~1e-16 m off the room's slanted edge
    a, b = np.array([3.0, 0.0]), np.array([5.0, 3.0])
    normal = np.array([3.0, -2.0]) / math.hypot(3.0, 2.0)
    p0, p1 = a + 0.3 * (b - a), a + 0.6 * (b - a)
    q0, q1 = p0 + 0.2 * normal, p1 + 0.2 * normal
    far0, far1 = q0 + 3.0 * normal, q1 + 3.0 * normal
    plan = FloorPlan(
        name="slanted",
        areas=[
            AreaSpec(name="R", polygon=[(0, 0), tuple(a), tuple(b), (0, 3)]),
            AreaSpec(name="D", polygon=[tuple(p0), tuple(q0), tuple(q1), tuple(p1)]),
            AreaSpec(name="R2", polygon=[tuple(q0), tuple(far0), tuple(far1), tuple(q1)]),
        ],
    )
    world = load_map_from_string(build_turtle(plan)).world
    assert sorted(world.interfaces) == ["I_D_R", "I_D_R2"]
    for wall in walls_of(world).values():
        for area in world.areas.values():  # slanted walls are rounded to 1e-9 m: ~1e-9 m² off
            assert wall.intersection(Polygon(area.polygon)).area < 1e-6


def test_walls_with_holes_are_cut_into_simple_polygons():
    from semnav_env.semantics.builder import _simple_polygons

    ring = Polygon(box(-1, -1, 3, 2), holes=[box(0, 0, 1, 1), box(1.5, 0, 2.5, 1)])
    pieces = _simple_polygons(ring)
    assert len(pieces) >= 3 and all(not p.interiors and p.is_valid for p in pieces)
    assert shapely_union(pieces).symmetric_difference(ring).area < 1e-9


# ----------------------------------------------------------------------------------- GeoJSON
def test_geojson_round_trip_equals_the_python_plan(tmp_path):
    plan = office()
    assert plan_from_geojson(plan_to_geojson(plan)) == plan
    path = tmp_path / "office.geojson"
    path.write_text(json.dumps(plan_to_geojson(plan)), encoding="utf-8")
    assert plan_from_geojson(path) == plan
    assert plan_from_geojson(str(path)) == plan
    assert plan_from_geojson(path.read_text(encoding="utf-8")) == plan


def test_committed_example_plan():
    plan = plan_from_geojson(EXAMPLE)
    assert plan.name == "two_rooms"
    assert [a.name for a in plan.areas] == ["R1", "D", "R2"]
    assert [o.name for o in plan.obstacles] == ["box"]
    world = build_map(plan).world
    assert sorted(world.interfaces) == ["I_D_R1", "I_D_R2"]
    assert world.areas["D"].speed_limit_mps == 0.5


def feature(name, coords, gtype="Polygon", **props):
    geometry = {"type": gtype, "coordinates": [coords] if gtype == "Polygon" else coords}
    return {"type": "Feature", "properties": {"name": name, **props}, "geometry": geometry}


def collection(*features, **extra):
    return {"type": "FeatureCollection", "features": list(features), **extra}


ROOM = [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]


@pytest.mark.parametrize(
    ("data", "names", "fragment"),
    [
        (collection(feature("A", ROOM, kind="room")), ["A"], "unknown kind 'room'"),
        (collection(feature("A", ROOM, colour="red")), ["A"], "unknown properties ['colour']"),
        (
            collection(feature("O", ROOM, kind="obstacle", keep_out=True)),
            ["O"],
            "unknown properties ['keep_out'] for kind 'obstacle'",
        ),
        (
            collection({"type": "Feature", "properties": {}, "geometry": None}),
            [],
            "name is required",
        ),
        (
            collection(feature("A", [[0, 0], [1, 0]], gtype="LineString")),
            ["A"],
            "kind 'area' needs a Polygon geometry, got LineString",
        ),
        (
            collection(
                {
                    "type": "Feature",
                    "properties": {"name": "A"},
                    "geometry": {
                        "type": "Polygon",
                        "coordinates": [ROOM, [[0.5, 0.5], [1, 0.5], [1, 1]]],
                    },
                }
            ),
            ["A"],
            "holes are not supported",
        ),
        (collection(feature("A", ROOM, speed_limit_mps=0)), ["A"], "speed_limit_mps must be"),
        (collection(feature("A", ROOM), colour="red"), [], "unknown top-level keys ['colour']"),
        ({"type": "Feature"}, [], "expected a GeoJSON FeatureCollection"),
        ('{"type": "FeatureCollection", "features": [', [], "not valid JSON: line 1"),
    ],
)
def test_bad_geojson_names_the_feature(data, names, fragment):
    with pytest.raises(PlanError) as info:
        plan_from_geojson(data)
    assert fragment in str(info.value)
    assert list(info.value.features) == names
    for n in names:
        assert f"'{n}'" in str(info.value)


def test_geojson_reports_every_bad_feature_at_once():
    data = collection(feature("A", ROOM, kind="room"), feature("B", ROOM, colour="red"))
    with pytest.raises(PlanError, match="2 problems") as info:
        plan_from_geojson(data)
    assert info.value.features == ("A", "B")


# --------------------------------------------------------------------------------- bad plans
BAD_PLANS = {
    "self-intersection": (
        lambda: AreaSpec(name="bow", polygon=[(0, 0), (1, 1), (1, 0), (0, 1)]),
        ["bow"],
        "Self-intersection",
    ),
    "too few points": (
        lambda: AreaSpec(name="two", polygon=[(0, 0), (1, 0), (1, 0), (0, 0)]),
        ["two"],
        "2 distinct points",
    ),
    "non-finite": (
        lambda: ObstacleSpec(name="nan", polygon=[(0, 0), (1, math.nan), (1, 1)]),
        ["nan"],
        "non-finite",
    ),
    "bad name": (
        lambda: AreaSpec(name="room 1", polygon=box(0, 0, 1, 1)),
        ["room 1"],
        "a name must be",
    ),
    "duplicate names": (
        lambda: FloorPlan(
            name="p",
            areas=[AreaSpec(name="A", polygon=box(0, 0, 1, 1))],
            obstacles=[ObstacleSpec(name="A", polygon=box(0.2, 0.2, 0.4, 0.4))],
        ),
        ["A"],
        "duplicate names 'A'",
    ),
    "overlap": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="A", polygon=box(0, 0, 2, 2)),
                    AreaSpec(name="B", polygon=box(1, 0, 3, 2)),
                ],
            )
        ),
        ["A", "B"],
        "overlap (2 m²)",
    ),
    "gap": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="A", polygon=box(0, 0, 2, 2)),
                    AreaSpec(name="B", polygon=box(2.01, 0, 4, 2)),
                ],
            )
        ),
        ["A", "B"],
        "0.01 m apart but share no edge",
    ),
    "sliver": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="A", polygon=box(0, 0, 2, 2)),
                    AreaSpec(name="thin", polygon=box(2, 0, 2.02, 2)),
                    AreaSpec(name="B", polygon=box(2.02, 0, 4, 2)),
                ],
            )
        ),
        ["thin"],
        "is a sliver",
    ),
    "isolated": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="A", polygon=box(0, 0, 2, 2)),
                    AreaSpec(name="B", polygon=box(2, 0, 4, 2)),
                    AreaSpec(name="far", polygon=box(10, 0, 12, 2)),
                ],
            )
        ),
        ["far"],
        "shares no edge with any other area",
    ),
    "bent shared edge": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="L", polygon=[(0, 0), (4, 0), (4, 2), (2, 2), (2, 4), (0, 4)]),
                    AreaSpec(name="notch", polygon=box(2, 2, 4, 4)),
                ],
            )
        ),
        ["L", "notch"],
        "not straight",
    ),
    "split shared edge": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(
                        name="U",
                        polygon=[(0, 0), (3, 0), (3, 2), (2, 2), (2, 1), (1, 1), (1, 2), (0, 2)],
                    ),
                    AreaSpec(name="lid", polygon=[(0, 2), (1, 2), (2, 2), (3, 2), (3, 3), (0, 3)]),
                ],
            )
        ),
        ["U", "lid"],
        "2 separate boundary pieces",
    ),
    "obstacle outside": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[AreaSpec(name="A", polygon=box(0, 0, 2, 2))],
                obstacles=[ObstacleSpec(name="lost", polygon=box(5, 5, 6, 6))],
            )
        ),
        ["lost"],
        "obstacle 'lost' touches no area",
    ),
    "virtual outside": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[AreaSpec(name="A", polygon=box(0, 0, 2, 2))],
                virtual=[VirtualSpec(name="line", vertices=[(5, 5), (6, 6)])],
            )
        ),
        ["line"],
        "virtual boundary 'line' touches no area",
    ),
    "derived name clash": (
        lambda: build_graph(
            FloorPlan(
                name="p",
                areas=[
                    AreaSpec(name="A", polygon=box(0, 0, 2, 2)),
                    AreaSpec(name="B", polygon=box(2, 0, 4, 2)),
                ],
                obstacles=[ObstacleSpec(name="I_A_B", polygon=box(0.5, 0.5, 1, 1))],
            )
        ),
        ["I_A_B"],
        "derived name 'I_A_B' is used twice",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_PLANS))
def test_bad_plans_raise_plan_error_naming_the_features(case):
    make, names, fragment = BAD_PLANS[case]
    with pytest.raises(PlanError) as info:
        make()
    message = str(info.value)
    assert fragment in message
    assert set(names) <= set(info.value.features)
    for n in names:
        assert repr(n) in message


def test_plan_error_pickles():
    with pytest.raises(PlanError) as info:
        BAD_PLANS["gap"][0]()
    error = info.value
    clone = pickle.loads(pickle.dumps(error))
    assert type(clone) is PlanError and clone.args == error.args
    assert str(clone) == str(error) and clone.features == ("A", "B")
    assert isinstance(clone, ValueError)


# ------------------------------------------------------------------------------------- CLI
def test_cli_builds_and_validates(tmp_path, capsys):
    out = tmp_path / "two_rooms.ttl"
    assert cli_main(["map", "build", str(EXAMPLE), "-o", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert line == (
        f"wrote {out}: 3 areas, 2 interfaces, 10 walls, 1 obstacles, 0 virtual boundaries"
    )
    assert sorted(load_map(out).world.interfaces) == ["I_D_R1", "I_D_R2"]


def test_cli_reports_a_bad_plan_without_traceback(tmp_path, capsys):
    plan = tmp_path / "bad.geojson"
    room_b = [[2.01, 0], [4, 0], [4, 2], [2.01, 2], [2.01, 0]]
    plan.write_text(json.dumps(collection(feature("A", ROOM), feature("B", room_b))), "utf-8")
    out = tmp_path / "bad.ttl"
    assert cli_main(["map", "build", str(plan), "-o", str(out)]) != 0
    err = capsys.readouterr().err
    assert "'A' and 'B'" in err and "share no edge" in err and "Traceback" not in err
    assert not out.exists()


# ------------------------------------------------------------------------ closed-loop smoke
def test_an_env_on_a_built_map_resets_and_steps(tmp_path):
    import semnav_env

    (tmp_path / "office.ttl").write_text(build_turtle(office()), encoding="utf-8")
    (tmp_path / "office.toml").write_text(
        'name = "office"\nmap = "office.ttl"\nmax_cycles = 20\n\n'
        '[[agents]]\nname = "robot_0"\nroute = ["R1", "D1", "R2"]\n',
        encoding="utf-8",
    )
    env = semnav_env.parallel_env(tmp_path / "office.toml")
    obs, _ = env.reset(seed=0)
    assert list(obs) == ["robot_0"]
    for _ in range(5):
        obs, rewards, term, trunc, infos = env.step(
            {a: np.array([0.3, 0.0], np.float32) for a in env.agents}
        )
    assert np.all(np.isfinite(obs["robot_0"])) and math.isfinite(rewards["robot_0"])
    assert not term["robot_0"] and not trunc["robot_0"]  # 5 of 20 cycles, open room ahead
    assert infos["robot_0"]["mode"] == 0
    env.close()
