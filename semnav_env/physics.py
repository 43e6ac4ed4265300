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
* Speed: the per-step numeric work is compiled with numba (cached on disk; no fastmath, so the
  same IEEE operations as plain Python and the same numbers, bit for bit): the closed-form
  substep velocities, ray casting, the observation rows, and the whole substep loop, which
  calls chipmunk's C functions by address (:func:`_c_call`): ``cpSpaceStep`` and
  ``pymunk.batch``'s per-body record functions, which set or read a body's velocity and
  position through a buffer. So a substep costs no Python work, and static bodies are never
  visited. Ray casting tests each agent only against its grid cell's candidate segments
  (:class:`_StaticGrid`), which gives the same numbers as casting against every segment.
  Agents get fresh bodies at each reset, so no chipmunk state (bias velocity, cached contacts)
  leaks from one episode into the next.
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
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
import pymunk
import pymunk.batch
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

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
_BF = pymunk.batch.BodyFields
# The state records the substep loop reads and writes back are x, y, vx, vy.
assert pymunk.batch.get_body_layout(_BF.POSITION | _BF.VELOCITY).fields == {
    _BF.POSITION: (0, 2),
    _BF.VELOCITY: (2, 2),
}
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


# The per-step numeric kernels are compiled (numba; cached on disk, so only the first run of a
# fresh checkout pays the compile). No fastmath: the IEEE operations are the ones plain Python
# and numpy do, so results are the same bit for bit. error_model="numpy": a float division by
# zero gives inf/NaN as in numpy (ray casting relies on it) instead of raising.
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _ab_scalar(om: float, t: float) -> tuple[complex, complex]:
    """Scalar :func:`_ab` (the same complex operations as CPython's cmath)."""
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


@_jit
def _substep_velocities(
    v0: float,
    th0: float,
    a: float,
    om: float,
    dt: float,
    k: int,
    v_min: float,
    cap: float,
    out: np.ndarray,
) -> float:
    """Closed-form displacement of each of ``k`` substeps divided by ``dt`` into ``out``
    (``(k, 2)``); returns the final v.

    Same model as :func:`unicycle_rollout` (tests check they agree), written as a complex
    recurrence ``d_k = e^{i theta_k} (v_k A + a B)``.
    """
    # min(max(v0, v_min), cap) as Python evaluates it (keeps the first of equal values).
    v = v_min if v_min > v0 else v0
    v = cap if cap < v else v
    a_dt, b_dt = _ab_scalar(om, dt)
    z = cmath.exp(1j * th0)
    rot = cmath.exp(1j * om * dt)
    room = cap - v if a > 0.0 else v - v_min
    if a != 0.0 and abs(a) * (k * dt) < room - 1e-9:
        # v cannot saturate within the hold (the margin covers the rounding of the running
        # sum), so the general loop's saturation tests would all fail: skip them.
        ab, a_step = a * b_dt, a * dt
        for s in range(k):
            d = z * (v * a_dt + ab)
            v += a_step
            out[s, 0] = d.real / dt
            out[s, 1] = d.imag / dt
            z *= rot
        return v
    done = 0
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
        out[done, 0] = d.real / dt
        out[done, 1] = d.imag / dt
        done += 1
        z *= rot
    # Constant speed for the remaining substeps: the same displacement, turned each time.
    c = v * a_dt + a * b_dt
    for s in range(done, k):
        d = z * c
        out[s, 0] = d.real / dt
        out[s, 1] = d.imag / dt
        z *= rot
    return v


@_jit
def _all_substep_velocities(
    states: np.ndarray,
    actions: np.ndarray,
    caps: np.ndarray,
    rows: np.ndarray,
    dt: float,
    k: int,
    v_min: float,
    out: np.ndarray,
) -> np.ndarray:
    """:func:`_substep_velocities` of the agents ``rows`` into ``out[:, r]`` (``out`` is
    ``(k, movers, 2)``, the batched velocity buffer); returns their final v's."""
    v_end = np.empty(rows.shape[0])
    vel = np.empty((k, 2))
    for r in range(rows.shape[0]):
        i = rows[r]
        v_end[r] = _substep_velocities(
            states[i, 3], states[i, 2], actions[i, 0], actions[i, 1], dt, k, v_min, caps[i], vel
        )
        # Element loops, not slice assignments: numba compiles those many times slower.
        for j in range(k):
            out[j, r, 0] = vel[j, 0]
            out[j, r, 1] = vel[j, 1]
    return v_end


def _address(cdata: ffi.CData) -> int:
    """A C pointer as a Python int (what the compiled loop is given)."""
    return int(ffi.cast("intptr_t", cdata))


# _c_call passes pointers as 64-bit integers (numba's type of a Python int).
assert ffi.sizeof("void *") == 8, "semnav_env.physics needs a 64-bit platform"


# The C functions the substep loop calls, by address: cpSpaceStep(space, dt),
# cpSpaceEachCachedArbiter(space, func, data), and pymunk.batch's per-body functions
# func(body, data), which read (set) or append (get) one float record of the requested fields
# at the request's count. Passed as arguments (not globals), so that the compiled loop stays
# cacheable.
_C_FUNCS = tuple(
    _address(ffi.addressof(lib, name))
    for name in (
        "cpSpaceStep",
        "cpSpaceEachCachedArbiter",
        "pmSpaceArbiterIteratorFuncBatched",
        "pmSpaceBodySetIteratorFuncBatched",
        "pmSpaceBodyGetIteratorFuncBatched",
    )
)


@intrinsic
def _c_call(typingctx, fn, args):
    """``fn(*args)`` for the C function at address ``fn`` returning void; the ``args`` tuple
    holds pointers as integers (passed alike on 64-bit ABIs) and doubles."""
    if not isinstance(fn, types.Integer) or not isinstance(args, types.BaseTuple):
        return None

    def codegen(context, builder, signature, llargs):
        vals = [builder.extract_value(llargs[1], i) for i in range(len(args))]
        fnty = ir.FunctionType(ir.VoidType(), [v.type for v in vals])
        builder.call(builder.inttoptr(llargs[0], fnty.as_pointer()), vals)
        return context.get_dummy_value()

    return types.void(fn, args), codegen


@_jit
def _run_substeps(
    funcs: tuple,
    reqs: tuple,
    movers: np.ndarray,
    dt: float,
    vel: np.ndarray,
    vel_count: np.ndarray,
    bodies: np.ndarray,
    body_count: np.ndarray,
    touching: np.ndarray,
    states: np.ndarray,
    actions: np.ndarray,
    rows: np.ndarray,
    v_end: np.ndarray,
    period: float,
) -> None:
    """The substeps of one control step, then the agents' new states.

    ``movers`` are the chipmunk bodies (addresses) that move: the agents ``rows``, then the
    moving obstacles. Each substep they get their commanded velocities ``vel[k]`` and chipmunk
    steps; if some pair touches (``touching[0]``, counted by the begin/separate handlers, so
    free space costs nothing), the substep's arbiters go into the arbiter buffer, and an agent
    whose solved velocity is not the commanded one (for an agent without contact it is, exactly:
    no damping, gravity or forces) gets back the motion the contact solver removed,
    ``(v_solved - v_commanded) * dt`` (see the module docstring). ``bodies`` receives agents'
    ``x, y, vx, vy`` records; ``vel_count``/``body_count`` view the batch arrays' record
    counters. Then the agents get ``x, y`` from their bodies, the heading turned by the
    commanded omega (wrapped into [-pi, pi) with Python's float %) and ``v_end``.
    """
    step, each_arbiter, arb_iter, set_body, get_body = funcs
    space, vel_req, body_req, arb_req = reqs
    n, m = rows.shape[0], movers.shape[0]
    for k in range(vel.shape[0]):
        vel_count[0] = k * m * 2  # the setter reads on from here: vel[k]
        for b in range(m):
            _c_call(set_body, (movers[b], vel_req))
        _c_call(step, (space, dt))
        if touching[0] > 0:
            _c_call(each_arbiter, (space, arb_iter, arb_req))
            body_count[0] = 0
            for r in range(n):
                _c_call(get_body, (movers[r], body_req))
            for r in range(n):
                vx, vy = bodies[r, 2], bodies[r, 3]
                cx, cy = vel[k, r, 0], vel[k, r, 1]
                if vx != cx or vy != cy:
                    bodies[r, 0] += (vx - cx) * dt
                    bodies[r, 1] += (vy - cy) * dt
                    body_count[0] = 4 * r  # its record back: the new position, the same v
                    _c_call(set_body, (movers[r], body_req))
    body_count[0] = 0
    for r in range(n):
        _c_call(get_body, (movers[r], body_req))
        i = rows[r]
        th = states[i, 2] + actions[i, 1] * period
        states[i, 0] = bodies[r, 0]
        states[i, 1] = bodies[r, 1]
        states[i, 2] = (th + math.pi) % (2.0 * math.pi) - math.pi
        states[i, 3] = v_end[r]


@_jit
def _nearest_pairs(
    ints: np.ndarray,
    flts: np.ndarray,
    si: int,
    sf: int,
    o_a: int,
    o_b: int,
    o_n: int,
    o_d1: int,
    o_d2: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each touching body pair of the buffered arbiter records (``si``/``sf`` values a record,
    fields at the ``o_*`` offsets) with its smallest contact distance, in order of first
    appearance: ``(id_lo, id_hi, distance)``."""
    n = ints.shape[0] // si
    lo, hi, dist = np.empty(n, ints.dtype), np.empty(n, ints.dtype), np.empty(n)
    q = 0
    for r in range(n):
        count = ints[r * si + o_n]
        if count == 0:  # cached arbiters of pairs that separated have no contact points
            continue
        id_a, id_b = ints[r * si + o_a], ints[r * si + o_b]
        d1, d2 = flts[r * sf + o_d1], flts[r * sf + o_d2]
        d = d2 if count != 1 and d2 < d1 else d1  # min(d1, d2) of the points
        if id_b < id_a:
            id_a, id_b = id_b, id_a
        for p in range(q):
            if lo[p] == id_a and hi[p] == id_b:
                if d < dist[p]:
                    dist[p] = d
                break
        else:
            lo[q], hi[q], dist[q] = id_a, id_b, d
            q += 1
    return lo[:q], hi[:q], dist[:q]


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
        np.asarray(state, float)[None, :],
        act[None, :],
        np.array([dt]),
        robot.v_min_mps,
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
    """Ray casting of ``(n, k)`` rays against ``(m, 4)`` segments.

    Gives the same distances as pymunk's ``segment_query_first`` on zero-radius segments
    (tests check it) without ``n * k`` Python-level queries. :meth:`PhysicsWorld.ranges` gets
    the same numbers faster from a precomputed grid of candidate segments.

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
    m = segments.shape[0]
    # One "cell" whose candidates are all the segments, and every origin in it.
    return _cast(
        np.asarray(origins, float),
        np.asarray(angles, float),
        _edge_columns(segments),
        np.array([0, m], dtype=np.int64),
        np.arange(m, dtype=np.int32),
        np.zeros(len(origins), dtype=np.int64),
        float(max_range),
    )


def _edge_columns(segments: np.ndarray) -> np.ndarray:
    """``(4, m)`` rows ``x0, y0, x1 - x0, y1 - y0`` of the segments (edge form, computed
    once)."""
    out = np.array(segments, dtype=float).reshape(-1, 4).T.copy()
    out[2:4] -= out[0:2]
    return out


@_jit
def _cast(
    origins: np.ndarray,
    angles: np.ndarray,
    edges: np.ndarray,
    starts: np.ndarray,
    ids: np.ndarray,
    rows: np.ndarray,
    max_range: float,
) -> np.ndarray:
    """Distances ``(n, k)`` of rays ``angles`` from ``origins``; origin ``i`` tests the
    segments ``ids[starts[c]:starts[c + 1]]`` (columns of ``edges``, :func:`_edge_columns`) of
    its cell row ``c = rows[i]`` (compressed rows: only cells with candidates are stored).

    A hit needs ``t >= 0`` along the ray and ``0 <= u <= 1`` along the segment; NaN (parallel
    rays, 0/0) fails every comparison, so it never hits.
    """
    n, k = angles.shape
    out = np.empty((n, k))
    for i in range(n):
        ox, oy = origins[i, 0], origins[i, 1]
        c = rows[i]
        lo, hi = starts[c], starts[c + 1]
        for r in range(k):
            dx, dy = math.cos(angles[i, r]), math.sin(angles[i, r])
            best = max_range
            for j in range(lo, hi):
                s = ids[j]
                qx, qy = edges[0, s] - ox, edges[1, s] - oy
                ex, ey = edges[2, s], edges[3, s]
                inv = 1.0 / (dx * ey - dy * ex)
                t = (qx * ey - qy * ex) * inv  # along the ray
                u = (qx * dy - qy * dx) * inv  # along the segment
                if t >= 0.0 and u >= 0.0 and u <= 1.0 and t < best:
                    best = t
            out[i, r] = best
    return out


@_jit
def _grid_rows(
    origins: np.ndarray, x0: float, y0: float, h: float, nx: int, ny: int, keys: np.ndarray
) -> np.ndarray:
    """The stored row of each origin's grid cell (binary search of its key ``ix * ny + iy``
    in the sorted ``keys``); ``len(keys)``, an empty row, outside the grid or for a cell that
    holds no candidate."""
    rows = np.empty(origins.shape[0], dtype=np.int64)
    empty = keys.shape[0]
    for i in range(origins.shape[0]):
        fx, fy = (origins[i, 0] - x0) / h, (origins[i, 1] - y0) / h
        rows[i] = empty
        if 0.0 <= fx < nx and 0.0 <= fy < ny:
            key = int(fx) * ny + int(fy)
            c = np.searchsorted(keys, key)
            if c < empty and keys[c] == key:
                rows[i] = c
    return rows


@_jit
def _near_pairs(
    segments: np.ndarray,
    x0: float,
    y0: float,
    h: float,
    nx: int,
    ny: int,
    reach: float,
    keys: np.ndarray,
    ids: np.ndarray,
    fill: bool,
) -> int:
    """The (cell key, segment) pairs of every cell whose centre is within ``reach`` of a
    segment, segment by segment; counts them, and with ``fill`` writes them to ``keys``/``ids``.

    Each segment only visits the cells of its bounding box grown by ``reach`` (rounded out
    by a cell), so the work and the output follow the segments' length, not the map's extent.
    The distance is :func:`_grid_distances`'s, operation for operation.
    """
    q = 0
    for s in range(segments.shape[0]):
        ax, ay, bx, by = segments[s, 0], segments[s, 1], segments[s, 2], segments[s, 3]
        ex, ey = bx - ax, by - ay
        ee = max(ex * ex + ey * ey, 1e-18)
        i0 = max(0, math.floor((min(ax, bx) - reach - x0) / h - 0.5))
        i1 = min(nx - 1, math.ceil((max(ax, bx) + reach - x0) / h - 0.5))
        j0 = max(0, math.floor((min(ay, by) - reach - y0) / h - 0.5))
        j1 = min(ny - 1, math.ceil((max(ay, by) + reach - y0) / h - 0.5))
        for i in range(i0, i1 + 1):
            cx = x0 + (i + 0.5) * h
            wx = cx - ax
            for j in range(j0, j1 + 1):
                wy = (y0 + (j + 0.5) * h) - ay
                u = min(max((wx * ex + wy * ey) / ee, 0.0), 1.0)
                if math.hypot(wx - u * ex, wy - u * ey) <= reach:
                    if fill:
                        keys[q] = i * ny + j
                        ids[q] = s
                    q += 1
    return q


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


# Largest grid index range a ray table may span (cells per axis): beyond it cell keys
# ``ix * ny + iy`` could overflow int64. Maps that large are rejected by the loader's extent
# check (MapError) long before this; the guard keeps the kernel's arithmetic defined.
_MAX_GRID_CELLS_PER_AXIS = 2**30


@dataclass(frozen=True)
class _RayTable:
    """Compressed candidate lists of one ray range: the sorted keys ``ix * ny + iy`` of the
    cells that hold any candidate, and per stored cell ``c`` its segments
    ``ids[starts[c]:starts[c + 1]]`` in segment order (one extra empty row at the end stands
    for every other cell and every origin outside the grid)."""

    x0: float
    y0: float
    nx: int
    ny: int
    keys: np.ndarray  # (cells,) int64, sorted
    starts: np.ndarray  # (cells + 2,) int64
    ids: np.ndarray  # (pairs,) int32

    @property
    def nbytes(self) -> int:
        """Memory held by the table's arrays."""
        return self.keys.nbytes + self.starts.nbytes + self.ids.nbytes


class _StaticGrid:
    """Ray-casting lookup tables over the static segments, rebuilt when the geometry changes.

    Per ray range (built on first use), the candidate segments of each grid cell: those within
    the range plus the cell's half-diagonal of its centre -- a superset of what any ray from
    the cell can hit within range, so the ranges equal those cast against every segment.

    Only cells with candidates are stored (:class:`_RayTable`, compressed rows found by binary
    search), and each segment visits only the cells near it. Memory and build time therefore
    grow with the walls' total length (about ``(L + 2 R) 2 R / h^2`` cells per segment of
    length ``L``, ray range ``R``), not with the area of their bounding box: the dense
    ``cells x segments`` table this replaces needed 25 GiB for a 30 x 30 warehouse.
    """

    def __init__(self, segments: np.ndarray) -> None:
        self.segments = segments
        self._edges = _edge_columns(segments)
        self._rays: dict[float, _RayTable] = {}
        if segments.shape[0] == 0:
            self._bbox = None
            return
        xs, ys = segments[:, 0::2], segments[:, 1::2]
        self._bbox = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))

    def _ray_table(self, max_range: float) -> _RayTable:
        table = self._rays.get(max_range)
        if table is None:
            table = self._rays[max_range] = self._build(max_range)
        return table

    def _build(self, max_range: float) -> _RayTable:
        h = _RAY_CELL_M
        # The grid of the bounding box padded by the range (origins farther out see nothing):
        # the same cells, and so the same cell of each origin, as the dense table had.
        xmin, ymin, xmax, ymax = self._bbox
        x0, y0 = xmin - max_range, ymin - max_range
        nx = math.ceil((xmax + max_range - x0) / h) + 1
        ny = math.ceil((ymax + max_range - y0) / h) + 1
        if max(nx, ny) > _MAX_GRID_CELLS_PER_AXIS:
            raise ValueError(
                f"walls span {max(xmax - xmin, ymax - ymin):.3g} m, too far for "
                f"the ray-casting grid (at most {_MAX_GRID_CELLS_PER_AXIS * h:.3g} m)"
            )
        reach = max_range + h * math.sqrt(0.5) + 1e-9
        segs = np.ascontiguousarray(self.segments, dtype=float)
        args = (segs, x0, y0, h, nx, ny, reach)
        count = _near_pairs(*args, np.empty(0, np.int64), np.empty(0, np.int32), False)
        keys = np.empty(count, dtype=np.int64)
        ids = np.empty(count, dtype=np.int32)
        _near_pairs(*args, keys, ids, True)
        # Pairs come segment by segment; a stable sort by cell keeps each cell's candidates in
        # segment order, the order the dense table tested them in (equal ranges either way).
        order = np.argsort(keys, kind="stable")
        keys, ids = keys[order], ids[order]
        del order
        first = np.flatnonzero(np.diff(keys)) + 1 if count else np.zeros(0, np.int64)
        starts = np.concatenate(([0], first, [count, count])).astype(np.int64)
        cells = keys[starts[:-2]] if count else np.zeros(0, np.int64)
        return _RayTable(x0, y0, nx, ny, np.ascontiguousarray(cells), starts, ids)

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Same as :func:`ray_cast` against all segments, over each origin's cell list."""
        n, k = angles.shape
        if self._bbox is None or n == 0:
            return np.full((n, k), max_range)
        tab = self._ray_table(max_range)
        rows = _grid_rows(origins, tab.x0, tab.y0, _RAY_CELL_M, tab.nx, tab.ny, tab.keys)
        return _cast(origins, angles, self._edges, tab.starts, tab.ids, rows, float(max_range))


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
        self._kinematic_paths: dict[str, np.ndarray] = {}  # name -> (substeps + 1, 2)
        self._static: dict[str, list] = {}  # name -> [static body, *segments]
        self._static_vertices: dict[str, tuple] = {}
        self.static_segments = np.zeros((0, 4))
        self._grid = _StaticGrid(self.static_segments)
        # Touching pairs (begin/separate handlers), read by the compiled substep loop.
        self._touching = np.zeros(1, dtype=np.int64)
        # chipmunk handles of the hot loop, and the arbiter buffer with its request prebuilt.
        self._space_addr = _address(self.space._space)
        self._arb_buf = pymunk.batch.Buffer()
        self._arb_ints = self._arb_buf._int_arr
        self._arb_floats = self._arb_buf._float_arr
        self._arb_req = ffi.new("pmBatchedData *")
        self._arb_req.fields = _ARB_FIELDS.value
        self._arb_req.floatArray = self._arb_floats
        self._arb_req.intArray = self._arb_ints
        self._arb_addr = _address(self._arb_req)
        self._active_list: list[int] = []
        self._io: dict[int, tuple] = {}  # _batched_io(movers), by number of moving bodies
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
        self._agent_addr = np.array([_address(b._body) for b in self._bodies], dtype=np.int64)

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

    def _batched_io(self, movers: int) -> tuple:
        """Buffers of the batched per-body calls for ``movers`` moving bodies: ``(velocities,
        velocity_count, velocity_request, states, state_count, state_request)``, requests as
        addresses, and the C objects they need alive.

        ``velocities`` ``(substeps, movers, 2)`` is read one record per call; ``states``
        ``(agents, 4)`` receives ``x, y, vx, vy`` records and is written back from. Both are
        numpy views of chipmunk arrays; the counts are views of their ``num, max`` fields.
        """
        keep = []  # the C objects must live as long as the views

        def c_array(fields: pymunk.batch.BodyFields, size: int) -> tuple:
            # chipmunk's own storage (the getter appends, and would realloc a borrowed numpy
            # buffer), with room to spare so that it never grows.
            arr = ffi.gc(lib.pmFloatArrayNew(size + 8), lib.pmFloatArrayFree)
            req = ffi.new("pmBatchedData *")
            req.fields = fields.value
            req.floatArray = arr
            req.intArray = self._arb_ints  # unused by these fields
            keep.extend((arr, req))
            data = np.frombuffer(ffi.buffer(arr.arr, size * ffi.sizeof("cpFloat")))
            count = np.frombuffer(ffi.buffer(arr, 2 * ffi.sizeof("int")), dtype=np.intc)
            return data, count, _address(req)

        k, n = self.timing.physics_substeps, len(self._bodies)
        vel, vel_count, vel_req = c_array(_BF.VELOCITY, k * movers * 2)
        states, state_count, state_req = c_array(_BF.POSITION | _BF.VELOCITY, n * 4)
        return (
            vel.reshape(k, movers, 2),
            vel_count,
            vel_req,
            states.reshape(n, 4),
            state_count,
            state_req,
            keep,
        )

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._touching[0] += 1

    def _on_separate(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        self._touching[0] -= 1

    def _contacts_from_buffer(self) -> list[Contact]:
        """The deepest contact of each touching pair over the buffered substeps."""
        ints_arr, flts_arr = self._arb_ints, self._arb_floats
        if ints_arr.num == 0:
            return []
        ints = np.frombuffer(
            ffi.buffer(ints_arr.arr, ints_arr.num * ffi.sizeof("uintptr_t")), dtype=np.uintp
        )
        flts = np.frombuffer(ffi.buffer(flts_arr.arr, flts_arr.num * ffi.sizeof("cpFloat")))
        pairs = _nearest_pairs(
            ints, flts, _ARB_INT_STRIDE, _ARB_FLOAT_STRIDE, _ARB_A, _ARB_B, _ARB_N, _ARB_D1, _ARB_D2
        )
        ints_arr.num = 0
        flts_arr.num = 0
        nearest = zip(*(x.tolist() for x in pairs), strict=True)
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
                movers, [_address(shapes[0]._body) for shapes in self._kinematic.values()]
            )
        io = self._io.get(len(movers))
        if io is None:
            io = self._io[len(movers)] = self._batched_io(len(movers))
        vel, vel_count, vel_req, bodies, body_count, body_req, _ = io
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
        self._arb_ints.num = 0
        self._arb_floats.num = 0
        _run_substeps(
            _C_FUNCS,
            (self._space_addr, vel_req, body_req, self._arb_addr),
            movers,
            dt,
            vel,
            vel_count,
            bodies,
            body_count,
            self._touching,
            self.states,
            actions,
            rows,
            v_end,
            timing.control_period_s,
        )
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
