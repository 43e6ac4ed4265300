"""The free-space shortest path that recovery guesses follow round obstacles."""

from __future__ import annotations

import numpy as np
import shapely

from controllers.mpc.detour import detour, free_region

CORRIDOR = [np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 2.0], [0.0, 2.0]])]
WALLS = [np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0.0, 2.0], [10.0, 2.0]])]
BOX = np.array([[4.0, 0.0], [5.0, 0.0], [5.0, 1.0], [4.0, 1.0]])


def test_the_way_round_a_box_keeps_the_clearance_and_is_shortest() -> None:
    clearance = 0.4
    region = free_region(CORRIDOR, [*WALLS, BOX], clearance)
    way = detour(region, np.array([3.0, 0.5]), np.array([7.0, 0.5]))
    assert way is not None and len(way) > 2  # it bends
    line = shapely.LineString(way)
    box = shapely.Polygon(BOX)
    assert line.distance(box) >= clearance - 1e-6
    assert line.distance(shapely.LineString(WALLS[1])) >= clearance - 1e-6
    # Over the box at y >= 1.4 and back: longer than straight, shorter than a wide berth.
    assert 4.0 < line.length < 4.0 + 2 * 0.9 + 0.2
    assert np.allclose(way[0], [3.0, 0.5]) and np.allclose(way[-1], [7.0, 0.5])


def test_a_clear_way_is_the_straight_segment() -> None:
    region = free_region(CORRIDOR, WALLS, 0.4)
    way = detour(region, np.array([1.0, 1.0]), np.array([9.0, 1.2]))
    assert way is not None
    assert np.allclose(way, [[1.0, 1.0], [9.0, 1.2]])


def test_ends_outside_the_free_space_move_to_its_nearest_points() -> None:
    region = free_region(CORRIDOR, [*WALLS, BOX], 0.4)
    way = detour(region, np.array([3.0, 0.2]), np.array([4.5, 1.2]))  # too near a wall / the box
    assert way is not None
    assert region.buffer(1e-6).covers(shapely.LineString(way))


def test_no_room_no_way() -> None:
    region = free_region(CORRIDOR, WALLS, 1.1)  # a 2 m corridor, a 2.2 m disc
    assert detour(region, np.array([1.0, 1.0]), np.array([9.0, 1.0])) is None


def test_the_way_round_a_standing_robot_keeps_both_radii_clear() -> None:
    # A robot standing in the lower half of a 3 m corridor: the way from behind it to past it
    # bends over it, its centre at least the robot's radius plus the clearance from the other's.
    corridor = [np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 3.0], [0.0, 3.0]])]
    walls = [np.array([[0.0, 0.0], [10.0, 0.0]]), np.array([[0.0, 3.0], [10.0, 3.0]])]
    clearance, radius, robot = 0.42, 0.4, np.array([5.0, 1.0])
    region = free_region(corridor, walls, clearance, [(robot, radius)])
    way = detour(region, np.array([3.0, 1.0]), np.array([7.0, 1.0]))
    assert way is not None and len(way) > 2
    line = shapely.LineString(way)
    assert line.distance(shapely.Point(robot)) >= radius + clearance - 1e-6
    assert line.distance(shapely.LineString(walls[1])) >= clearance - 1e-6
    assert max(y for _, y in way) > 1.0 + radius + clearance - 1e-6  # over it, not through
    # Without the robot the way is straight through where it stands.
    plain = detour(
        free_region(corridor, walls, clearance), np.array([3.0, 1.0]), np.array([7.0, 1.0])
    )
    assert plain is not None and len(plain) == 2
