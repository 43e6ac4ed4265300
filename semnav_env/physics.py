"""The pymunk world built from the world model: static boundaries, unicycle agents, contacts.

Method (DESIGN.md section 4):

* Walls and obstacles are static pymunk segments along each boundary's outline (a polygon ring
  or a polyline), so non-convex shapes need no decomposition. Virtual boundaries and interfaces
  are not physical: they are constraints for the controllers and events for the env.
* Agents are dynamic circles (radius ``RobotParams.footprint_radius_m``, infinite moment, zero
  friction and elasticity, zero gravity). Their unicycle state ``(x, y, theta, v)`` is integrated
  in closed form (:func:`unicycle_rollout`) over the control period with the action held
  constant; each substep the body's velocity is set to the closed-form displacement of that
  substep divided by the substep, so in free space the pymunk trajectory *is* the closed-form one.
* Contacts: a ``pre_solve`` handler records, every substep, each touching pair and its deepest
  contact point (pymunk's ``distance``, negative = penetration). Collisions between control steps
  are therefore counted. After a substep with contacts, the part of the motion the contact solver
  removed (``(v_solved - v_commanded) * dt``) is taken back from the position: pymunk integrates
  positions before it solves contacts, and without this correction a robot driving into a wall
  would sink in by one substep's travel every substep.
* The unicycle speed ``v`` is the robot's wheel-speed state: contacts stop the body but do not
  change ``v`` (a robot pushing a wall keeps commanding its speed), and the heading follows the
  commanded ``omega`` regardless of contacts.

Example:
    >>> import numpy as np
    >>> from semnav_env.physics import unicycle_rollout
    >>> p, th, v = unicycle_rollout(np.zeros((1, 4)), np.array([[0.5, 0.0]]),
    ...                             np.array([0.0, 1.0]), 0.0, np.array([1.0]))
    >>> round(float(p[0, -1, 0]), 6), round(float(v[0, -1]), 6)
    (0.25, 0.5)
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.batch

from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import Boundary, BoundaryKind, WorldModel

# Collision types of pymunk shapes.
CT_AGENT = 1
CT_WALL = 2
CT_OBSTACLE = 3
_KIND_OF_CT = {CT_WALL: "wall", CT_OBSTACLE: "obstacle"}

_SMALL_OMEGA_T = 1e-3  # below this |omega t| [rad] the closed form switches to its Taylor series
_AF = pymunk.batch.ArbiterFields
_ARB_FIELDS = (
    _AF.BODY_A_ID | _AF.BODY_B_ID | _AF.CONTACT_COUNT | _AF.POINT_A_1 | _AF.POINT_B_1
    | _AF.DISTANCE_1 | _AF.DISTANCE_2
)
_ARB_LAYOUT = pymunk.batch.get_arbiter_layout(_ARB_FIELDS)
# Offsets into one arbiter's records, queried (pymunk's packing order is not part of its API).
_ARB_INT_STRIDE = _ARB_LAYOUT.int_stride
_ARB_FLOAT_STRIDE = _ARB_LAYOUT.float_stride
_ARB_D1 = _ARB_LAYOUT[_AF.DISTANCE_1][0]
_ARB_D2 = _ARB_LAYOUT[_AF.DISTANCE_2][0]
_ARB_PA = _ARB_LAYOUT[_AF.POINT_A_1][0]
_ARB_PB = _ARB_LAYOUT[_AF.POINT_B_1][0]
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


def _ab(om: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``A = ∫_0^t e^{i om s} ds`` and ``B = ∫_0^t s e^{i om s} ds`` (complex, broadcast)."""
    small = np.abs(om * t) < _SMALL_OMEGA_T
    iw = 1j * np.where(small, 1.0, om)
    e = np.exp(iw * t)
    a_ex = (e - 1.0) / iw
    b_ex = (t * e - a_ex) / iw
    # Taylor series where the exact form cancels badly (error O((om t)^4) relative).
    wt = 1j * om * t
    a_se = t * (1.0 + wt / 2.0 + wt * wt / 6.0 + wt * wt * wt / 24.0)
    b_se = t * t * (0.5 + wt / 3.0 + wt * wt / 8.0 + wt * wt * wt / 30.0)
    return np.where(small, a_se, a_ex), np.where(small, b_se, b_ex)


def _ab_scalar(om: float, t: float) -> tuple[complex, complex]:
    """Scalar :func:`_ab` (cmath): per-substep constants without numpy's per-call overhead."""
    wt = 1j * om * t
    if abs(om * t) < _SMALL_OMEGA_T:
        return (
            t * (1.0 + wt / 2.0 + wt * wt / 6.0 + wt * wt * wt / 24.0),
            t * t * (0.5 + wt / 3.0 + wt * wt / 8.0 + wt * wt * wt / 30.0),
        )
    iw = 1j * om
    e = cmath.exp(wt)
    a_ex = (e - 1.0) / iw
    return a_ex, (t * e - a_ex) / iw


def _substep_velocities(
    v0: float, th0: float, a: float, om: float, dt: float, k: int, v_min: float, cap: float
) -> tuple[list[tuple[float, float]], float]:
    """Closed-form displacement of each of ``k`` substeps divided by ``dt``, and the final v.

    Same model as :func:`unicycle_rollout` (tests check they agree), written as a complex
    recurrence ``d_k = e^{i theta_k} (v_k A + a B)`` because for a handful of agents plain
    Python beats numpy's per-call overhead.
    """
    v = min(max(v0, v_min), cap)
    a_dt, b_dt = _ab_scalar(om, dt)
    z = cmath.exp(1j * th0)
    rot = cmath.exp(1j * om * dt)
    out = []
    for _ in range(k):
        if (a > 0.0 and v >= cap) or (a < 0.0 and v <= v_min):
            a = 0.0  # saturated for the rest of the hold
        v1 = v + a * dt
        if v_min <= v1 <= cap:
            d = z * (v * a_dt + a * b_dt)
            v = v1
        else:  # v saturates inside this substep, at ts
            bound = cap if a > 0.0 else v_min
            ts = (bound - v) / a
            a_s, b_s = _ab_scalar(om, ts)
            a_r, _ = _ab_scalar(om, dt - ts)
            d = z * (v * a_s + a * b_s + bound * cmath.exp(1j * om * ts) * a_r)
            v = bound
        out.append((d.real / dt, d.imag / dt))
        z *= rot
    return out, v


def unicycle_rollout(
    state: np.ndarray,
    action: np.ndarray,
    times: np.ndarray,
    v_min: float,
    v_cap: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed-form unicycle motion with the action held constant (zero-order hold).

    Model: ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = omega``, ``v' = a`` with
    ``v`` saturating at ``[v_min, v_cap]`` (the initial ``v`` is clipped into that interval
    first, which is how a lower speed limit takes effect at once). In complex form the position
    is ``x + i y = z0 + e^{i theta0} (v0 A(t) + a B(t))`` until ``v`` saturates at ``t_s``, then
    grows by ``v_s e^{i theta(t_s)} A(t - t_s)``.

    Args:
        state: ``(n, 4)`` array of ``x, y, theta, v``.
        action: ``(n, 2)`` array of ``a, omega`` (already within their bounds).
        times: ``(k,)`` non-decreasing times from the start of the hold, seconds.
        v_min: Lower speed bound, m/s.
        v_cap: ``(n,)`` upper speed bound per agent, m/s.

    Returns:
        ``(positions (n, k, 2), theta (n, k), v (n, k))`` at ``times``.

    Example:
        >>> import numpy as np
        >>> p, th, v = unicycle_rollout(np.array([[0.0, 0.0, 0.0, 1.0]]),
        ...     np.array([[0.0, 0.5]]), np.array([2 * math.pi]), 0.0, np.array([1.0]))
        >>> np.round(p[0, 0], 6).tolist()  # half a circle of radius 2
        [0.0, 4.0]
    """
    th0 = state[:, 2:3]
    cap = v_cap[:, None]
    v0 = np.clip(state[:, 3:4], v_min, cap)
    a, om = action[:, 0:1], action[:, 1:2]
    t = times[None, :]
    # Time at which v saturates (inf when it never does).
    with np.errstate(divide="ignore", invalid="ignore"):
        t_sat = np.where(a > 0.0, (cap - v0) / a, np.where(a < 0.0, (v_min - v0) / a, np.inf))
    t1 = np.minimum(t, np.maximum(t_sat, 0.0))
    a1, b1 = _ab(om, t1)
    a2, _ = _ab(om, t - t1)
    v_s = v0 + a * t1
    z = np.exp(1j * th0) * (v0 * a1 + a * b1 + v_s * np.exp(1j * om * t1) * a2)
    pos = np.stack((state[:, 0:1] + z.real, state[:, 1:2] + z.imag), axis=-1)
    return pos, th0 + om * t, np.clip(v_s, v_min, cap)


def unicycle_step(
    state: np.ndarray,
    action: np.ndarray,
    dt: float,
    robot: RobotParams | None = None,
    v_cap: float | None = None,
) -> np.ndarray:
    """One closed-form unicycle step of one agent, with the physics' clipping.

    The action is clipped to the bounds of ``robot``; ``v`` to ``[v_min, min(v_max, v_cap)]``.
    In free space one env control step equals ``unicycle_step(state, action, 0.25)``.

    Args:
        state: ``(4,)`` ``x, y, theta, v``.
        action: ``(2,)`` ``a, omega``.
        dt: Hold time, seconds.
        robot: Robot limits (Table I defaults).
        v_cap: Extra speed cap (an area's speed limit), m/s.

    Returns:
        The ``(4,)`` state after ``dt`` (theta not wrapped).

    Example:
        >>> import numpy as np
        >>> unicycle_step(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0]), 0.25).tolist()
        [0.25, 0.0, 0.0, 1.0]
    """
    robot = robot or RobotParams()
    cap = robot.v_max_mps if v_cap is None else min(robot.v_max_mps, v_cap)
    act = np.clip(np.asarray(action, float), robot.action_low, robot.action_high)
    p, th, v = unicycle_rollout(
        np.asarray(state, float)[None, :], act[None, :], np.array([dt]), robot.v_min_mps,
        np.array([cap]),
    )
    return np.array([p[0, 0, 0], p[0, 0, 1], th[0, 0], v[0, 0]])


def boundary_segments(boundary: Boundary) -> list[tuple[float, float, float, float]]:
    """The outline of a boundary as segments ``(x0, y0, x1, y1)`` (closed rings wrap around)."""
    pts = list(boundary.vertices)
    if boundary.closed and len(pts) > 2:
        pts.append(pts[0])
    return [(*pts[i], *pts[i + 1]) for i in range(len(pts) - 1)]


def ray_cast(
    origins: np.ndarray, angles: np.ndarray, segments: np.ndarray, max_range: float
) -> np.ndarray:
    """Vectorised ray casting of ``(n, k)`` rays against ``(m, 4)`` segments.

    Gives the same distances as pymunk's ``segment_query_first`` on zero-radius segments
    (tests check it) without ``n * k`` Python-level queries. Each agent only tests the segments
    whose bounding box lies within ``max_range`` of it (padded to the largest such count), which
    cuts the work several times on a warehouse-sized map.

    Args:
        origins: ``(n, 2)`` ray origins.
        angles: ``(n, k)`` world-frame ray angles, radians.
        segments: ``(m, 4)`` segments ``x0, y0, x1, y1``.
        max_range: Range returned when nothing is hit, metres.

    Returns:
        ``(n, k)`` distances in ``[0, max_range]``.
    """
    n, k = angles.shape
    if segments.shape[0] == 0 or n == 0:
        return np.full((n, k), max_range)
    lo = np.minimum(segments[:, 0:2], segments[:, 2:4])
    hi = np.maximum(segments[:, 0:2], segments[:, 2:4])
    gap = np.maximum(np.maximum(lo[None] - origins[:, None], origins[:, None] - hi[None]), 0.0)
    near = (gap * gap).sum(-1) <= max_range * max_range  # (n, m)
    m_near = int(near.sum(axis=1).max())
    if m_near == 0:
        return np.full((n, k), max_range)
    order = np.argsort(~near, axis=1, kind="stable")[:, :m_near]  # near segments first
    valid = np.take_along_axis(near, order, axis=1)[:, None, :]  # (n, 1, M)
    seg = segments[order]  # (n, M, 4)
    dx, dy = np.cos(angles)[:, :, None], np.sin(angles)[:, :, None]  # (n, k, 1)
    ax = seg[:, None, :, 0]
    ay = seg[:, None, :, 1]
    ex = seg[:, None, :, 2] - ax
    ey = seg[:, None, :, 3] - ay
    qx = ax - origins[:, 0, None, None]
    qy = ay - origins[:, 1, None, None]
    denom = dx * ey - dy * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / denom
        t = (qx * ey - qy * ex) * inv  # along the ray
        u = (qx * dy - qy * dx) * inv  # along the segment
    hit = valid & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    return np.minimum(np.where(hit, t, max_range).min(axis=2), max_range)


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances ``(n, m)`` from ``(n, 2)`` points to ``(m, 4)`` segments."""
    a = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - a
    p = points[:, None, :]
    ee = np.maximum((e * e).sum(-1), 1e-18)
    u = np.clip(((p - a) * e).sum(-1) / ee, 0.0, 1.0)
    d = p - (a + u[..., None] * e)
    return np.sqrt((d * d).sum(-1))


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
        self._substep_times = np.arange(timing.physics_substeps + 1) * timing.substep_s
        self._bodies: list[pymunk.Body] = []
        self._owner: dict[pymunk.Shape, tuple[str, str, int]] = {}  # shape -> (kind, name, idx)
        for i, name in enumerate(self.agent_names):
            body = pymunk.Body(1.0, math.inf)
            body.position = _PARK
            shape = pymunk.Circle(body, robot.footprint_radius_m)
            shape.collision_type = CT_AGENT
            shape.friction = 0.0
            shape.elasticity = 0.0
            self._bodies.append(body)
            self._owner[shape] = ("agent", name, i)
        self._agent_shapes = list(self._owner)
        self._static: dict[str, list] = {}  # name -> [static body, *segments]
        self._static_vertices: dict[str, tuple] = {}
        self.static_segments = np.zeros((0, 4))
        self._contacts: dict[tuple[int, str], tuple[str, float]] = {}
        self._n_touching = 0
        self._arb_buf = pymunk.batch.Buffer()
        self._agent_of_body = {b.id: i for i, b in enumerate(self._bodies)}
        self._boundary_of_body: dict[int, tuple[str, str]] = {}  # body id -> (kind, name)
        for ct in (CT_AGENT, CT_WALL, CT_OBSTACLE):
            self.space.on_collision(
                CT_AGENT, ct, begin=self._on_begin, separate=self._on_separate
            )
        self.set_world(world)

    # -- geometry -------------------------------------------------------------------------------

    def set_world(self, world: WorldModel) -> None:
        """Rebuild the static shapes that changed (added, moved, removed) since the last call.

        Only physical boundaries (walls, obstacles) become shapes; the cached segment array used
        by ray casting and start sampling is refreshed too.
        """
        wanted = {b.name: b for b in world.boundaries.values() if b.kind.physical}
        for name in list(self._static):
            b = wanted.get(name)
            if b is None or (b.vertices, b.closed, b.kind) != self._static_vertices[name]:
                body, *segs = self._static.pop(name)
                self.space.remove(body, *segs)
                del self._boundary_of_body[body.id]
                del self._static_vertices[name]
        for name in sorted(wanted):
            if name in self._static:
                continue
            b = wanted[name]
            ct = CT_WALL if b.kind is BoundaryKind.WALL else CT_OBSTACLE
            segs = []
            # One static body per boundary: contacts then name the boundary by body id.
            body = pymunk.Body(body_type=pymunk.Body.STATIC)
            self._boundary_of_body[body.id] = (_KIND_OF_CT[ct], name)
            segs: list = [body]
            for x0, y0, x1, y1 in boundary_segments(b):
                seg = pymunk.Segment(body, (x0, y0), (x1, y1), 0.0)
                seg.collision_type = ct
                seg.friction = 0.0
                seg.elasticity = 0.0
                segs.append(seg)
            self.space.add(*segs)
            self._static[name] = segs
            self._static_vertices[name] = (b.vertices, b.closed, b.kind)
        rows = [s for name in sorted(wanted) for s in boundary_segments(wanted[name])]
        self.static_segments = np.array(rows, dtype=float).reshape(-1, 4)

    # -- agents ---------------------------------------------------------------------------------

    def reset(self, states: np.ndarray) -> None:
        """Place every agent at ``states`` (``(n, 4)``) and make all of them active."""
        self.states = np.array(states, dtype=float).reshape(len(self.agent_names), 4)
        for i, body in enumerate(self._bodies):
            if not self.active[i]:
                self.space.add(body, self._agent_shapes[i])
                self.active[i] = True
            body.position = (self.states[i, 0], self.states[i, 1])
            body.velocity = (0.0, 0.0)
        for body in self._bodies:
            self.space.reindex_shapes_for_body(body)

    def remove_agent(self, i: int) -> None:
        """Take a finished agent out of the space (it no longer blocks or collides)."""
        if self.active[i]:
            self.space.remove(self._bodies[i], self._agent_shapes[i])
            self._bodies[i].position = _PARK
            self.active[i] = False

    # -- stepping -------------------------------------------------------------------------------

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._n_touching += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._n_touching -= 1

    def _read_contacts(self) -> set[int]:
        """Record this substep's contacts (one batch read of all arbiters); the agents touched."""
        buf = self._arb_buf
        buf.clear()
        pymunk.batch.get_space_arbiters(self.space, _ARB_FIELDS, buf)
        ints = memoryview(buf.int_buf()).cast("P").tolist()
        flts = memoryview(buf.float_buf()).cast("d").tolist()
        touched: set[int] = set()
        agent_of = self._agent_of_body
        for r in range(len(ints) // _ARB_INT_STRIDE):
            id_a, id_b, count = ints[r * _ARB_INT_STRIDE : (r + 1) * _ARB_INT_STRIDE]
            if count == 0:
                continue
            f = flts[r * _ARB_FLOAT_STRIDE : (r + 1) * _ARB_FLOAT_STRIDE]
            dist = f[_ARB_D1] if count == 1 else min(f[_ARB_D1], f[_ARB_D2])
            depth = max(0.0, -dist)
            owner = self._boundary_of_body.get(id_a) or self._boundary_of_body.get(id_b)
            if owner is not None:
                agent = agent_of[id_b if id_a in self._boundary_of_body else id_a]
                pairs = [(agent, owner[1], owner[0])]
            else:
                ia, ib = agent_of[id_a], agent_of[id_b]
                na, nb = self.agent_names[ia], self.agent_names[ib]
                pairs = [(ia, nb, "agent"), (ib, na, "agent")]
            for agent, other, kind in pairs:
                key = (agent, other)
                old = self._contacts.get(key)
                if old is None or depth > old[1]:
                    self._contacts[key] = (kind, depth)
                touched.add(agent)
        return touched

    def step(self, actions: np.ndarray, v_cap: np.ndarray) -> list[Contact]:
        """Advance one control period with ``actions`` (``(n, 2)``, within bounds) held.

        Inactive agents' rows are ignored. ``v_cap`` (``(n,)``) is each agent's speed cap
        (``v_max`` or its area's speed limit). Returns the contacts seen over the substeps.
        """
        idx = np.flatnonzero(self.active)
        self._contacts = {}
        if idx.size == 0:
            return []
        dt = self.timing.substep_s
        k_sub = self.timing.physics_substeps
        v_min = self.robot.v_min_mps
        idx_list = idx.tolist()
        vel = []
        v_end = []
        for i in idx_list:
            vi, ve = _substep_velocities(
                float(self.states[i, 3]), float(self.states[i, 2]), float(actions[i, 0]),
                float(actions[i, 1]), dt, k_sub, v_min, float(v_cap[i]),
            )
            vel.append(vi)
            v_end.append(ve)
        bodies = [self._bodies[i] for i in idx_list]
        slot = {i: j for j, i in enumerate(idx_list)}
        space_step = self.space.step
        for k in range(k_sub):
            for j, body in enumerate(bodies):
                body.velocity = vel[j][k]
            space_step(dt)
            # begin/separate keep a count of touching pairs, so free space costs no Python work.
            if self._n_touching > 0:
                for i in self._read_contacts():
                    # Take back the motion the contact solver removed (see module docstring).
                    j = slot[i]
                    body = bodies[j]
                    cvx, cvy = vel[j][k]
                    bvx, bvy = body.velocity
                    px, py = body.position
                    body.position = (px + (bvx - cvx) * dt, py + (bvy - cvy) * dt)
        self.states[idx, 0:2] = [tuple(b.position) for b in bodies]
        th = self.states[idx, 2] + actions[idx, 1] * self.timing.control_period_s
        self.states[idx, 2] = np.mod(th + math.pi, 2.0 * math.pi) - math.pi
        self.states[idx, 3] = v_end
        return [
            Contact(agent=i, other=other, kind=kind, depth_m=depth)
            for (i, other), (kind, depth) in sorted(self._contacts.items())
        ]

    # -- queries --------------------------------------------------------------------------------

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Range readings ``(n, k)`` to walls and obstacles (numpy, over the cached outline)."""
        return ray_cast(origins, angles, self.static_segments, max_range)

    def ranges_pymunk(self, origin: Sequence[float], angles: Sequence[float], max_range: float):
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
