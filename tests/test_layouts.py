"""Layout families: seeded plans build, load and reset; determinism; family geometry."""

from __future__ import annotations

import math
import tomllib

import pytest
from shapely.geometry import Polygon

import semnav_env
from semnav_env.semantics import load_map_from_string, load_scenario
from semnav_env.semantics.builder import build_turtle
from semnav_env.semantics.layouts import (
    FAMILIES,
    ROBOT_RANGE,
    generate_layout,
    main,
    write_layout,
)

SEEDS = range(10)
FAST_SEEDS = range(3)  # end-to-end (build, load, reset) in the default run; 3..9 marked slow


def _box(poly) -> tuple[float, float]:
    xs, ys = zip(*poly, strict=True)
    return max(xs) - min(xs), max(ys) - min(ys)


def _end_to_end(tmp_path, family: str, seed: int) -> None:
    layout = generate_layout(family, seed)
    world = load_map_from_string(build_turtle(layout.plan)).world
    assert set(world.areas) == {a.name for a in layout.plan.areas}
    path = write_layout(layout, tmp_path)
    scenario = load_scenario(path)
    assert scenario.routes == layout.routes
    assert scenario.max_cycles == layout.max_cycles
    env = semnav_env.parallel_env(path)
    obs, _ = env.reset(seed=0)  # start sampling succeeds for every robot
    assert set(obs) == {r.agent for r in layout.routes}


@pytest.mark.parametrize("seed", FAST_SEEDS)
@pytest.mark.parametrize("family", FAMILIES)
def test_layout_builds_loads_and_resets(tmp_path, family, seed):
    _end_to_end(tmp_path, family, seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [s for s in SEEDS if s not in FAST_SEEDS])
@pytest.mark.parametrize("family", FAMILIES)
def test_layout_builds_loads_and_resets_more_seeds(tmp_path, family, seed):
    _end_to_end(tmp_path, family, seed)


@pytest.mark.parametrize("family", FAMILIES)
def test_routes_are_valid_and_robots_in_range(family):
    lo, hi = ROBOT_RANGE[family]
    counts = set()
    for seed in SEEDS:
        layout = generate_layout(family, seed)
        assert layout.name == f"{family}_s{seed}"
        assert lo <= len(layout.routes) <= hi
        counts.add(len(layout.routes))
        assert layout.max_cycles >= 300
        polys = {a.name: Polygon(a.polygon) for a in layout.plan.areas}
        for route in layout.routes:
            assert len(route.areas) >= 2
            for a, b in zip(route.areas, route.areas[1:], strict=False):
                shared = polys[a].boundary.intersection(polys[b].boundary)
                assert shared.length > 0.5, (layout.name, route.agent, a, b)
    assert len(counts) > 1  # the robot count varies with the seed


@pytest.mark.parametrize("family", FAMILIES)
def test_same_seed_same_files_other_seed_other_map(tmp_path, family):
    a, b = generate_layout(family, 4), generate_layout(family, 4)
    assert build_turtle(a.plan) == build_turtle(b.plan)
    pa, pb = write_layout(a, tmp_path / "a"), write_layout(b, tmp_path / "b")
    assert pa.read_text() == pb.read_text()
    assert build_turtle(generate_layout(family, 5).plan) != build_turtle(a.plan)


@pytest.mark.parametrize("family", FAMILIES)
def test_robot_count_changes_routes_not_the_map(family):
    lo, hi = ROBOT_RANGE[family]
    few, many = generate_layout(family, 2, robots=lo), generate_layout(family, 2, robots=hi)
    assert (len(few.routes), len(many.routes)) == (lo, hi)
    assert few.plan.areas == many.plan.areas and few.plan.obstacles == many.plan.obstacles
    assert few.name == f"{family}_s2_r{lo}"


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="unknown layout family 'warehouse'"):
        generate_layout("warehouse", 0)
    with pytest.raises(ValueError, match=r"robots for family 'queue' must be an integer in 4\.\.8"):
        generate_layout("queue", 0, robots=3)
    with pytest.raises(ValueError, match="robots"):
        generate_layout("hall", 0, robots=True)
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        generate_layout("ring", -1)


def test_office_doors_are_thin_and_join_one_room_and_one_corridor():
    for seed in SEEDS:
        layout = generate_layout("office", seed)
        world = load_map_from_string(build_turtle(layout.plan)).world
        doors = [a for a in layout.plan.areas if a.name.startswith("D")]
        assert doors
        for door in doors:
            w, h = _box(door.polygon)
            depth, width = sorted((w, h))
            assert depth == pytest.approx(0.2)
            assert 0.9 - 1e-9 <= width <= 1.5 + 1e-9
            kinds = sorted(n[0] for n in world.neighbours(door.name))
            assert kinds in (["C", "R"], ["R", "R"]), (layout.name, door.name, kinds)


def test_obstacles_narrow_the_corridor_to_one_lane_and_some_routes_use_a_bay():
    revisits = 0
    for seed in SEEDS:
        layout = generate_layout("obstacles", seed)
        areas = {a.name: Polygon(a.polygon) for a in layout.plan.areas}
        free = []
        for ob in layout.plan.obstacles:
            shape = Polygon(ob.polygon)
            for area in areas.values():
                if area.intersection(shape).area > 0:
                    # The corridor runs along x: free width is its height minus the obstacle's.
                    free.append(_box(area.exterior.coords)[1] - _box(shape.exterior.coords)[1])
        assert min(free) <= 1.2 + 1e-9, layout.name
        assert min(free) >= 0.9 - 1e-9, layout.name
        for route in layout.routes:
            revisits += len(route.areas) != len(set(route.areas))
            if "BAY" in route.areas:
                k = route.areas.index("BAY")
                assert route.areas[k - 1] == route.areas[k + 1] or k == 0
    assert revisits > 0


def test_junctions_have_non_right_angles_and_hall_cells_have_no_walls_between():
    bent = 0
    for seed in SEEDS:
        plan = generate_layout("junctions", seed).plan
        j0 = next(a for a in plan.areas if a.name == "J0")
        pts = j0.polygon
        for k in range(len(pts)):
            (x0, y0), (x1, y1), (x2, y2) = pts[k - 1], pts[k], pts[(k + 1) % len(pts)]
            cos = ((x0 - x1) * (x2 - x1) + (y0 - y1) * (y2 - y1)) / (
                math.dist(pts[k - 1], pts[k]) * math.dist(pts[k], pts[(k + 1) % len(pts)])
            )
            bent += abs(cos) > 0.05
    assert bent > 0
    world = load_map_from_string(build_turtle(generate_layout("hall", 0).plan)).world
    cells = [a for n, a in world.areas.items() if n.startswith("H")]
    assert all(len(a.interfaces) >= 2 for a in cells)
    assert max(len(a.interfaces) for a in cells) == 4


def test_cli_writes_files_under_the_folder(tmp_path, capsys):
    main(["office", "--seed", "3", "-o", str(tmp_path / "one")])
    assert sorted(p.name for p in (tmp_path / "one").iterdir()) == [
        "office_s3.toml",
        "office_s3.ttl",
    ]
    assert "office_s3.toml" in capsys.readouterr().out
    data = tomllib.loads((tmp_path / "one" / "office_s3.toml").read_text())
    assert data["map"] == "office_s3.ttl"
    main(["all", "--seeds", "0..1", "-o", str(tmp_path / "all"), "--quiet"])
    assert len(list((tmp_path / "all").glob("*.toml"))) == 2 * len(FAMILIES)
    with pytest.raises(SystemExit):
        main(["queue", "--seed", "0", "--robots", "99", "-o", str(tmp_path / "bad")])


def test_cli_pictures_go_where_asked(tmp_path):
    main(
        [
            "queue",
            "--seed",
            "1",
            "-o",
            str(tmp_path / "maps"),
            "--pictures",
            str(tmp_path / "pics"),
            "--quiet",
        ]
    )
    assert (tmp_path / "pics" / "queue_s1.png").stat().st_size > 0
