"""The pymunk space of one env: static boundaries, agents, moving obstacles, stepping, contacts.

pymunk's public API only; the hot loop goes through :mod:`semnav_env.physics.chipmunk`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk

from semnav_env.physics import chipmunk
from semnav_env.physics.rays import _StaticGrid, boundary_segments, ray_cast
from semnav_env.physics.unicycle import _all_substep_velocities
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import Boundary, BoundaryKind, WorldModel

# Collision types of pymunk shapes.
CT_AGENT = 1
CT_WALL = 2
CT_OBSTACLE = 3
_KIND_OF_CT = {CT_WALL: "wall", CT_OBSTACLE: "obstacle"}
_PARK = (1.0e6, 1.0e6)  # where finished agents' bodies go (they are also removed from the space)


@dataclass(frozen=True)
class Contact:
    """One touching pair seen during a control step (the deepest over its substeps).

    Attributes:
        agent: Index of the agent (into the physics' agent list).
        other: Name of the other agent or of the boundary.
        kind: ``"agent"``, ``"wall"`` or ``"obstacle"``.
        depth_m: Largest penetration depth over the substeps, metres (>= 0).
    """

    agent: int
    other: str
    kind: str
    depth_m: float


def _boundary_shapes(
    body: pymunk.Body, segments: Iterable[Sequence[float]], collision_type: int
) -> list[pymunk.Segment]:
    """Frictionless, inelastic segments of one boundary (x0, y0, x1, y1 each) on ``body``."""
    shapes = []
    for x0, y0, x1, y1 in segments:
        seg = pymunk.Segment(body, (x0, y0), (x1, y1), 0.0)
        seg.collision_type = collision_type
        seg.friction = 0.0
        seg.elasticity = 0.0
        shapes.append(seg)
    return shapes


class PhysicsWorld:
    """The pymunk space of one env: static boundaries from a world model, agents as circles.

    Agents are addressed by index into ``agent_names``. Arrays are float64.

    Args:
        world: The world model to build the static geometry from.
        agent_names: Names of all possible agents, in order.
        robot: Robot limits and footprint.
        timing: Control period and number of physics substeps.

    Example:
        >>> import numpy as np
        >>> from semnav_env.semantics.model import WorldModel
        >>> w = WorldModel(source="empty", areas={}, interfaces={}, boundaries={},
        ...                objectives={}, events={})
        >>> phys = PhysicsWorld(w, ["a"], RobotParams(), Timing())
        >>> phys.reset(np.array([[0.0, 0.0, 0.0, 1.0]]))
        >>> _ = phys.step(np.array([[0.0, 0.0]]), np.array([1.0]))
        >>> round(float(phys.states[0, 0]), 6)
        0.25
    """

    def __init__(
        self, world: WorldModel, agent_names: Sequence[str], robot: RobotParams, timing: Timing
    ) -> None:
        self.robot = robot
        self.timing = timing
        self.agent_names = tuple(agent_names)
        n = len(self.agent_names)
        self.space = pymunk.Space()
        self.space.gravity = (0.0, 0.0)
        # Chipmunk's defaults are tuned for pixels: a 0.1 slop would let 10 cm overlaps pass.
        self.space.collision_slop = 1e-4
        self.space.iterations = 10
        self.states = np.zeros((n, 4))
        self.active = np.zeros(n, dtype=bool)
        self._bodies: list[pymunk.Body] = []
        self._agent_shapes: list[pymunk.Shape] = []
        self._owner: dict[pymunk.Shape, tuple[str, str, int]] = {}  # shape -> (kind, name, idx)
        self._who: dict[int, tuple[int, str, str]] = {}  # body id -> (agent or -1, name, kind)
        self._make_agents()
        self._kinematic: dict[str, list[Any]] = {}  # name -> [kinematic body, *segments]
        self._kinematic_local: dict[str, np.ndarray] = {}  # name -> (m, 4) body-frame segments
        self._kinematic_paths: dict[str, np.ndarray] = {}  # name -> (substeps + 1, 2)
        self._static: dict[str, list[Any]] = {}  # name -> [static body, *segments]
        self._static_vertices: dict[str, tuple[Any, ...]] = {}
        self.static_segments = np.zeros((0, 4))
        self._grid = _StaticGrid(self.static_segments)
        # Touching pairs (begin/separate handlers), read by the compiled substep loop.
        self._touching = np.zeros(1, dtype=np.int64)
        # The arbiter buffer of the hot loop, with its request prebuilt.
        self._arbiters = chipmunk.ArbiterBuffer()
        self._active_list: list[int] = []
        self._substeps: dict[int, chipmunk.Substeps] = {}  # by number of moving bodies
        for ct in (CT_AGENT, CT_WALL, CT_OBSTACLE):
            self.space.on_collision(CT_AGENT, ct, begin=self._on_begin, separate=self._on_separate)
        self.set_world(world)

    # -- geometry -------------------------------------------------------------------------------

    def set_world(self, world: WorldModel) -> None:
        """Rebuild the static shapes that changed (added, moved, removed) since the last call.

        Only physical boundaries (walls, obstacles) become shapes; the cached segment array and
        lookup grids used by ray casting, substep culling and start sampling are refreshed too.
        """
        wanted = {
            b.name: b
            for b in world.boundaries.values()
            if b.kind.physical and b.name not in self._kinematic
        }
        for name in list(self._static):
            b = wanted.get(name)
            if b is None or (b.vertices, b.closed, b.kind) != self._static_vertices[name]:
                body, *segs = self._static.pop(name)
                self.space.remove(body, *segs)
                del self._who[body.id]
                del self._static_vertices[name]
        for name in sorted(wanted):
            if name in self._static:
                continue
            b = wanted[name]
            ct = CT_WALL if b.kind is BoundaryKind.WALL else CT_OBSTACLE
            # One static body per boundary: contacts then name the boundary by body id.
            body = pymunk.Body(body_type=pymunk.Body.STATIC)
            self._who[body.id] = (-1, name, _KIND_OF_CT[ct])
            made: list[Any] = [body, *_boundary_shapes(body, boundary_segments(b), ct)]
            self.space.add(*made)
            self._static[name] = made
            self._static_vertices[name] = (b.vertices, b.closed, b.kind)
        rows = [s for name in sorted(wanted) for s in boundary_segments(wanted[name])]
        segments = np.array(rows, dtype=float).reshape(-1, 4)
        if segments.shape != self.static_segments.shape or (segments != self.static_segments).any():
            self._grid = _StaticGrid(segments)
        self.static_segments = segments

    def add_kinematic(
        self, name: str, vertices: Sequence[tuple[float, float]], position: Sequence[float]
    ) -> None:
        """Add a moving obstacle: a closed outline ``vertices`` in its body frame, at ``position``.

        A static shape of the same name (the graph's copy of the obstacle) is replaced: the
        kinematic body is the physical one from now on, and :meth:`set_world` leaves it alone.

        Example:
            >>> from semnav_env.semantics.model import WorldModel
            >>> w = WorldModel(source="empty", areas={}, interfaces={}, boundaries={},
            ...                objectives={}, events={})
            >>> phys = PhysicsWorld(w, ["a"], RobotParams(), Timing())
            >>> phys.add_kinematic("box", [(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2)], (3.0, 0.0))
            >>> phys.kinematic_segments().shape
            (3, 4)
        """
        if name in self._kinematic:
            raise ValueError(f"moving obstacle {name!r} already exists")
        if name in self._static:
            body, *segs = self._static.pop(name)
            self.space.remove(body, *segs)
            del self._who[body.id]
            del self._static_vertices[name]
            self._refresh_static_segments()
        body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        body.position = (float(position[0]), float(position[1]))
        self._who[body.id] = (-1, name, _KIND_OF_CT[CT_OBSTACLE])
        pts = [(float(x), float(y)) for x, y in vertices]
        local = [(*pts[i], *pts[(i + 1) % len(pts)]) for i in range(len(pts))]
        shapes: list[Any] = [body, *_boundary_shapes(body, local, CT_OBSTACLE)]
        self.space.add(*shapes)
        self._kinematic[name] = shapes
        self._kinematic_local[name] = np.array(local, dtype=float)

    def remove_kinematic(self, name: str) -> None:
        """Take a moving obstacle out of the space (unknown names are ignored)."""
        shapes = self._kinematic.pop(name, None)
        if shapes is None:
            return
        body, *segs = shapes
        self.space.remove(body, *segs)
        del self._who[body.id]
        del self._kinematic_local[name]
        self._kinematic_paths.pop(name, None)

    def set_kinematic_path(self, name: str, path: np.ndarray) -> None:
        """Where a moving obstacle is at each substep boundary of the next :meth:`step`.

        ``path`` is ``(physics_substeps + 1, 2)``; row 0 should be its current position (the
        body is put there first). Without a path the body stays where it is.
        """
        path = np.array(path, dtype=float)
        if path.shape != (self.timing.physics_substeps + 1, 2):
            raise ValueError(
                f"path of {name!r} must have shape "
                f"({self.timing.physics_substeps + 1}, 2), got {path.shape}"
            )
        body = self._kinematic[name][0]
        body.position = tuple(path[0])
        self._kinematic_paths[name] = path

    def kinematic_position(self, name: str) -> tuple[float, float]:
        """The current position of a moving obstacle's body frame."""
        p = self._kinematic[name][0].position
        return (p.x, p.y)

    def kinematic_segments(self) -> np.ndarray:
        """``(m, 4)`` world-frame segments of every moving obstacle (bodies do not rotate)."""
        rows = []
        for name, local in self._kinematic_local.items():
            x, y = self.kinematic_position(name)
            rows.append(local + np.array([x, y, x, y]))
        return np.vstack(rows) if rows else np.zeros((0, 4))

    def _refresh_static_segments(self) -> None:
        names = sorted(self._static_vertices)
        rows = [
            s
            for n in names
            for s in boundary_segments(
                Boundary(
                    name=n,
                    kind=self._static_vertices[n][2],
                    vertices=self._static_vertices[n][0],
                    closed=self._static_vertices[n][1],
                )
            )
        ]
        segments = np.array(rows, dtype=float).reshape(-1, 4)
        if segments.shape != self.static_segments.shape or (segments != self.static_segments).any():
            self._grid = _StaticGrid(segments)
        self.static_segments = segments

    # -- agents ---------------------------------------------------------------------------------

    def _make_agents(self) -> None:
        """Fresh agent bodies and shapes (not yet in the space)."""
        for body in self._bodies:
            del self._who[body.id]
        self._bodies, self._agent_shapes, self._owner = [], [], {}
        for i, name in enumerate(self.agent_names):
            body = pymunk.Body(1.0, math.inf)
            body.position = _PARK
            shape = pymunk.Circle(body, self.robot.footprint_radius_m)
            shape.collision_type = CT_AGENT
            shape.friction = 0.0
            shape.elasticity = 0.0
            self._bodies.append(body)
            self._agent_shapes.append(shape)
            self._owner[shape] = ("agent", name, i)
            self._who[body.id] = (i, name, "agent")
        self._agent_addr = np.array(
            [chipmunk.body_address(b) for b in self._bodies], dtype=np.int64
        )

    def reset(self, states: np.ndarray) -> None:
        """Place every agent at ``states`` (``(n, 4)``) and make all of them active.

        The agents get fresh pymunk bodies: a used body keeps chipmunk's bias velocity (its
        push-out of the last penetration) and its cached contacts, which would leak into the
        next episode's first substep and break bit-for-bit seeding across resets.
        """
        self.states = np.array(states, dtype=float).reshape(len(self.agent_names), 4)
        for i in list(self._active_list):
            self.remove_agent(i)
        self._make_agents()
        for i, body in enumerate(self._bodies):
            body.position = (self.states[i, 0], self.states[i, 1])
            body.velocity = (0.0, 0.0)
            self.space.add(body, self._agent_shapes[i])
            self.active[i] = True
        self._touching[0] = 0
        self._active_list = list(range(len(self._bodies)))

    def remove_agent(self, i: int) -> None:
        """Take a finished agent out of the space (it no longer blocks or collides)."""
        if self.active[i]:
            self.space.remove(self._bodies[i], self._agent_shapes[i])
            self._bodies[i].position = _PARK
            self.active[i] = False
            self._active_list.remove(i)

    # -- stepping -------------------------------------------------------------------------------

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._touching[0] += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._touching[0] -= 1

    def _contacts_from_buffer(self) -> list[Contact]:
        """The deepest contact of each touching pair over the buffered substeps."""
        nearest = self._arbiters.nearest_pairs()
        if not nearest:
            return []
        who = self._who
        rows = []
        for id_a, id_b, dist in nearest:
            depth = max(0.0, -dist)
            ia, name_a, kind_a = who[id_a]
            ib, name_b, kind_b = who[id_b]
            if ia >= 0:
                rows.append((ia, name_b, kind_b, depth))
            if ib >= 0:
                rows.append((ib, name_a, kind_a, depth))
        # By (agent, other): one body per name, so no two rows share both and sorting the
        # plain tuples gives that order without a key function.
        rows.sort()
        return [Contact(*row) for row in rows]

    def step(self, actions: np.ndarray, v_cap: np.ndarray) -> list[Contact]:
        """Advance one control period with ``actions`` (``(n, 2)``, within bounds) held.

        Inactive agents' rows are ignored. ``v_cap`` (``(n,)``) is each agent's speed cap
        (``v_max`` or its area's speed limit). Returns the contacts seen over the substeps.
        """
        active = self._active_list
        if not active:
            return []
        timing = self.timing
        dt = timing.substep_s
        rows = np.array(active)
        movers = self._agent_addr[rows]
        if self._kinematic:
            movers = np.append(
                movers, [chipmunk.body_address(shapes[0]) for shapes in self._kinematic.values()]
            )
        loop = self._substeps.get(len(movers))
        if loop is None:
            loop = self._substeps[len(movers)] = chipmunk.Substeps(
                self.space, self._arbiters, self._touching, timing, len(self._bodies), len(movers)
            )
        vel = loop.velocities
        v_end = _all_substep_velocities(
            self.states,
            actions,
            v_cap,
            rows,
            dt,
            timing.physics_substeps,
            self.robot.v_min_mps,
            vel,
        )
        # Moving obstacles: per-substep velocity = displacement along the given path over dt
        # (none without a path: they stand still).
        for j, name in enumerate(self._kinematic, start=len(rows)):
            path = self._kinematic_paths.get(name)
            vel[:, j] = 0.0 if path is None else np.diff(path, axis=0) / dt
        self._arbiters.clear()
        loop.run(movers, self.states, actions, rows, v_end)
        for name, path in self._kinematic_paths.items():
            body = self._kinematic[name][0]
            body.position = tuple(path[-1])  # exactly on the path (no drift over an episode)
            body.velocity = (0.0, 0.0)
        self._kinematic_paths = {}
        return self._contacts_from_buffer()

    # -- queries --------------------------------------------------------------------------------

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Range readings ``(n, k)`` to walls and obstacles (over each origin's cell's candidate
        segments; equal to :func:`ray_cast` over all of them)."""
        out = self._grid.ranges(origins, angles, max_range)
        if self._kinematic:
            out = np.minimum(out, ray_cast(origins, angles, self.kinematic_segments(), max_range))
        return out

    def ranges_pymunk(
        self, origin: Sequence[float], angles: Sequence[float], max_range: float
    ) -> np.ndarray:
        """Range readings of one origin with pymunk segment queries (reference for the tests)."""
        filt = pymunk.ShapeFilter(mask=pymunk.ShapeFilter.ALL_MASKS())
        out = []
        ox, oy = float(origin[0]), float(origin[1])
        for ang in angles:
            end = (ox + max_range * math.cos(ang), oy + max_range * math.sin(ang))
            hits = [
                h
                for h in self.space.segment_query((ox, oy), end, 0.0, filt)
                if h.shape not in self._owner  # agents' shapes are the owned ones
            ]
            out.append(min((h.alpha * max_range for h in hits), default=max_range))
        return np.array(out)
