"""The bridge to chipmunk, pymunk's C layer: every call into pymunk's private API is here.

Why: the env's substep loop is compiled (numba) and calls chipmunk's C functions by address
(:func:`_c_call`, an llvmlite intrinsic): ``cpSpaceStep`` and ``pymunk.batch``'s per-body
record functions. Through pymunk's Python API (property setters, ``Space.step``) the same loop
cost about 3x as much; it makes ~50 such calls per control step. That needs what pymunk does
not promise to keep: ``pymunk._chipmunk`` (cffi's ``ffi``/``lib``), ``Space._space``,
``Body._body``, ``pymunk.batch.Buffer``'s ``_int_arr``/``_float_arr``, the ``pm*`` batch
functions' names and record layouts. So pyproject pins pymunk's minor version (``>=7.4,<7.5``)
and a pymunk upgrade touches this file only: the rest of the physics package uses pymunk's
public API and the handles made here (addresses, buffers, :class:`Substeps`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
import pymunk
import pymunk.batch
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from pymunk._chipmunk import ffi, lib

from semnav_env.physics.compiled import jit as _jit

if TYPE_CHECKING:
    from semnav_env.robot import Timing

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
def _c_call(typingctx: Any, fn: Any, args: Any) -> Any:
    """``fn(*args)`` for the C function at address ``fn`` returning void; the ``args`` tuple
    holds pointers as integers (passed alike on 64-bit ABIs) and doubles."""
    if not isinstance(fn, types.Integer) or not isinstance(args, types.BaseTuple):
        return None

    def codegen(context: Any, builder: Any, signature: Any, llargs: Any) -> Any:
        vals = [builder.extract_value(llargs[1], i) for i in range(len(args))]
        fnty = ir.FunctionType(ir.VoidType(), [v.type for v in vals])
        builder.call(builder.inttoptr(llargs[0], fnty.as_pointer()), vals)
        return context.get_dummy_value()

    return types.void(fn, args), codegen


@_jit
def _run_substeps(
    funcs: tuple[int, ...],
    reqs: tuple[int, ...],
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
            _c_call(set_body, (movers[b], vel_req))  # type: ignore[call-arg]  # numba intrinsic
        _c_call(step, (space, dt))  # type: ignore[call-arg]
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
        _c_call(get_body, (movers[r], body_req))  # type: ignore[call-arg]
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


def space_address(space: pymunk.Space) -> int:
    """The address of a space's ``cpSpace``."""
    return _address(space._space)


def body_address(body: pymunk.Body) -> int:
    """The address of a body's ``cpBody``."""
    return _address(body._body)


class ArbiterBuffer:
    """The buffer the substep loop appends the touching pairs' arbiter records to.

    ``address`` is the prebuilt batch request (fields: both bodies' ids, the contact count and
    both points' distances) the compiled loop passes to ``cpSpaceEachCachedArbiter``.
    """

    def __init__(self) -> None:
        self._buf = pymunk.batch.Buffer()
        self.ints = self._buf._int_arr
        self.floats = self._buf._float_arr
        self._req = ffi.new("pmBatchedData *")
        self._req.fields = _ARB_FIELDS.value
        self._req.floatArray = self.floats
        self._req.intArray = self.ints
        self.address = _address(self._req)

    def clear(self) -> None:
        """Drop the buffered records."""
        self.ints.num = 0
        self.floats.num = 0

    def nearest_pairs(self) -> list[tuple[int, int, float]]:
        """Each touching body pair of the buffered records, ``(id_lo, id_hi, distance)`` with
        its smallest contact distance (negative: penetration), in order of first appearance;
        then the buffer is cleared."""
        ints_arr, flts_arr = self.ints, self.floats
        if ints_arr.num == 0:
            return []
        ints = np.frombuffer(
            ffi.buffer(ints_arr.arr, ints_arr.num * ffi.sizeof("uintptr_t")), dtype=np.uintp
        )
        flts = np.frombuffer(ffi.buffer(flts_arr.arr, flts_arr.num * ffi.sizeof("cpFloat")))
        pairs = _nearest_pairs(
            ints, flts, _ARB_INT_STRIDE, _ARB_FLOAT_STRIDE, _ARB_A, _ARB_B, _ARB_N, _ARB_D1, _ARB_D2
        )
        self.clear()
        return list(zip(*(x.tolist() for x in pairs), strict=True))


class Substeps:
    """The compiled substep loop (:func:`_run_substeps`) of one space for a fixed number of
    moving bodies, with its C buffers and batch requests made once.

    ``velocities`` ``(substeps, movers, 2)`` is where the caller writes the commanded
    velocities, read one record per call; the agents' ``x, y, vx, vy`` records go through a
    second buffer. Both are numpy views of chipmunk's own arrays (the getter appends, and would
    realloc a borrowed numpy buffer), with room to spare so that they never grow; the counts
    are views of their ``num, max`` fields.
    """

    def __init__(
        self,
        space: pymunk.Space,
        arbiters: ArbiterBuffer,
        touching: np.ndarray,
        timing: Timing,
        agents: int,
        movers: int,
    ) -> None:
        self._keep: list[Any] = []  # the C objects must live as long as the views
        substeps = timing.physics_substeps
        vel, self._vel_count, vel_req = self._c_array(_BF.VELOCITY, substeps * movers * 2, arbiters)
        bodies, self._body_count, body_req = self._c_array(
            _BF.POSITION | _BF.VELOCITY, agents * 4, arbiters
        )
        self.velocities = vel.reshape(substeps, movers, 2)
        self._bodies = bodies.reshape(agents, 4)
        self._reqs = (space_address(space), vel_req, body_req, arbiters.address)
        self._touching = touching
        self._dt, self._period = timing.substep_s, timing.control_period_s

    def _c_array(
        self, fields: pymunk.batch.BodyFields, size: int, arbiters: ArbiterBuffer
    ) -> tuple[np.ndarray, np.ndarray, int]:
        arr = ffi.gc(lib.pmFloatArrayNew(size + 8), lib.pmFloatArrayFree)
        req = ffi.new("pmBatchedData *")
        req.fields = fields.value
        req.floatArray = arr
        req.intArray = arbiters.ints  # unused by these fields
        self._keep.extend((arr, req))
        data = np.frombuffer(ffi.buffer(arr.arr, size * ffi.sizeof("cpFloat")))
        count = np.frombuffer(ffi.buffer(arr, 2 * ffi.sizeof("int")), dtype=np.intc)
        return data, count, _address(req)

    def run(
        self,
        movers: np.ndarray,
        states: np.ndarray,
        actions: np.ndarray,
        rows: np.ndarray,
        v_end: np.ndarray,
    ) -> None:
        """One control step's substeps with the commanded ``velocities``: ``movers`` the moving
        bodies' addresses (agents ``rows`` first); ``states`` rows get the new states."""
        _run_substeps(
            _C_FUNCS,
            self._reqs,
            movers,
            self._dt,
            self.velocities,
            self._vel_count,
            self._bodies,
            self._body_count,
            self._touching,
            states,
            actions,
            rows,
            v_end,
            self._period,
        )
