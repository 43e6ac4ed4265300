"""The paper formulation's problem built in do-mpc (the paper's own tool), as a reference.

:func:`solve_with_dompc` takes one compiled ``paper`` problem and its :class:`SetInputs` and
builds the same optimal control problem with do-mpc's ``Model``/``MPC`` classes: a discrete
model (the RK4 step of :mod:`controllers.mpc.model`) whose inputs are the accelerations and
turn rates, the hyperplanes ``(a, b)`` of every real piece and the soft slacks; eq. (10)-(12)
and the agent-agent distance as ``set_nl_cons`` on the *next* state ``f(x_k, u_k)`` (ours
constrain positions 1..N; do-mpc's stage constraints see ``x_k``, and ``x_0`` is given); the
input and slack costs as ``lterm`` and eq. (9) as ``mterm``. Solved by do-mpc's IPOPT set-up
(IPOPT defaults, MUMPS, the paper's ``max_iter``).

Used by the tests (same optimum) and ``benchmarks/bench_mpc.py --dompc`` (its time is the
reference for ours). do-mpc is optional: importing this module without it raises ImportError.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import do_mpc
import numpy as np

from controllers.mpc.formulations.base import CompiledProblem, SetInputs
from controllers.mpc.model import rk4_step


def solve_with_dompc(
    prob: CompiledProblem, inp: SetInputs, *, ipopt: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Build and solve ``prob``'s problem for ``inp`` in do-mpc from ``prob``'s initial guess.

    Returns ``x (A,N+1,4)``, ``u (A,N,2)``, ``cost`` (do-mpc's objective), ``cost_at_ours``
    (the same objective at a point of ours: a callable of a :class:`SetSolution`), the IPOPT
    ``status`` and ``iterations``, ``solve_time_s`` and ``solve_cpu_s`` (do-mpc's
    ``make_step``: the solver call and its own bookkeeping) and ``setup_time_s``.
    """

    sh, cfg, rb = prob.shape, prob.cfg, prob.robot
    if not getattr(prob, "needs_vertices", False):
        raise ValueError("solve_with_dompc: the reference is of the paper formulation")
    A, N = sh.n_agents, cfg.horizon.steps
    if inp.goals is not None and np.any(inp.goals[:, 4:] != 0.0):
        raise ValueError("solve_with_dompc: goal poses are not in the reference")
    vmax = np.unique(inp.v_max)
    if vmax.size != 1:
        raise ValueError("solve_with_dompc: speed limits must be one value over the horizon")
    real = [np.nonzero(~np.isnan(inp.pieces[i, :, 0, 0]))[0] for i in range(A)]
    n_real = [len(r) for r in real]
    pairs = prob.pairs
    t0 = time.perf_counter()
    model = do_mpc.model.Model("discrete", "SX")
    xv = model.set_variable("_x", "x", shape=(4 * A, 1))
    uv = model.set_variable("_u", "u", shape=(2 * A, 1))
    hx = [model.set_variable("_u", f"ax{i}", shape=(max(n_real[i], 1), 1)) for i in range(A)]
    hy = [model.set_variable("_u", f"ay{i}", shape=(max(n_real[i], 1), 1)) for i in range(A)]
    hb = [model.set_variable("_u", f"b{i}", shape=(max(n_real[i], 1), 1)) for i in range(A)]
    sw = model.set_variable("_u", "sw", shape=(A, 1))
    sp = model.set_variable("_u", "sp", shape=(max(len(pairs), 1), 1))
    nxt = ca.vertcat(
        *[
            rk4_step(
                xv[4 * i : 4 * i + 4],
                uv[2 * i : 2 * i + 2],
                cfg.horizon.step_s,
                cfg.horizon.rk4_substeps,
            )
            for i in range(A)
        ]
    )
    model.set_rhs("x", nxt)
    r_v = rb.mpc_radius_m
    cons: list[tuple[str, ca.SX]] = []
    for i in range(A):
        px, py = nxt[4 * i], nxt[4 * i + 1]
        for k, s in enumerate(real[i]):
            a_x, a_y, b = hx[i][k], hy[i][k], hb[i][k]
            for v in range(sh.n_vertices):
                vx, vy = inp.pieces[i, s, v]
                cons.append((f"vert{i}_{s}_{v}", -(a_x * vx + a_y * vy - b)))  # eq. (10)
            ap = a_x * px + a_y * py - b
            cons.append((f"hard{i}_{s}", ap + r_v))  # eq. (11)
            cons.append((f"soft{i}_{s}", ap + inp.r_soft[i] - sw[i]))
            cons.append((f"norm{i}_{s}", a_x**2 + a_y**2 - 1.0))  # eq. (12)
    for j, (a, b) in enumerate(pairs):
        d2 = (nxt[4 * a] - nxt[4 * b]) ** 2 + (nxt[4 * a + 1] - nxt[4 * b + 1]) ** 2
        cons.append((f"pair{j}", (2 * r_v) ** 2 - d2))
        cons.append((f"pairsoft{j}", (inp.r_soft[a] + inp.r_soft[b]) ** 2 - d2 - sp[j]))
    r = cfg.costs.r_input
    lterm = 0
    for i in range(A):
        lterm += r[0] * uv[2 * i] ** 2 + r[1] * uv[2 * i + 1] ** 2
    lterm += cfg.costs.soft_weight_linear * ca.sum1(
        sw
    ) + cfg.costs.soft_weight_quadratic * ca.sumsqr(sw)
    if pairs:
        lterm += cfg.costs.soft_weight_linear * ca.sum1(
            sp
        ) + cfg.costs.soft_weight_quadratic * ca.sumsqr(sp)
    mterm = 0
    stage = 0
    for i in range(A):
        for o in range(sh.n_objectives):
            nx, ny, c, w = inp.objectives[i, o]
            if w == 0.0:
                continue
            dn = c - (nx * xv[4 * i] + ny * xv[4 * i + 1])
            mterm += w * (cfg.costs.q_quadratic * dn**2 + cfg.costs.q_linear * dn)
            stage += w * cfg.costs.q_linear * dn
    if cfg.costs.progress_stage_weight > 0.0:
        # our addition; do-mpc's lterm also sees x_0 (a constant: the optimum is the same)
        lterm += (cfg.costs.progress_stage_weight / N) * stage
    # Expressions are read back through model.aux: setup() re-creates the variables.
    model.set_expression("mterm", mterm + 0 * xv[0])  # an SX even if every w is 0
    model.set_expression("lterm", lterm)
    model.set_expression("cons", ca.vertcat(*[c for _, c in cons]))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = N
    mpc.settings.t_step = cfg.horizon.step_s
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {
        "ipopt.max_iter": cfg.paper_ipopt.max_iter,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": 0,
        **(ipopt or {}),
    }
    mpc.set_objective(mterm=model.aux["mterm"], lterm=model.aux["lterm"])
    mpc.set_rterm(u=0.0)
    lo = np.tile(np.r_[-np.inf, -np.inf, -np.inf, rb.v_min_mps], A)
    hi = np.tile(np.r_[np.inf, np.inf, np.inf, float(vmax[0])], A)
    mpc.bounds["lower", "_x", "x"] = lo
    mpc.bounds["upper", "_x", "x"] = hi
    mpc.bounds["lower", "_u", "u"] = np.tile(rb.action_low, A)
    mpc.bounds["upper", "_u", "u"] = np.tile(rb.action_high, A)
    mpc.bounds["lower", "_u", "sw"] = 0.0
    mpc.bounds["lower", "_u", "sp"] = 0.0
    mpc.set_nl_cons("cons", model.aux["cons"], ub=0.0)
    mpc.setup()
    setup_time = time.perf_counter() - t0

    lay = prob.layout
    _lbx, _ubx, w0 = prob.bounds_and_guess(inp)

    def fill(w: np.ndarray, xs: np.ndarray, us: np.ndarray) -> Any:
        """do-mpc's decision vector for one of ours (states, inputs, hyperplanes, slacks)."""
        opt = mpc.opt_x(0)
        for k in range(N + 1):
            opt["_x", k, 0, -1] = xs[:, k].reshape(-1)
        for k in range(N):
            opt["_u", k, 0] = _inputs_at(w, us, k)
        return opt

    def _inputs_at(w: np.ndarray, us: np.ndarray, k: int) -> np.ndarray:
        parts = [us[:, k].reshape(-1)]
        S = sh.n_slots
        for name in ("ax", "ay", "b"):
            for i in range(A):
                col = w[lay.sl(name, i)].reshape(S, N, order="F")[:, k]
                parts.append(col[real[i]] if n_real[i] else np.zeros(1))
        parts.append(np.array([w[lay.sl("sw", i)][k] for i in range(A)]))
        sps = [w[lay.sl("sp", j)][k] for j in range(len(pairs))]
        parts.append(np.array(sps) if sps else np.zeros(1))
        return _order(parts)

    def _order(parts: list[np.ndarray]) -> np.ndarray:
        # do-mpc orders the inputs as declared: u, ax0..axA, ay0.., b0.., sw, sp
        u, rest = parts[0], parts[1:]
        ax, ay, bb = rest[:A], rest[A : 2 * A], rest[2 * A : 3 * A]
        out = [u]
        for i in range(A):
            out.append(ax[i])
        for i in range(A):
            out.append(ay[i])
        for i in range(A):
            out.append(bb[i])
        return np.concatenate(out + rest[3 * A :])

    gx = np.empty((A, N + 1, 4))
    gx[:, 0] = inp.x0
    gu = np.empty((A, N, 2))
    for i in range(A):
        gx[i, 1:] = w0[lay.sl("x", i)].reshape(N, 4)
        gu[i] = w0[lay.sl("u", i)].reshape(N, 2)
    mpc.x0 = inp.x0.reshape(-1)
    mpc.opt_x_num = fill(w0, gx, gu)
    t1, c1 = time.perf_counter(), time.process_time()
    mpc.make_step(inp.x0.reshape(-1, 1))
    solve_time, solve_cpu = time.perf_counter() - t1, time.process_time() - c1
    stats = mpc.solver_stats
    opt = mpc.opt_x_num
    xs = np.stack([np.asarray(opt["_x", k, 0, -1]).reshape(A, 4) for k in range(N + 1)], axis=1)
    us = np.stack(
        [np.asarray(opt["_u", k, 0]).reshape(-1)[: 2 * A].reshape(A, 2) for k in range(N)],
        axis=1,
    )
    f = ca.Function("f", [mpc._opt_x, mpc._opt_p], [mpc.nlp["f"]])
    g = ca.Function("g", [mpc._opt_x, mpc._opt_p], [mpc.nlp["g"]])
    p_num = mpc._opt_p_num

    def cost_at(sol: Any) -> tuple[float, float]:
        """(do-mpc's objective, its largest constraint violation) at a solution of ours."""
        opt_o = fill(sol.w, sol.x, sol.u)
        gv = np.asarray(g(opt_o, p_num)).reshape(-1)
        lbg = np.asarray(mpc._nlp_cons_lb).reshape(-1)
        ubg = np.asarray(mpc._nlp_cons_ub).reshape(-1)
        viol = float(np.max(np.r_[lbg - gv, gv - ubg, 0.0]))
        return float(f(opt_o, p_num)), viol

    return {
        "x": xs,
        "u": us,
        "cost": float(f(opt, p_num)),
        "cost_at_ours": cost_at,
        "status": str(stats.get("return_status", "unknown")),
        "success": bool(stats.get("success", False)),
        "iterations": int(stats.get("iter_count", -1)),
        "solve_time_s": solve_time,
        "solve_cpu_s": solve_cpu,
        "setup_time_s": setup_time,
        "n_w": int(mpc._opt_x.shape[0]),
        "n_g": int(mpc.nlp["g"].shape[0]),
    }
