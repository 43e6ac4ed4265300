"""Large maps (issue 16): the ray-casting table follows the walls, not their bounding box;
boundaries far outside every area are refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

import semnav_env
from semnav_env.physics import PhysicsWorld, ray_cast
from semnav_env.physics.rays import _RAY_CELL_M, _cast, _grid_distances, _grid_rows
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics import BoundaryKind, MapError, load_map_from_string
from semnav_env.semantics.loader import BOUNDARY_MARGIN_M
from semnav_env.semantics.model import Boundary


def _box(name: str, x: float, y: float, w: float = 1.0, h: float = 0.2) -> Boundary:
    return Boundary(
        name=name,
        kind=BoundaryKind.WALL,
        vertices=((x, y), (x + w, y), (x + w, y + h), (x, y + h)),
        closed=True,
    )


def _dense_candidates(phys: PhysicsWorld, max_range: float) -> dict[int, list[int]]:
    """The dense table the sparse one replaced: per cell, the segments within reach of its
    centre, in segment order (the old code, kept here as the reference)."""
    tab = phys._grid._ray_table(max_range)
    h = _RAY_CELL_M
    cx = tab.x0 + (np.arange(tab.nx) + 0.5) * h
    cy = tab.y0 + (np.arange(tab.ny) + 0.5) * h
    gx, gy = np.meshgrid(cx, cy, indexing="ij")
    centres = np.column_stack((gx.ravel(), gy.ravel()))
    reach = max_range + h * math.sqrt(0.5) + 1e-9
    near = _grid_distances(centres, phys.static_segments) <= reach
    return {c: np.flatnonzero(row).tolist() for c, row in enumerate(near) if row.any()}


def test_sparse_candidate_lists_equal_the_dense_table_on_the_warehouse():
    phys = semnav_env.parallel_env("scenario3").physics
    tab = phys._grid._ray_table(4.0)
    sparse = {
        int(k): tab.ids[tab.starts[c] : tab.starts[c + 1]].tolist() for c, k in enumerate(tab.keys)
    }
    assert sparse == _dense_candidates(phys, 4.0)


def test_compiled_cast_equals_its_plain_python_source_bit_for_bit():
    phys = semnav_env.parallel_env("scenario4").physics
    tab = phys._grid._ray_table(4.0)
    rng = np.random.default_rng(5)
    o = rng.uniform(-5.0, 26.0, size=(40, 2))
    angles = rng.uniform(-math.pi, math.pi, size=(40, 16))
    rows = _grid_rows(o, tab.x0, tab.y0, _RAY_CELL_M, tab.nx, tab.ny, tab.keys)
    assert np.array_equal(
        rows, _grid_rows.py_func(o, tab.x0, tab.y0, _RAY_CELL_M, tab.nx, tab.ny, tab.keys)
    )
    args = (o, angles, phys._grid._edges, tab.starts, tab.ids, rows, 4.0)
    assert np.array_equal(_cast(*args), _cast.py_func(*args))
    assert np.array_equal(
        phys.ranges(o, angles, 4.0), ray_cast(o, angles, phys.static_segments, 4.0)
    )


def test_table_memory_follows_the_walls_not_their_bounding_box(world_of):
    # Two short walls 20 km apart: the dense table needed (40000 x 16 cells) x 8 segments; the
    # sparse one holds only the cells near each wall.
    near = PhysicsWorld(
        world_of(_box("a", 0.0, 0.0), _box("b", 3.0, 0.0)), ["r"], RobotParams(), Timing()
    )
    far = PhysicsWorld(
        world_of(_box("a", 0.0, 0.0), _box("b", 20_000.0, 0.0)), ["r"], RobotParams(), Timing()
    )
    origins = np.array([[0.5, 1.0], [20_000.5, 1.0], [10_000.0, 0.0]])
    angles = np.tile(np.linspace(-math.pi, math.pi, 16, endpoint=False), (3, 1))
    got = far.ranges(origins, angles, 4.0)
    assert np.array_equal(got, ray_cast(origins, angles, far.static_segments, 4.0))
    assert got[2].tolist() == [4.0] * 16  # halfway: nothing within range
    small, big = near._grid._ray_table(4.0).nbytes, far._grid._ray_table(4.0).nbytes
    assert big < 2 * small < 2**20


def test_an_empty_table_and_origins_outside_the_grid_read_max_range(world_of):
    phys = PhysicsWorld(world_of(_box("a", 0.0, 0.0)), ["r"], RobotParams(), Timing())
    o = np.array([[-100.0, 0.0], [0.5, 0.5], [1e300, -1e300]])
    got = phys.ranges(o, np.zeros((3, 2)), 2.0)
    assert got[0].tolist() == [2.0, 2.0] and got[2].tolist() == [2.0, 2.0]
    assert np.array_equal(got, ray_cast(o, np.zeros((3, 2)), phys.static_segments, 2.0))


_MAP = """@prefix sn: <https://w3id.org/semnav/ns#> .
@prefix geo: <http://www.opengis.net/ont/geosparql#> .
@prefix : <https://w3id.org/semnav/maps/t#> .
:A a sn:Area ; geo:hasGeometry [ geo:asWKT "POLYGON((0 0, 4 0, 4 2, 0 2, 0 0))"^^geo:wktLiteral ] ;
   sn:hasBoundary :W .
:W a sn:Wall ;
   geo:hasGeometry [ geo:asWKT "POLYGON((0 -0.2, {x} -0.2, {x} 0, 0 0, 0 -0.2))"^^geo:wktLiteral ] .
"""


def test_a_boundary_far_outside_every_area_is_a_map_error_naming_it():
    load_map_from_string(_MAP.format(x=4), "ok.ttl")
    with pytest.raises(MapError, match=r"far\.ttl: node 'W'.*outside every area.*90000"):
        load_map_from_string(_MAP.format(x=90000), "far.ttl")
    # Within the margin is fine (walls may stick out of the areas they line).
    load_map_from_string(_MAP.format(x=4 + BOUNDARY_MARGIN_M - 0.5), "near.ttl")


def test_run_time_edits_far_outside_every_area_are_refused():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    area = sorted(env.semantic_map.world.areas)[0]
    far = ((1e12, 0.0), (1e12 + 1, 0.0), (1e12 + 1, 1.0))
    version = env.semantic_map.version
    with pytest.raises(MapError, match=r"node 'crate'.*outside every area"):
        env.add_boundary("crate", BoundaryKind.OBSTACLE, far, areas=[area])
    wall = sorted(env.semantic_map.world.boundaries)[0]
    with pytest.raises(MapError, match=rf"node '{wall}'.*outside every area"):
        env.move_boundary(wall, far)
    with pytest.raises(MapError, match=rf"node '{wall}'.*outside every area"):
        env.semantic_map.move_boundaries({wall: far})
    assert env.semantic_map.version == version  # nothing changed
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
