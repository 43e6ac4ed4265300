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
* Contacts: after every substep in which some pair touches (``begin``/``separate`` handlers keep
  the count, so free space costs nothing), one batch call appends all arbiters to a buffer; at the
  end of the control step each touching pair's deepest contact point over the substeps (pymunk's
  ``distance``, negative = penetration) becomes a :class:`Contact`. Collisions between control
  steps are therefore counted. After a substep with contacts, the part of the motion the contact
  solver removed (``(v_solved - v_commanded) * dt``) is taken back from the position: pymunk
  integrates positions before it solves contacts, and without this correction a robot driving
  into a wall would sink in by one substep's travel every substep.
* Speed: the substep loop calls chipmunk through cffi directly (``pymunk._chipmunk``; pymunk's
  property setters and ``Space.step`` wrapper cost about 3x the C call). Ray casting tests each
  agent only against its grid cell's candidate segments (:class:`_StaticGrid`), which gives the
  same numbers as casting against every segment. Agents get fresh bodies at each reset, so no
  chipmunk state (bias velocity, cached contacts) leaks from one episode into the next.
* Moving obstacles (issue 7) are *kinematic* bodies (:meth:`PhysicsWorld.add_kinematic`): their
  outline is a set of segments in the body frame; the owner gives each control step's path
  (positions at the substep boundaries, :meth:`PhysicsWorld.set_kinematic_path`) and every
  substep the body's velocity is that substep's displacement over ``dt``, so it follows the path
  exactly, pushes agents it runs into (infinite mass) and its contacts are recorded as kind
  ``"obstacle"``. Their segments stay out of the static grid (rebuilding it every step would
  cost more than the step); ray casts test them separately.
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
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymunk
import pymunk.batch

# The hot loop calls chipmunk through cffi directly: pymunk's property setters and Space.step
# wrapper cost 3x the C call, and the loop makes ~50 such calls per control step.
from pymunk._chipmunk import ffi, lib

from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import Boundary, BoundaryKind, WorldModel

# Collision types of pymunk shapes.
CT_AGENT = 1
CT_WALL = 2
CT_OBSTACLE = 3
_KIND_OF_CT = {CT_WALL: "wall", CT_OBSTACLE: "obstacle"}

_SMALL_OMEGA_T = 1e-3  # below this |omega t| [rad] the closed form switches to its Taylor series
_AF = pymunk.batch.ArbiterFields
_ARB_FIELDS = _AF.BODY_A_ID | _AF.BODY_B_ID | _AF.CONTACT_COUNT | _AF.DISTANCE_1 | _AF.DISTANCE_2
_ARB_LAYOUT = pymunk.batch.get_arbiter_layout(_ARB_FIELDS)
# Offsets into one arbiter's records, queried (pymunk's packing order is not part of its API).
_ARB_INT_STRIDE = _ARB_LAYOUT.int_stride
_ARB_FLOAT_STRIDE = _ARB_LAYOUT.float_stride
_ARB_A = _ARB_LAYOUT[_AF.BODY_A_ID][0]
_ARB_B = _ARB_LAYOUT[_AF.BODY_B_ID][0]
_ARB_N = _ARB_LAYOUT[_AF.CONTACT_COUNT][0]
_ARB_D1 = _ARB_LAYOUT[_AF.DISTANCE_1][0]
_ARB_D2 = _ARB_LAYOUT[_AF.DISTANCE_2][0]
_RAY_CELL_M = 0.5  # cell of the ray-casting candidate lists [m]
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
    out: list[tuple[float, float]] = []
    room = cap - v if a > 0.0 else v - v_min
    if a != 0.0 and abs(a) * (k * dt) < room - 1e-9:
        # v cannot saturate within the hold (the margin covers the rounding of the running
        # sum), so the general loop's saturation tests would all fail: skip them.
        ab, a_step = a * b_dt, a * dt
        append = out.append
        for _ in range(k):
            d = z * (v * a_dt + ab)
            v += a_step
            append((d.real / dt, d.imag / dt))
            z *= rot
        return out, v
    for _ in range(k):
        if (a > 0.0 and v >= cap) or (a < 0.0 and v <= v_min):
            a = 0.0  # saturated for the rest of the hold
        if a == 0.0:
            break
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
    else:
        return out, v
    # Constant speed for the remaining substeps: the same displacement, turned each time.
    c = v * a_dt + a * b_dt
    for _ in range(k - len(out)):
        d = z * c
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
    whose bounding box lies within ``max_range`` of it (padded to the largest such count).
    :meth:`PhysicsWorld.ranges` gets the same numbers faster from a precomputed grid.

    Args:
        origins: ``(n, 2)`` ray origins.
        angles: ``(n, k)`` world-frame ray angles, radians.
        segments: ``(m, 4)`` segments ``x0, y0, x1, y1``.
        max_range: Range returned when nothing is hit, metres.

    Returns:
        ``(n, k)`` distances in ``[0, max_range]``.

    Example:
        >>> import numpy as np
        >>> ray_cast(np.zeros((1, 2)), np.array([[0.0, math.pi]]),
        ...          np.array([[2.0, -1.0, 2.0, 1.0]]), 4.0).tolist()
        [[2.0, 4.0]]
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
    cols = _edge_columns(segments)
    # Rows past an agent's own count point at the NaN column, which never hits.
    order = np.where(np.take_along_axis(near, order, axis=1), order, segments.shape[0])
    return _cast(origins, angles, cols[:, order.T], max_range)


def _edge_columns(segments: np.ndarray) -> np.ndarray:
    """``(4, m + 1)`` rows ``x0, y0, x1 - x0, y1 - y0`` of the segments (edge form, computed
    once), plus a NaN column that stands for "no candidate" and never hits."""
    out = np.vstack((segments, np.full((1, 4), np.nan))).T.copy()
    out[2:4] -= out[0:2]
    return out


def _cast(origins: np.ndarray, angles: np.ndarray, seg: np.ndarray, max_range: float
          ) -> np.ndarray:
    """Distances ``(n, k)`` of rays ``angles`` from ``origins`` to per-origin candidate
    segments ``seg`` ``(4, M, n)`` in edge form (:func:`_edge_columns`); NaN ones never hit.

    Laid out ``(M, n * k)``, candidates by agent-ray, with every operand materialised
    contiguous: at a few thousand elements numpy's cost is per call and per broadcast inner
    loop, and the reduction over the candidates is then element-wise.
    """
    n, k = angles.shape
    q = np.empty((5, *seg.shape[1:]))  # qx, qy, ex, ey, q x e for each candidate and origin
    np.subtract(seg[0:2], origins.T[:, None, :], out=q[0:2])
    q[2:4] = seg[2:4]
    np.subtract(q[0] * q[3], q[1] * q[2], out=q[4])  # does not depend on the ray
    qx, qy, ex, ey, tn = np.repeat(q, k, axis=2)  # each agent's column once per ray
    dx, dy = np.cos(angles).ravel(), np.sin(angles).ravel()
    # In place where an operand is dead (the same operations, fewer temporaries).
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = dx * ey
        inv -= dy * ex
        np.divide(1.0, inv, out=inv)
        t = np.multiply(tn, inv, out=tn)  # along the ray
        u = qx * dy
        u -= np.multiply(qy, dx, out=qy)
        u *= inv  # along the segment
    # t >= 0 and 0 <= u <= 1 (min() keeps a NaN, so NaN rows and parallel rays never hit).
    hit = np.minimum(t, u, out=qx) >= 0.0
    hit &= u <= 1.0
    np.putmask(t, ~hit, max_range)
    return np.minimum(t.min(axis=0), max_range).reshape(n, k)


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances ``(n, m)`` from ``(n, 2)`` points to ``(m, 4)`` segments."""
    a = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - a
    p = points[:, None, :]
    ee = np.maximum((e * e).sum(-1), 1e-18)
    u = np.clip(((p - a) * e).sum(-1) / ee, 0.0, 1.0)
    d = p - (a + u[..., None] * e)
    return np.sqrt((d * d).sum(-1))


def _grid_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """:func:`point_segment_distance` for many points: a loop over the segments keeps the
    temporaries at one column (10x faster than broadcasting the full ``(n, m, 2)`` block)."""
    out = np.empty((points.shape[0], segments.shape[0]))
    px, py = points[:, 0], points[:, 1]
    for j, (x0, y0, x1, y1) in enumerate(segments.tolist()):
        ex, ey = x1 - x0, y1 - y0
        wx, wy = px - x0, py - y0
        u = np.clip((wx * ex + wy * ey) / max(ex * ex + ey * ey, 1e-18), 0.0, 1.0)
        out[:, j] = np.hypot(wx - u * ex, wy - u * ey)
    return out


class _StaticGrid:
    """Ray-casting lookup tables over the static segments, rebuilt when the geometry changes.

    Per ray range (built on first use, ~25 ms), the candidate segments of each grid cell: those
    within the range plus the cell's half-diagonal of its centre -- a superset of what any ray
    from the cell can hit within range, so the ranges equal those cast against every segment.
    """

    def __init__(self, segments: np.ndarray) -> None:
        self.segments = segments
        self._edges = _edge_columns(segments)
        self._rays: dict[float, tuple] = {}
        if segments.shape[0] == 0:
            self._bbox = None
            return
        xs, ys = segments[:, 0::2], segments[:, 1::2]
        self._bbox = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
    def _cells(self, h: float, pad: float) -> tuple[float, float, int, int, np.ndarray]:
        xmin, ymin, xmax, ymax = self._bbox
        x0, y0 = xmin - pad, ymin - pad
        nx = math.ceil((xmax + pad - x0) / h) + 1
        ny = math.ceil((ymax + pad - y0) / h) + 1
        cx = x0 + (np.arange(nx) + 0.5) * h
        cy = y0 + (np.arange(ny) + 0.5) * h
        gx, gy = np.meshgrid(cx, cy, indexing="ij")
        return x0, y0, nx, ny, np.column_stack((gx.ravel(), gy.ravel()))

    def _ray_table(self, max_range: float) -> tuple:
        table = self._rays.get(max_range)
        if table is None:
            h = _RAY_CELL_M
            x0, y0, nx, ny, centres = self._cells(h, max_range)
            reach = max_range + h * math.sqrt(0.5) + 1e-9
            near = _grid_distances(centres, self.segments) <= reach
            counts = near.sum(axis=1)
            m = self.segments.shape[0]
            # Candidates first (in segment order), then the NaN column; one extra empty cell
            # stands for every origin outside the grid (nothing within range there).
            order = np.argsort(~near, axis=1, kind="stable")[:, : max(1, int(counts.max()))]
            cols = np.arange(order.shape[1])[None, :]
            order = np.where(cols < counts[:, None], order, m)
            # Stored (candidate, cell): a query gathers the (M, n) block _cast works on.
            order = np.vstack((order, np.full((1, order.shape[1]), m))).T.copy()
            counts = np.append(counts, 0)
            table = (x0, y0, nx, ny, order, counts.tolist())
            self._rays[max_range] = table
        return table

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Same as :func:`ray_cast` against all segments, over each origin's cell list."""
        n, k = angles.shape
        if self._bbox is None or n == 0:
            return np.full((n, k), max_range)
        x0, y0, nx, ny, order, counts = self._ray_table(max_range)
        h = _RAY_CELL_M
        cells = []
        for x, y in origins.tolist():
            fx, fy = (x - x0) / h, (y - y0) / h
            inside = 0.0 <= fx < nx and 0.0 <= fy < ny
            cells.append(int(fx) * ny + int(fy) if inside else nx * ny)
        m = max(counts[c] for c in cells)
        if m == 0:
            return np.full((n, k), max_range)
        return _cast(origins, angles, self._edges[:, order[:m, cells]], max_range)


def _boundary_shapes(body: pymunk.Body, segments, collision_type: int) -> list[pymunk.Segment]:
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
        self._kinematic: dict[str, list] = {}  # name -> [kinematic body, *segments]
        self._kinematic_local: dict[str, np.ndarray] = {}  # name -> (m, 4) body-frame segments
        self._kinematic_paths: dict[str, list[tuple[float, float]]] = {}
        self._static: dict[str, list] = {}  # name -> [static body, *segments]
        self._static_vertices: dict[str, tuple] = {}
        self.static_segments = np.zeros((0, 4))
        self._grid = _StaticGrid(self.static_segments)
        self._n_touching = 0
        # chipmunk handles of the hot loop, and the arbiter buffer with its request prebuilt.
        self._space_ptr = self.space._space
        self._arb_buf = pymunk.batch.Buffer()
        self._arb_ints = self._arb_buf._int_arr
        self._arb_floats = self._arb_buf._float_arr
        self._arb_req = ffi.new("pmBatchedData *")
        self._arb_req.fields = _ARB_FIELDS.value
        self._arb_req.floatArray = self._arb_floats
        self._arb_req.intArray = self._arb_ints
        self._arb_iter = ffi.addressof(lib, "pmSpaceArbiterIteratorFuncBatched")
        self._active_list: list[int] = []
        for ct in (CT_AGENT, CT_WALL, CT_OBSTACLE):
            self.space.on_collision(
                CT_AGENT, ct, begin=self._on_begin, separate=self._on_separate
            )
        self.set_world(world)

    # -- geometry -------------------------------------------------------------------------------

    def set_world(self, world: WorldModel) -> None:
        """Rebuild the static shapes that changed (added, moved, removed) since the last call.

        Only physical boundaries (walls, obstacles) become shapes; the cached segment array and
        lookup grids used by ray casting, substep culling and start sampling are refreshed too.
        """
        wanted = {
            b.name: b for b in world.boundaries.values()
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
            segs: list = [body, *_boundary_shapes(body, boundary_segments(b), ct)]
            self.space.add(*segs)
            self._static[name] = segs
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
        shapes: list = [body, *_boundary_shapes(body, local, CT_OBSTACLE)]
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
        path = np.asarray(path, dtype=float)
        if path.shape != (self.timing.physics_substeps + 1, 2):
            raise ValueError(f"path of {name!r} must have shape "
                             f"({self.timing.physics_substeps + 1}, 2), got {path.shape}")
        body = self._kinematic[name][0]
        body.position = tuple(path[0])
        self._kinematic_paths[name] = [tuple(p) for p in path.tolist()]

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
            s for n in names
            for s in boundary_segments(Boundary(name=n, kind=self._static_vertices[n][2],
                                                vertices=self._static_vertices[n][0],
                                                closed=self._static_vertices[n][1]))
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
        self._body_ptrs = [b._body for b in self._bodies]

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
        self._n_touching = 0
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
        self._n_touching += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._n_touching -= 1

    def _contacts_from_buffer(self) -> list[Contact]:
        """The deepest contact of each touching pair over the buffered substeps."""
        ints_arr, flts_arr = self._arb_ints, self._arb_floats
        if ints_arr.num == 0:
            return []
        ints = ffi.unpack(ints_arr.arr, ints_arr.num)
        flts = ffi.unpack(flts_arr.arr, flts_arr.num)
        ints_arr.num = 0
        flts_arr.num = 0
        si, sf = _ARB_INT_STRIDE, _ARB_FLOAT_STRIDE
        nearest: dict[tuple[int, int], float] = {}  # body-id pair -> smallest distance
        for id_a, id_b, count, d1, d2 in zip(
            ints[_ARB_A::si], ints[_ARB_B::si], ints[_ARB_N::si], flts[_ARB_D1::sf],
            flts[_ARB_D2::sf], strict=True,
        ):
            if count:  # cached arbiters of pairs that separated have no contact points
                dist = d2 if count != 1 and d2 < d1 else d1  # min(d1, d2) of the points
                key = (id_a, id_b) if id_a < id_b else (id_b, id_a)
                old = nearest.get(key)
                if old is None or dist < old:
                    nearest[key] = dist
        who = self._who
        rows = []
        for (id_a, id_b), dist in nearest.items():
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
        k_sub = timing.physics_substeps
        period = timing.control_period_s
        v_min = self.robot.v_min_mps
        rows = self.states.tolist()
        act = actions.tolist()
        caps = v_cap.tolist()
        ptrs = self._body_ptrs
        moving = []
        v_end = []
        for i in active:
            _, _, th, v = rows[i]
            a, om = act[i]
            vel, ve = _substep_velocities(v, th, a, om, dt, k_sub, v_min, caps[i])
            moving.append((ptrs[i], vel))
            v_end.append(ve)
        set_vel, get_vel = lib.cpBodySetVelocity, lib.cpBodyGetVelocity
        set_pos, get_pos = lib.cpBodySetPosition, lib.cpBodyGetPosition
        space_ptr = self._space_ptr
        space_step = lib.cpSpaceStep
        collect, arb_iter, arb_req = lib.cpSpaceEachCachedArbiter, self._arb_iter, self._arb_req
        self._arb_ints.num = 0
        self._arb_floats.num = 0
        # Moving obstacles: per-substep velocity = displacement along the given path over dt.
        kin = []
        for name, path in self._kinematic_paths.items():
            vel = [((x1 - x0) / dt, (y1 - y0) / dt)
                   for (x0, y0), (x1, y1) in itertools.pairwise(path)]
            kin.append((self._kinematic[name][0]._body, vel))
        moving_all = moving + kin
        for k in range(k_sub):
            for ptr, vel in moving_all:
                set_vel(ptr, vel[k])
            space_step(space_ptr, dt)
            # begin/separate keep a count of touching pairs, so free space costs no Python work.
            if self._n_touching > 0:
                # This substep's arbiters into the buffer (one C call; parsed once per step).
                collect(space_ptr, arb_iter, arb_req)
                # Take back the motion the contact solver removed (see module docstring). For
                # an agent without contact the solved velocity is the commanded one exactly
                # (no damping, gravity or forces), so this finds the touched ones.
                for ptr, vel in moving:
                    cvx, cvy = vel[k]
                    bv = get_vel(ptr)
                    if bv.x != cvx or bv.y != cvy:
                        bp = get_pos(ptr)
                        set_pos(ptr, (bp.x + (bv.x - cvx) * dt, bp.y + (bv.y - cvy) * dt))
        for name, path in self._kinematic_paths.items():
            body = self._kinematic[name][0]
            body.position = path[-1]  # exactly on the path (no float drift over an episode)
            body.velocity = (0.0, 0.0)
        self._kinematic_paths = {}
        # New states in plain Python (Python's float % is numpy's mod: the same wrapped theta).
        new = []
        for i, (ptr, _), ve in zip(active, moving, v_end, strict=True):
            p = get_pos(ptr)
            th = rows[i][2] + act[i][1] * period
            new.append((p.x, p.y, (th + math.pi) % (2.0 * math.pi) - math.pi, ve))
        self.states[active] = new
        return self._contacts_from_buffer()

    # -- queries --------------------------------------------------------------------------------

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Range readings ``(n, k)`` to walls and obstacles (numpy, over each origin's cell's
        candidate segments; equal to :func:`ray_cast` over all of them)."""
        out = self._grid.ranges(origins, angles, max_range)
        if self._kinematic:
            out = np.minimum(out, ray_cast(origins, angles, self.kinematic_segments(), max_range))
        return out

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
