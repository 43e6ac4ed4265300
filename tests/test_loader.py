"""Loading maps and scenarios: good input, and one test per kind of bad input."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest

from semnav_env.semantics import (
    BoundaryKind,
    MapError,
    ScenarioError,
    builtin_scenarios,
    load_map,
    load_map_from_string,
    load_scenario,
    maps_dir,
)
from semnav_env.semantics.loader import parse_wkt

EXAMPLE = maps_dir() / "example.ttl"
BASE = EXAMPLE.read_text("utf-8")
S2_WKT = "POLYGON ((-2.5 2, 0.5 2, 0.5 3, -2.5 3, -2.5 2))"


def bad(text: str, name: str = "bad.ttl") -> MapError:
    with pytest.raises(MapError) as info:
        load_map_from_string(text, name)
    err = info.value
    assert str(err).startswith(name), str(err)  # every message names the file
    return err


def edit(old: str, new: str, text: str = BASE) -> str:
    assert old in text, old
    return text.replace(old, new)


# ---------------------------------------------------------------------------------- good input
def test_example_map_loads() -> None:
    m = load_map(EXAMPLE)
    w = m.world
    assert sorted(w.areas) == ["S0", "S1", "S2", "S_end", "S_out"]
    assert sorted(w.interfaces) == ["I0", "I1", "I2", "I3"]
    assert sorted(w.boundaries) == ["W0", "W1", "W2", "W3"]
    assert sorted(w.objectives) == ["O0", "O1", "O2", "O3"]
    assert sorted(w.events) == ["E0", "E1", "E2", "E3"]
    assert w.version == 0 and m.version == 0 and m.source == str(EXAMPLE)
    s0 = w.areas["S0"]
    assert s0.polygon == ((-3.5, -2.0), (-2.5, -2.0), (-2.5, 2.0), (-3.5, 2.0))
    assert s0.interfaces == ("I0", "I1") and s0.boundaries == ("W0", "W1")
    assert (s0.speed_limit_mps, s0.clearance_m, s0.keep_out) == (1.0, 0.45, False)
    assert w.areas["S1"].speed_limit_mps == 0.5 and w.areas["S2"].speed_limit_mps is None
    assert w.interfaces["I2"].areas == ("S1", "S2")
    assert w.interfaces["I2"].line == ((-2.5, 2.0), (-2.5, 3.0))
    assert w.interface_between("S2", "S1").name == "I2"
    assert w.interface_between("S0", "S2") is None
    assert w.objectives["O3"].line == w.interfaces["I3"].line  # defaults to its interface's line
    assert w.objectives["O3"].interface == "I3" and w.events["E0"].interface == "I0"
    assert all(b.kind is BoundaryKind.WALL and b.closed for b in w.boundaries.values())
    assert w.neighbours("S1") == ("S0", "S2")


def test_bare_name_resolves_in_maps_dir() -> None:
    assert load_map("example.ttl").world.areas.keys() == load_map(EXAMPLE).world.areas.keys()


def test_polygons_are_stored_ccw_and_open() -> None:
    cw = edit(S2_WKT, "POLYGON ((-2.5 2, -2.5 3, 0.5 3, 0.5 2, -2.5 2))")
    poly = load_map_from_string(cw).world.areas["S2"].polygon
    assert len(poly) == 4 and poly[0] != poly[-1]
    signed = sum(
        x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(poly, poly[1:] + poly[:1], strict=True)
    )
    assert signed > 0


def test_named_geometry_node_and_crs_prefix_accepted() -> None:
    text = edit(
        f'geo:hasGeometry [ geo:asWKT "{S2_WKT}"^^geo:wktLiteral ] ;',
        "geo:hasGeometry :S2_geom ;",
    ) + (
        f'\n:S2_geom geo:asWKT "<http://www.opengis.net/def/crs/OGC/1.3/CRS84> {S2_WKT}"'
        "^^geo:wktLiteral .\n"
    )
    assert load_map_from_string(text).world.areas["S2"].polygon[0] == (-2.5, 2.0)


def test_objective_with_own_line() -> None:
    text = edit(
        ":O2 a sn:Objective .",
        ":O2 a sn:Objective ; geo:hasGeometry [ geo:asWKT "
        '"LINESTRING (-2.0 2, -2.0 3)"^^geo:wktLiteral ] .',
    )
    assert load_map_from_string(text).world.objectives["O2"].line == ((-2.0, 2.0), (-2.0, 3.0))


def test_virtual_boundary_line_and_obstacle() -> None:
    text = BASE + textwrap.dedent("""
        :V0 a sn:VirtualBoundary ;
            geo:hasGeometry [ geo:asWKT "LINESTRING (-1 2, -1 2.5, -0.5 2.5)"^^geo:wktLiteral ] .
        :Ob a sn:Obstacle ;
            geo:hasGeometry [ geo:asWKT "POLYGON ((-3 0, -2.8 0, -2.8 0.2, -3 0))"^^geo:wktLiteral ]
            .
        :S2 sn:hasBoundary :V0 .
        :S0 sn:hasBoundary :Ob .
        """)
    w = load_map_from_string(text).world
    assert w.boundaries["V0"].kind is BoundaryKind.VIRTUAL and not w.boundaries["V0"].closed
    assert len(w.boundaries["V0"].vertices) == 3
    assert w.boundaries["Ob"].kind is BoundaryKind.OBSTACLE and w.boundaries["Ob"].closed
    assert w.areas["S2"].boundaries == ("V0", "W2", "W3")


def test_warehouse_map_loads_if_present() -> None:
    path = maps_dir() / "warehouse.ttl"
    if not path.exists():
        pytest.skip("warehouse.ttl not written yet")
    w = load_map(path).world
    assert len(w.areas) > 10
    for i in w.interfaces.values():
        assert i.name in w.areas[i.areas[0]].interfaces and i.name in w.areas[i.areas[1]].interfaces


# ----------------------------------------------------------------------------------- bad input
def test_not_turtle_names_the_line() -> None:
    err = bad(edit(":S1 a sn:Area ;", ":S1 a sn:Area ;; ] ;"))
    assert "not valid Turtle" in str(err)
    line = next(i for i, t in enumerate(BASE.splitlines(), 1) if t.startswith(":S1 a sn:Area"))
    assert f"line {line}" in str(err) or f"line {line + 1}" in str(err)


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="cannot read map file"):
        load_map(tmp_path / "missing.ttl")


def test_area_without_geometry() -> None:
    err = bad(edit(f'geo:hasGeometry [ geo:asWKT "{S2_WKT}"^^geo:wktLiteral ] ;', ""))
    assert err.nodes == ("S2",)
    assert "geo:hasGeometry" in str(err)


def test_area_without_geometry_without_shacl() -> None:
    # The derivation catches it too (it is what run-time edits rely on).
    text = edit(f'geo:hasGeometry [ geo:asWKT "{S2_WKT}"^^geo:wktLiteral ] ;', "")
    with pytest.raises(MapError, match="'S2': Area has no geometry"):
        load_map_from_string(text, "bad.ttl", shacl=False)


@pytest.mark.parametrize(
    ("wkt", "reason"),
    [
        ("POLYGON ((-2.5 2, 0.5 3, 0.5 2, -2.5 3, -2.5 2))", "Self-intersection"),
        ("POLYGON ((-2.5 2, 0.5 2, -2.5 2))", "fewer than 3 distinct points"),
        ("LINESTRING (-2.5 2, 0.5 2)", "an Area needs a POLYGON, got LINESTRING"),
        ("POINT (0 0)", "geometry is a POINT"),
        ("POLYGON ((-2.5 2, 0.5 2, 0.5 x, -2.5 3", "unparsable"),
        ("POLYGON ((-2.5 2, 0.5 2, 0.5 nan, -2.5 3, -2.5 2))", "non-finite"),
        (
            "POLYGON ((-2.5 2, 0.5 2, 0.5 3, -2.5 3, -2.5 2), (0 2.2, 0.2 2.2, 0.2 2.4, 0 2.2))",
            "holes",
        ),
    ],
)
def test_invalid_area_polygon(wkt: str, reason: str) -> None:
    err = bad(edit(S2_WKT, wkt))
    assert err.nodes == ("S2",)
    assert reason in str(err)


def test_wall_needs_polygon() -> None:
    wall = "POLYGON ((-2.45 1.75, 0.5 1.75, 0.5 1.95, -2.45 1.95, -2.45 1.75))"
    err = bad(edit(wall, "LINESTRING (-2.45 1.75, 0.5 1.75)"))
    assert err.nodes == ("W3",) and "a Wall needs a POLYGON" in str(err)


def test_interface_needs_two_point_line() -> None:
    err = bad(edit("LINESTRING (-2.5 2, -2.5 3)", "POLYGON ((-2.5 2, -2.4 2, -2.4 3, -2.5 2))"))
    assert err.nodes == ("I2",) and "LINESTRING" in str(err)


def test_interface_linked_to_one_area() -> None:
    err = bad(edit("    sn:hasInterface :I3 .", "    ."))
    assert err.nodes == ("I3",)
    assert "exactly two areas" in str(err) and "linked from 1: S2" in str(err)


def test_interface_linked_to_three_areas() -> None:
    err = bad(edit("    sn:hasInterface :I3 .", "    sn:hasInterface :I3, :I2 ."))
    assert err.nodes == ("I2",)
    assert "linked from 3: S1, S2, S_end" in str(err)


def test_interface_off_the_shared_edge() -> None:
    err = bad(edit("LINESTRING (-2.5 2, -2.5 3)", "LINESTRING (-2.4 2, -2.4 3)"))
    assert err.nodes == ("I2",) and "shared edge of S1 and S2" in str(err)


def test_interface_within_tolerance_is_accepted() -> None:
    load_map_from_string(edit("LINESTRING (-2.5 2, -2.5 3)", "LINESTRING (-2.5005 2, -2.5005 3)"))


def test_overlapping_areas() -> None:
    s_end = "POLYGON ((0.5 2, 1.5 2, 1.5 3, 0.5 3, 0.5 2))"
    err = bad(edit(s_end, "POLYGON ((0.4 2, 1.5 2, 1.5 3, 0.4 3, 0.4 2))"))
    assert "'S2': area overlaps area S_end" in str(err)


def test_overlap_check_scales_and_finds_the_pair() -> None:
    # 400 unit squares in a grid plus one overlapping square: only that pair is reported.
    lines = [
        "@prefix sn: <https://w3id.org/semnav/ns#> .",
        "@prefix geo: <http://www.opengis.net/ont/geosparql#> .",
        "@prefix : <https://w3id.org/semnav/maps/grid#> .",
    ]

    def sq(name: str, x: float, y: float) -> str:
        wkt = f"POLYGON (({x} {y}, {x + 1} {y}, {x + 1} {y + 1}, {x} {y + 1}, {x} {y}))"
        return f':{name} a sn:Area ; geo:hasGeometry [ geo:asWKT "{wkt}"^^geo:wktLiteral ] .'

    lines += [sq(f"A_{i}_{j}", i, j) for i in range(20) for j in range(20)]
    lines.append(sq("Z", 3.5, 3.5))
    err = bad("\n".join(lines))
    assert len(err.problems) == 4  # Z overlaps four grid cells
    assert all("area overlaps area Z" in p.message for p in err.problems)


def test_unknown_term_in_our_namespace() -> None:
    text = edit("sn:hasBoundary :W2, :W3 .", "sn:hasBoundry :W2, :W3 .")
    text = edit(":W3 a sn:Wall", ":W3 a sn:Wal", text)
    err = bad(text)
    assert err.nodes == ("S2", "W3")  # both problems reported together
    assert "unknown term sn:hasBoundry" in str(err) and "did you mean sn:hasBoundary" in str(err)
    assert "unknown term sn:Wal" in str(err)


def test_bad_labels() -> None:
    text = edit("sn:speedLimit 0.5", 'sn:speedLimit "fast"')
    text = edit("sn:keepOut false", 'sn:keepOut "no"', text)
    err = bad(text)
    assert err.nodes == ("S0", "S1")
    assert "sn:keepOut" in str(err) and "sn:speedLimit" in str(err)


def test_duplicate_local_names() -> None:
    text = BASE + (
        "\n<https://elsewhere.org/x#S0> a sn:Area ; geo:hasGeometry [ geo:asWKT "
        '"POLYGON ((10 10, 11 10, 11 11, 10 10))"^^geo:wktLiteral ] .\n'
    )
    err = bad(text)
    assert "S0" in err.nodes and "not unique" in str(err)


def test_boundary_link_to_non_boundary_and_orphan_objective() -> None:
    text = edit("sn:hasBoundary :W2, :W3 .", "sn:hasBoundary :W2, :W3, :S0 .")
    text = edit(":O3 a sn:Objective .", ":O3 a sn:Objective .\n:O9 a sn:Objective .", text)
    err = bad(text)
    assert set(err.nodes) == {"S2", "O9"}


def test_problems_are_capped_in_the_message() -> None:
    text = BASE + "".join(f"\n:E_x{i} a sn:Event ." for i in range(30))
    err = bad(text)
    assert len(err.problems) == 30 and "... and 10 more" in str(err)


def test_parse_wkt_unit() -> None:
    kind, pts = parse_wkt("POLYGON ((0 0, 0 1, 1 1, 1 0, 0 0))")
    assert kind == "POLYGON" and pts == ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    assert parse_wkt("LINESTRING (0 0, 0 0, 1 0)") == ("LINESTRING", ((0.0, 0.0), (1.0, 0.0)))


# ------------------------------------------------------------------------------------ scenarios
def write_scenario(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    (tmp_path / "example.ttl").write_text(BASE, "utf-8")
    path = tmp_path / name
    path.write_text(textwrap.dedent(body), "utf-8")
    return path


GOOD = """\
    name = "fig2"
    description = "Fig. 2 route"
    map = "example.ttl"
    max_cycles = 100
    [[agents]]
    name = "robot_0"
    route = ["S0", "S1", "S2", "S_end"]
    [[agents]]
    name = "robot_1"
    route = ["S_end", "S2"]
    """


def test_scenario_loads(tmp_path: Path) -> None:
    s = load_scenario(write_scenario(tmp_path, GOOD))
    assert s.name == "fig2" and s.max_cycles == 100 and s.description == "Fig. 2 route"
    assert s.agents == ("robot_0", "robot_1")
    assert s.routes[0].areas == ("S0", "S1", "S2", "S_end")
    assert Path(s.map_path) == (tmp_path / "example.ttl").resolve()


def test_scenario_defaults(tmp_path: Path) -> None:
    body = 'map = "example.ttl"\n[[agents]]\nname = "a"\nroute = ["S0"]\n'
    s = load_scenario(write_scenario(tmp_path, body, "mine.toml"))
    assert (s.name, s.max_cycles, s.description) == ("mine", 400, "")


def test_builtin_scenarios() -> None:
    names = builtin_scenarios()
    for n in ("scenario1", "scenario2", "scenario3", "scenario4"):
        if (maps_dir() / f"{n}.toml").exists():
            assert n in names
            s = load_scenario(n)
            assert s.name == n and len(s.routes) >= 2


@pytest.mark.parametrize(
    ("change", "agent", "field", "reason"),
    [
        (("max_cycles = 100", "max_cycles = 100\ncolour = 1"), None, "colour", "unknown key"),
        (('map = "example.ttl"\n', ""), None, "map", "missing required field"),
        (("max_cycles = 100", 'max_cycles = "many"'), None, "max_cycles", "must be an integer"),
        (("max_cycles = 100", "max_cycles = 0"), None, "max_cycles", "must be > 0"),
        (('name = "robot_1"', 'name = "robot_0"'), "robot_0", "name", "duplicate agent name"),
        (('route = ["S_end", "S2"]', "route = []"), "robot_1", "route", "route is empty"),
        (
            ('route = ["S_end", "S2"]', 'route = ["S_end", "S9"]'),
            "robot_1",
            "route",
            "unknown area 'S9'",
        ),
        (
            ('route = ["S_end", "S2"]', 'route = ["S2", "S0"]'),
            "robot_1",
            "route",
            "share no interface",
        ),
        (('route = ["S_end", "S2"]', 'route = "S2"'), "robot_1", "route", "must be an array"),
        (
            ('route = ["S_end", "S2"]', 'route = ["S2"]\nspeed = 2'),
            "robot_1",
            "speed",
            "unknown key",
        ),
        (('name = "robot_1"\n', ""), "agents[1]", "name", "missing required field"),
        (('map = "example.ttl"', 'map = "nope.ttl"'), None, "map", "does not exist"),
    ],
)
def test_bad_scenario(
    tmp_path: Path, change: tuple[str, str], agent: str | None, field: str, reason: str
) -> None:
    body = textwrap.dedent(GOOD)
    assert change[0] in body
    path = write_scenario(tmp_path, body.replace(change[0], change[1], 1))
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.source == str(path) and str(err).startswith(str(path))
    assert (err.agent, err.field) == (agent, field)
    assert reason in str(err)


def test_scenario_route_into_keep_out(tmp_path: Path) -> None:
    body = textwrap.dedent(GOOD)
    path = write_scenario(tmp_path, body)
    text = BASE.replace("sn:speedLimit 0.5 .", "sn:speedLimit 0.5 ; sn:keepOut true .")
    (tmp_path / "example.ttl").write_text(text, "utf-8")
    with pytest.raises(ScenarioError, match=r"agent 'robot_0', field 'route'.*keep-out area 'S1'"):
        load_scenario(path)


def test_scenario_not_toml_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(write_scenario(tmp_path, "map = [\n"))
    with pytest.raises(ScenarioError, match="no such scenario"):
        load_scenario("scenario_nope")


def test_scenario_with_bad_map_raises_map_error(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, GOOD)
    (tmp_path / "example.ttl").write_text(BASE.replace("    sn:hasInterface :I3 .", "    ."))
    with pytest.raises(MapError, match="I3"):
        load_scenario(path)
