"""Generated warehouses validate and load; generated routes are connected and seeded."""

from __future__ import annotations

import pytest

from semnav_env.semantics import load_map, load_scenario, maps_dir
from semnav_env.semantics.generate import (
    GridWarehouse,
    paper_warehouse,
    random_scenario,
    scenario_toml,
)


def test_committed_warehouse_is_the_generators_output():
    committed = (maps_dir() / "warehouse.ttl").read_text(encoding="utf-8")
    assert committed == paper_warehouse().to_turtle()


def test_paper_warehouse_has_the_papers_size_and_two_four_way_intersections():
    world = load_map(maps_dir() / "warehouse.ttl").world
    xmin, ymin, xmax, ymax = world.bounds()
    assert (xmax - xmin, ymax - ymin) == pytest.approx((20.4, 23.4))  # 20 x 23 m plus walls
    four_way = [n for n, a in world.areas.items() if len(a.interfaces) == 4]
    assert sorted(four_way) == ["X_1_1", "X_1_2"]
    for interface in world.interfaces.values():
        (x0, y0), (x1, y1) = interface.line
        assert ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5 == pytest.approx(2.0)  # corridor width


@pytest.mark.parametrize(("columns", "rows"), [(2, 2), (6, 5)])
def test_generated_warehouses_validate_and_load(tmp_path, columns, rows):
    warehouse = GridWarehouse(
        columns_x_m=tuple(9.0 * c for c in range(columns)),
        rows_y_m=tuple(7.0 * r for r in range(rows)),
        name=f"g{columns}",
    )
    path = tmp_path / "generated.ttl"
    path.write_text(warehouse.to_turtle(), encoding="utf-8")
    world = load_map(path).world
    corridors = columns * (rows - 1) + rows * (columns - 1)
    assert len(world.areas) == columns * rows + corridors
    assert len(world.interfaces) == 2 * corridors


def test_removed_edges_leave_no_corridor():
    warehouse = GridWarehouse(
        columns_x_m=(0.0, 9.0), rows_y_m=(0.0, 7.0), removed_edges=frozenset({((0, 0), (1, 0))})
    )
    names = {str(s).rsplit("#", 1)[-1] for s in warehouse.to_graph().subjects()}
    assert "H_0_0" not in names and "H_0_1" in names


def test_bad_grid_is_rejected():
    with pytest.raises(ValueError, match="must increase by more than the corridor width"):
        GridWarehouse(columns_x_m=(0.0, 1.5), rows_y_m=(0.0,))


def test_random_scenario_routes_are_connected_seeded_and_load(tmp_path):
    world = load_map(maps_dir() / "warehouse.ttl").world
    routes = random_scenario(world, agents=4, seed=3)
    assert routes == random_scenario(world, agents=4, seed=3)
    assert routes != random_scenario(world, agents=4, seed=4)
    for route in routes:
        for a, b in zip(route.areas, route.areas[1:], strict=False):
            assert world.interface_between(a, b) is not None
    assert len({r.areas[0] for r in routes}) == 4  # distinct starts

    (tmp_path / "warehouse.ttl").write_text(
        (maps_dir() / "warehouse.ttl").read_text(encoding="utf-8"), encoding="utf-8"
    )
    path = tmp_path / "random4.toml"
    path.write_text(
        scenario_toml("random4", "four random routes", "warehouse.ttl", routes, 500),
        encoding="utf-8",
    )
    scenario = load_scenario(path)
    assert scenario.routes == routes and scenario.max_cycles == 500


def test_random_scenario_asking_too_much_is_a_clear_error():
    world = load_map(maps_dir() / "warehouse.ttl").world
    with pytest.raises(ValueError, match="too few for 40 agents"):
        random_scenario(world, agents=40, seed=0)
