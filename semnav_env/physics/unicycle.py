"""The robot's motion in closed form: the unicycle with the action held over a control step.

The env's substep loop gets each substep's commanded velocity from :func:`_substep_velocities`
(compiled); :func:`unicycle_rollout` and :func:`unicycle_step` are the same model for callers
(the tests check they agree).
"""

from __future__ import annotations

import cmath

import numpy as np

from semnav_env.physics.compiled import jit as _jit
from semnav_env.robot import RobotParams

_SMALL_OMEGA_T = 1e-3  # below this |omega t| [rad] the closed form switches to its Taylor series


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
        ...     np.array([[0.0, 0.5]]), np.array([2 * np.pi]), 0.0, np.array([1.0]))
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
