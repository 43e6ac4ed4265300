"""Prediction model of the MPC: the kinematic unicycle (paper, eq. (2)).

State ``x = (x, y, θ, v)``, input ``u = (a, ω)`` held constant over a step. The MPC uses RK4
(``rk4_step``, CasADi); :func:`unicycle_exact` is the closed-form solution the tests and the
sandbox simulator use, with the speed clipped to ``[v_min, v_max]`` as the env does.
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np


def wrap_angle(angle: Any) -> Any:
    """``angle`` (a float or an array) wrapped into ``[-pi, pi)``, as the env reports headings.

    Example:
        >>> round(wrap_angle(3.5 * np.pi), 6)
        -1.570796
    """
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def unicycle_rhs(x: ca.SX, u: ca.SX) -> ca.SX:
    """Continuous-time unicycle: ``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω, v̇ = a``."""
    return ca.vertcat(x[3] * ca.cos(x[2]), x[3] * ca.sin(x[2]), u[1], u[0])


def rk4_step(x: ca.SX, u: ca.SX, dt: float, substeps: int) -> ca.SX:
    """``f_i`` of eq. (2): one prediction step of length ``dt`` with ``substeps`` RK4 stages."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = unicycle_rhs(x, u)
        k2 = unicycle_rhs(x + h / 2 * k1, u)
        k3 = unicycle_rhs(x + h / 2 * k2, u)
        k4 = unicycle_rhs(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rk4_numpy(x: np.ndarray, u: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """Numpy twin of :func:`rk4_step` (rows of ``x (A, 4)``, ``u (A, 2)``), for rollouts."""

    def f(s: np.ndarray) -> np.ndarray:
        return np.stack(
            [s[:, 3] * np.cos(s[:, 2]), s[:, 3] * np.sin(s[:, 2]), u[:, 1], u[:, 0]], axis=1
        )

    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rk4_rollout(
    x0: np.ndarray,
    u: np.ndarray,
    dt: float,
    substeps: int,
    v_min: float | None = None,
    v_max: np.ndarray | None = None,
) -> np.ndarray:
    """States ``(A, N+1, 4)`` of inputs ``u (A, N, 2)`` from ``x0 (A, 4)`` by :func:`rk4_numpy`;
    with ``v_max (A, N)`` (and ``v_min``) the speed is held in its bounds after each step."""
    xs = np.empty((u.shape[0], u.shape[1] + 1, 4))
    xs[:, 0] = x0
    for k in range(u.shape[1]):
        xs[:, k + 1] = rk4_numpy(xs[:, k], u[:, k], dt, substeps)
        if v_max is not None:
            xs[:, k + 1, 3] = np.clip(xs[:, k + 1, 3], v_min, v_max[:, k])
    return xs


def _exact_no_clip(s: np.ndarray, a: float, w: float, t: float) -> np.ndarray:
    x, y, th, v = s
    v1, th1 = v + a * t, th + w * t
    if abs(w) > 1e-3:
        # ∫ (v + a τ) cos(θ + ω τ) dτ by parts: elementary, exact.
        dx = (v1 * np.sin(th1) - v * np.sin(th)) / w + a * (np.cos(th1) - np.cos(th)) / w**2
        dy = (-v1 * np.cos(th1) + v * np.cos(th)) / w + a * (np.sin(th1) - np.sin(th)) / w**2
    else:
        # Tiny ω: the closed form cancels badly; a 64-point Gauss-Legendre rule is exact to
        # machine precision for these smooth integrands over a control period.
        nodes, weights = np.polynomial.legendre.leggauss(64)
        tau = 0.5 * t * (nodes + 1.0)
        vel = v + a * tau
        ang = th + w * tau
        dx = 0.5 * t * np.sum(weights * vel * np.cos(ang))
        dy = 0.5 * t * np.sum(weights * vel * np.sin(ang))
    return np.array([x + dx, y + dy, th1, v1])


def unicycle_exact(
    state: np.ndarray, u: np.ndarray, dt: float, v_min: float = 0.0, v_max: float = 1.0
) -> np.ndarray:
    """Exact unicycle motion over ``dt`` with ``u = (a, ω)`` held and ``v`` clipped.

    Example:
        >>> s = unicycle_exact(np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0]), 0.25)
        >>> np.round(s, 6).tolist()
        [0.25, 0.0, 0.0, 1.0]
    """
    s = np.asarray(state, dtype=float).copy()
    a, w = float(u[0]), float(u[1])
    s[3] = min(max(s[3], v_min), v_max)
    t_left = dt
    # The speed saturates at most once in a step: split there and coast at the bound.
    if a > 0 and s[3] + a * t_left > v_max:
        t_sat = max((v_max - s[3]) / a, 0.0)
        s = _exact_no_clip(s, a, w, t_sat)
        s[3] = v_max
        t_left -= t_sat
        a = 0.0
    elif a < 0 and s[3] + a * t_left < v_min:
        t_sat = max((v_min - s[3]) / a, 0.0)
        s = _exact_no_clip(s, a, w, t_sat)
        s[3] = v_min
        t_left -= t_sat
        a = 0.0
    s = _exact_no_clip(s, a, w, t_left)
    s[3] = min(max(s[3], v_min), v_max)
    return s
