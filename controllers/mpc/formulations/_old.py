"""The MPC problems (paper, eq. (1)-(12)), built once per *shape* and cached.

Two formulations, both for one coordinating set of ``A`` agents solved jointly (eq. (1)):

``paper``
    The paper's: for every agent, relevant boundary (convex piece) and prediction step a
    hyperplane ``(a, b)`` is a decision variable with ``a·v - b >= 0`` for the piece's vertices,
    ``a·p_k - b <= -r_v`` and ``||a|| <= 1`` (eq. (10)-(12)); agent-agent
    ``||p_i - p_j||² >= (2 r_v)²``; both augmented with soft constraints at ``r_soft``.
    IPOPT, ``max_iter`` 150 (Implementation).

``fast`` (default)
    The hyperplanes are not optimised: they are computed in numpy from the shifted previous
    plan (:func:`controllers.mpc.geometry.separating_hyperplanes`) and enter as *parameters* of
    linear constraints ``n·p >= support + r``; the agent-agent constraints are linearised the
    same way (``n·(p_i - p_j) >= r_i + r_j``, conservative for a unit ``n``). Each constraint
    is imposed on both ends of its prediction segment, so the chord between two samples stays
    clear too. The hard radius is enforced by bounding the soft slack
    (``0 <= s <= r_soft - r_v``) and a heavily penalised, normally zero, "hard" slack keeps the
    problem always feasible. A plan that comes inside the hard radius ``r_v`` of a piece or
    another agent, measured on the true geometry at the samples and the segment midpoints
    (:func:`controllers.mpc.geometry.hard_radius_violation`), is reported as ``infeasible``; a
    positive hard slack alone is not, since the linearisation is conservative.
    Solved by CasADi's SQP over a sparse QP solver (or IPOPT) warm-started from the shift. An
    iterate that runs out of iterations still violating the constraints is replaced by its
    inputs rolled out through the model, and applied if that plan keeps the hard radius.
    Moving obstacles enter at their predicted pose per step (``SetInputs.piece_offsets``), and
    positions in corridors pay a keep-right lane cost (``MPCConfig.lane_weight``).

Terminal cost (eq. (9)): ``Σ_o w_o [Q d_o² + q d_o]`` at the last predicted position, with
``d_o = c_o - n_o·p_N`` *positive while the objective line is still ahead* (see
:func:`controllers.mpc.geometry.objective_line`), so progress lowers the cost.

Everything that changes between calls is a parameter or a bound: initial states, hyperplanes or
boundary vertices, objective lines and weights, linearisation of the other agents, speed limits
(bounds on ``v``), soft radii. Unused slots are inert (zero normal, or a zero mask).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from controllers.mpc.geometry import hard_radius_violation
from controllers.mpc.model import rk4_numpy, rk4_rollout, rk4_step
from controllers.mpc.params import MPCConfig
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams

_INF = np.inf
GOAL_ROW = 6  # goal parameters per agent: g_x, g_y, cos θ_g, sin θ_g, w_position, w_heading


@dataclass(frozen=True)
class ProblemShape:
    """What a compiled problem depends on; everything else is a parameter.

    Example:
        >>> ProblemShape("fast", n_agents=2, n_slots=16, n_objectives=4)
        ProblemShape(formulation='fast', n_agents=2, n_slots=16, n_objectives=4, n_vertices=0)
    """

    formulation: str
    n_agents: int
    n_slots: int  # boundary pieces per agent (padded)
    n_objectives: int  # objective slots per agent (padded)
    n_vertices: int = 0  # vertices per piece (paper formulation only)


@dataclass
class SetInputs:
    """Numerical inputs of one solve of one coordinating set (``A`` agents, horizon ``N``).

    Shapes: ``x0 (A,4)``, ``guess_x (A,N+1,4)``, ``guess_u (A,N,2)``, ``pieces (A,S,V,2)``
    (NaN where unused), ``wall_normal (A,N,S,2)`` and ``wall_offset (A,N,S)`` (fast: per
    prediction segment, offset already includes ``r_soft``), ``pair_normal (P,N,2)``,
    ``objectives (A,n_obj,4)`` rows ``(n_x, n_y, c, w)``, ``v_max (A,N)``, ``r_soft (A,)``;
    ``piece_offsets (A,N+1,S,2)``: fast, where each piece will have moved at the prediction
    times (moving obstacles; None: all static); ``lanes (A,N,4)``: fast, rows
    ``(r_x, r_y, c, w)`` of the keep-right cost ``w (r·p_k - c)²`` (None: none);
    ``goals (A,6)``: rows ``(g_x, g_y, cos θ_g, sin θ_g, w_p, w_θ)`` of the goal-pose cost
    (None: no goals); ``funnels (A,n_obj,3)``: fast, rows ``(m_x, m_y, a)`` measuring the
    terminal progress to each objective's segment (None: to the infinite lines).
    """

    x0: np.ndarray
    guess_x: np.ndarray
    guess_u: np.ndarray
    pieces: np.ndarray
    objectives: np.ndarray
    v_max: np.ndarray
    r_soft: np.ndarray
    wall_normal: np.ndarray | None = None
    wall_offset: np.ndarray | None = None
    pair_normal: np.ndarray | None = None
    piece_offsets: np.ndarray | None = None
    lanes: np.ndarray | None = None
    goals: np.ndarray | None = None
    funnels: np.ndarray | None = None


@dataclass
class SetSolution:
    """Result of one solve; ``x (A,N+1,4)`` includes the initial state."""

    x: np.ndarray
    u: np.ndarray
    status: SolveStatus
    solver_status: str
    iterations: int
    solve_time_s: float
    hard_violation_m: float
    constraint_violation: float = 0.0
    start_violation_m: float = 0.0  # the same measure at the initial positions (pushed in)
    lam_x: np.ndarray | None = None
    lam_g: np.ndarray | None = None
    w: np.ndarray | None = None


@dataclass
class _Layout:
    """Offsets of the per-agent and per-pair blocks in the decision vector."""

    n_w: int = 0
    blocks: dict[tuple[str, int], tuple[int, int]] = field(default_factory=dict)

    def add(self, name: str, owner: int, size: int) -> tuple[int, int]:
        span = (self.n_w, self.n_w + size)
        self.blocks[(name, owner)] = span
        self.n_w += size
        return span

    def sl(self, name: str, owner: int) -> slice:
        a, b = self.blocks[(name, owner)]
        return slice(a, b)


def _pairs(n: int) -> list[tuple[int, int]]:
    return list(itertools.combinations(range(n), 2))


class CompiledProblem:
    """One compiled NLP for a :class:`ProblemShape`; call :meth:`solve` with :class:`SetInputs`.

    Example:
        >>> from semnav_env.robot import RobotParams
        >>> prob = CompiledProblem(ProblemShape("fast", 1, 8, 4), MPCConfig(), RobotParams())
        >>> prob.shape.n_agents
        1
    """

    def __init__(self, shape: ProblemShape, config: MPCConfig, robot: RobotParams) -> None:
        t0 = time.perf_counter()
        self.shape, self.cfg, self.robot = shape, config, robot
        self.pairs = _pairs(shape.n_agents)
        self.layout = _Layout()
        if shape.formulation == "fast":
            nlp = self._build_fast()
        elif shape.formulation == "paper":
            nlp = self._build_paper()
        else:
            raise ValueError(f"unknown formulation {shape.formulation!r}: use 'fast' or 'paper'")
        self.solver = self._make_solver(nlp)
        self.build_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ common pieces
    def _agent_blocks(self, i: int, extra: list[tuple[str, int]]) -> tuple[ca.SX, ca.SX]:
        N = self.cfg.horizon_steps
        u = ca.SX.sym(f"u{i}", 2, N)
        x = ca.SX.sym(f"x{i}", 4, N)  # x_1 .. x_N (x_0 is a parameter, eq. (3))
        self.layout.add("u", i, 2 * N)
        self.layout.add("x", i, 4 * N)
        syms = [ca.vec(u), ca.vec(x)]
        self._extra_syms = getattr(self, "_extra_syms", {})
        for name, size in extra:
            s = ca.SX.sym(f"{name}{i}", size)
            self.layout.add(name, i, size)
            self._extra_syms[(name, i)] = s
            syms.append(s)
        self._w_parts.extend(syms)
        return u, x

    def _dynamics_and_input_cost(self, x0: ca.SX, u: ca.SX, x: ca.SX) -> tuple[ca.SX, ca.SX]:
        cfg = self.cfg
        xs = ca.horzcat(x0, x)
        s_, a_ = ca.SX.sym("s", 4), ca.SX.sym("a", 2)
        f = ca.Function("f", [s_, a_], [rk4_step(s_, a_, cfg.step_s, cfg.rk4_substeps)])
        fmap = f.map(cfg.horizon_steps)
        g = ca.vec(x - fmap(xs[:, :-1], u))  # eq. (2)
        r = ca.DM(cfg.r_input)
        cost = ca.sum2(ca.sum1((u**2) * ca.repmat(r, 1, cfg.horizon_steps)))  # eq. (8)
        return g, cost

    def _terminal_cost(self, x_n: ca.SX, ob: ca.SX, funnel: ca.SX | None = None) -> ca.SX:
        # eq. (9): Σ_o w_o [Q d² + q d], d = c - n·p_N (> 0 while the line is ahead).
        cost = 0
        for o in range(self.shape.n_objectives):
            nx, ny, c, w = ob[4 * o], ob[4 * o + 1], ob[4 * o + 2], ob[4 * o + 3]
            d = c - (nx * x_n[0] + ny * x_n[1])
            if funnel is not None:
                d += self._funnel(x_n, nx, ny, d, funnel[3 * o : 3 * o + 3])
            cost += w * (self.cfg.q_quadratic * d**2 + self.cfg.q_linear * d)
        return cost

    def _funnel(self, p: ca.SX, nx: ca.SX, ny: ca.SX, d: ca.SX, row: ca.SX) -> ca.SX:
        """Not in the paper: how far ``p`` lies beside the objective's segment, for a row
        ``(m_x, m_y, a)`` (midpoint, half length less r_v), while the line is still ahead.

        The paper's distance to an *infinite* objective line gains nothing sideways, so a
        terminal state pressed against a wall beside a door narrower than its room, or at the
        inner corner of an L-shaped room, stays there; measured to the segment it slides along
        the wall to the opening. Smooth: ``softplus(|t·(p - m)| - a)`` gated by a logistic of
        ``d``, so it vanishes past the line and inside the opening (``a`` large: off).
        """
        cfg = self.cfg
        lat = ny * (p[0] - row[0]) - nx * (p[1] - row[1])
        beside = ca.sqrt(lat**2 + 1e-4) - row[2]
        soft = cfg.funnel_smoothing_m * ca.log1p(ca.exp(beside / cfg.funnel_smoothing_m))
        gate = 1.0 / (1.0 + ca.exp(-d / cfg.funnel_smoothing_m))
        return gate * soft

    def _stage_progress(self, x_k: ca.SX, ob: ca.SX) -> ca.SX:
        """The linear part of eq. (9) at an intermediate position: ``Σ_o w_o q d_o``."""
        cost = 0
        for o in range(self.shape.n_objectives):
            nx, ny, c, w = ob[4 * o], ob[4 * o + 1], ob[4 * o + 2], ob[4 * o + 3]
            cost += w * self.cfg.q_linear * (c - (nx * x_k[0] + ny * x_k[1]))
        return cost

    def _progress_cost(self, x: ca.SX, ob: ca.SX, funnel: ca.SX | None = None) -> ca.SX:
        """``n_i`` of eq. (7)/(9): at the last prediction step only (``"terminal"``, the text's
        reading) or at every step (``"all"``, eq. (7) read literally)."""
        n = x.shape[1]
        if self.cfg.progress_cost_stages == "all":
            return sum(self._terminal_cost(x[:, k], ob) for k in range(n))
        cost = self._terminal_cost(x[:, n - 1], ob, funnel)
        w = self.cfg.progress_stage_weight
        if w > 0.0:
            # Our addition (MPCConfig.progress_stage_weight): earlier progress is cheaper.
            cost += (w / n) * sum(self._stage_progress(x[:, k], ob) for k in range(n - 1))
        return cost

    def _goal_cost(self, x: ca.SX, goal: ca.SX) -> ca.SX:
        """Cost of a goal pose (not in the paper: its routes end at an interface), for a row
        ``(g_x, g_y, cos θ_g, sin θ_g, w_p, w_θ)``; ``w = 0`` switches it off.

        At the last position, ``w_p [Q r² + q ρ(r)]`` with ``r`` the distance to the goal and
        ``ρ`` the pseudo-Huber ``sqrt(r² + δ²) - δ`` (slope ``q`` far away like eq. (9)'s
        linear term, smooth at the goal), plus ``w_θ q (1 - cos(θ_N - θ_g))``; at the positions
        before, ``progress_stage_weight / N`` times the ``q ρ`` term, like the objective lines.
        """
        cfg = self.cfg
        n = x.shape[1]
        delta = cfg.goal_smoothing_m

        def rho(k: int) -> tuple[ca.SX, ca.SX]:
            r2 = (x[0, k] - goal[0]) ** 2 + (x[1, k] - goal[1]) ** 2
            return ca.sqrt(r2 + delta**2) - delta, r2

        rho_n, r2_n = rho(n - 1)
        cost = goal[4] * (cfg.q_quadratic * r2_n + cfg.q_linear * rho_n)
        heading = goal[2] * ca.cos(x[2, n - 1]) + goal[3] * ca.sin(x[2, n - 1])
        cost += goal[5] * cfg.q_linear * (1.0 - heading)
        w = cfg.progress_stage_weight
        if w > 0.0:
            cost += (w / n) * goal[4] * cfg.q_linear * sum(rho(k)[0] for k in range(n - 1))
        return cost

    def _slack_cost(self, s: ca.SX, hard: bool) -> ca.SX:
        """Linear plus quadratic penalty of a soft (or, fast formulation, hard) slack."""
        cfg = self.cfg
        if hard:
            return cfg.hard_weight_linear * ca.sum1(s) + cfg.hard_weight_quadratic * ca.sumsqr(s)
        return cfg.soft_weight_linear * ca.sum1(s) + cfg.soft_weight_quadratic * ca.sumsqr(s)

    def _segment_rows(
        self, nx: ca.SX, ny: ca.SX, c: ca.SX, px: ca.SX, py: ca.SX, slack: ca.SX
    ) -> list[ca.SX]:
        """Rows ``n·p - c + slack >= 0`` of the fast formulation, one hyperplane per prediction
        segment (columns k = 0..N-1): at the segment's end, position k+1 (column k of ``px``),
        and, with ``segment_constraints``, at its start, position k (k >= 1: x_0 is given)."""
        rows = [ca.vec(nx * px + ny * py - c + slack)]
        if self.cfg.segment_constraints:
            rows.append(
                ca.vec(nx[:, 1:] * px[:, :-1] + ny[:, 1:] * py[:, :-1] - c[:, 1:] + slack[:, :-1])
            )
        return rows

    def _make_solver(self, nlp: dict) -> ca.Function:
        cfg = self.cfg
        if self.shape.formulation == "paper" or cfg.fast_solver == "ipopt":
            max_iter = (
                cfg.ipopt_max_iter if self.shape.formulation == "paper" else cfg.fast_max_iter
            )
            opts = {
                "expand": True,
                "print_time": False,
                "error_on_fail": False,
                "ipopt": {
                    "max_iter": max_iter,
                    "print_level": 0,
                    "sb": "yes",
                    "tol": 1e-6,
                    "acceptable_tol": 1e-4,
                    "acceptable_iter": 5,
                },
            }
            if self.shape.formulation == "paper":
                # Warm-started from the fast formulation's geometry (a = -n, b = -support) and
                # the previous primal-dual solution; adaptive barrier for the many (A*S*N*V)
                # hyperplane inequalities, which start strictly feasible.
                opts["ipopt"].update(
                    {
                        "mu_strategy": "adaptive",
                        "warm_start_init_point": "yes",
                        "warm_start_bound_push": 1e-5,
                        "warm_start_mult_bound_push": 1e-5,
                        "bound_push": 1e-5,
                        "nlp_scaling_method": "gradient-based",
                        "acceptable_tol": 1e-3,
                        "acceptable_constr_viol_tol": 1e-3,
                    }
                )
            if self.shape.formulation == "fast":
                opts["ipopt"].update(
                    {
                        "warm_start_init_point": "yes",
                        "warm_start_bound_push": 1e-6,
                        "warm_start_mult_bound_push": 1e-6,
                        "mu_init": 1e-3,
                    }
                )
            self.kind = "ipopt"
            return ca.nlpsol("mpc", "ipopt", nlp, opts)
        qp_opts: dict = {"error_on_fail": False}
        if cfg.fast_qpsol == "osqp":
            qp_opts["osqp"] = {
                "verbose": False,
                "eps_abs": 1e-5,
                "eps_rel": 1e-5,
                "max_iter": 4000,
                "polish": True,
            }
            qp_opts["warm_start_primal"] = True
            qp_opts["warm_start_dual"] = True
        elif cfg.fast_qpsol == "piqp":
            qp_opts["piqp"] = {"verbose": False, **cfg.piqp_options}
        elif cfg.fast_qpsol == "qrqp":
            qp_opts["print_iter"] = False
            qp_opts["print_header"] = False
        opts = {
            "expand": True,
            "print_time": False,
            "error_on_fail": False,
            "qpsol": cfg.fast_qpsol,
            "qpsol_options": qp_opts,
            "max_iter": cfg.sqp_iter_per_call,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "hessian_approximation": "exact",
            "convexify_strategy": "regularize"
            if cfg.fast_hessian == "gauss-newton"
            else cfg.fast_hessian,
            "convexify_margin": 1e-6,
            "tol_pr": cfg.sqp_tol_pr,
            "tol_du": cfg.sqp_tol_du,
            "min_iter": 1,  # a warm start that is already feasible still takes one QP step
            "min_step_size": 1e-6,
            "max_iter_ls": cfg.fast_max_iter_ls,
        }
        if cfg.fast_hessian == "gauss-newton":
            # Gauss-Newton / sequential convex programming: the QP's Hessian is the objective's
            # alone (convex quadratic in the variables for fixed parameters); the dynamics'
            # curvature (sin/cos times multipliers, indefinite) is dropped. PSD by
            # construction, so no convexification and the line search sees descent directions.
            w, p = nlp["x"], nlp["p"]
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", nlp["g"].numel())
            hess = lam_f * ca.hessian(nlp["f"], w)[0]  # sqpmethod wants it full (symmetric)
            if cfg.fast_hessian_reg > 0.0:
                # Levenberg-Marquardt damping: heading and speed carry no cost curvature, so
                # without it the linearised dynamics allow long steps the line search rejects.
                hess = hess + cfg.fast_hessian_reg * ca.SX.eye(w.numel())
            opts["hess_lag"] = ca.Function(
                "nlp_hess_l",
                [w, p, lam_f, lam_g],
                [hess],
                ["x", "p", "lam_f", "lam_g"],
                ["hess_gamma_x_x"],
            )
            del opts["convexify_strategy"], opts["convexify_margin"]  # default: none
        self.kind = "sqp"
        return ca.nlpsol("mpc", "sqpmethod", nlp, opts)

    # ------------------------------------------------------------------ fast
    def _build_fast(self) -> dict:
        sh, cfg = self.shape, self.cfg
        A, S, n_obj, N = sh.n_agents, sh.n_slots, sh.n_objectives, cfg.horizon_steps
        P = len(self.pairs)
        self._w_parts: list[ca.SX] = []
        p_x0 = ca.SX.sym("x0", 4, A)
        # Hyperplanes per agent and prediction segment k = 0..N-1: (n_x, n_y, c) for S slots.
        p_wx = [ca.SX.sym(f"wnx{i}", S, N) for i in range(A)]
        p_wy = [ca.SX.sym(f"wny{i}", S, N) for i in range(A)]
        p_wc = [ca.SX.sym(f"wc{i}", S, N) for i in range(A)]
        p_px = [ca.SX.sym(f"pnx{j}", 1, N) for j in range(P)]
        p_py = [ca.SX.sym(f"pny{j}", 1, N) for j in range(P)]
        p_pc = ca.SX.sym("pc", max(P, 1))
        p_ob = ca.SX.sym("ob", 4 * n_obj, A)
        p_lane = [ca.SX.sym(f"lane{i}", 4, N) for i in range(A)]  # rows r_x, r_y, c, w
        params = [ca.vec(p_x0)]
        for i in range(A):
            params += [ca.vec(p_wx[i]), ca.vec(p_wy[i]), ca.vec(p_wc[i])]
        for j in range(P):
            params += [ca.vec(p_px[j]), ca.vec(p_py[j])]
        p_goal = ca.SX.sym("goal", GOAL_ROW, A)
        p_fun = ca.SX.sym("funnel", 3 * n_obj, A)
        params += [p_pc, ca.vec(p_ob)] + [ca.vec(p) for p in p_lane]
        params += [ca.vec(p_goal), ca.vec(p_fun)]
        self._param_sizes = [int(p.numel()) for p in params]

        g_dyn, g_wall, g_pair = [], [], []
        cost = 0
        xs_all = []
        for i in range(A):
            u, x = self._agent_blocks(i, [("sw", N), ("hw", N)])
            sw, hw = self._extra_syms[("sw", i)], self._extra_syms[("hw", i)]
            gd, cu = self._dynamics_and_input_cost(p_x0[:, i], u, x)
            g_dyn.append(gd)
            cost += cu + self._progress_cost(x, p_ob[:, i], p_fun[:, i])
            cost += self._goal_cost(x, p_goal[:, i])
            lat = p_lane[i][0, :] * x[0, :] + p_lane[i][1, :] * x[1, :] - p_lane[i][2, :]
            cost += ca.sum2(p_lane[i][3, :] * lat**2)  # keep right (MPCConfig.lane_weight)
            cost += self._slack_cost(sw, hard=False) + self._slack_cost(hw, hard=True)
            xs_all.append(x)
            slack = (sw + hw).T  # (1, N): slack of positions 1..N
            g_wall += self._segment_rows(
                p_wx[i],
                p_wy[i],
                p_wc[i],
                ca.repmat(x[0, :], S, 1),
                ca.repmat(x[1, :], S, 1),
                ca.repmat(slack, S, 1),
            )
        for j, (a, b) in enumerate(self.pairs):
            sp = ca.SX.sym(f"sp{j}", N)
            hp = ca.SX.sym(f"hp{j}", N)
            self.layout.add("sp", j, N)
            self.layout.add("hp", j, N)
            self._w_parts += [sp, hp]
            cost += self._slack_cost(sp, hard=False) + self._slack_cost(hp, hard=True)
            g_pair += self._segment_rows(
                p_px[j],
                p_py[j],
                ca.repmat(p_pc[j], 1, N),
                xs_all[a][0, :] - xs_all[b][0, :],
                xs_all[a][1, :] - xs_all[b][1, :],
                (sp + hp).T,
            )
        g_parts = [*g_dyn, *g_wall, *g_pair]
        self._n_dyn = int(sum(int(g.numel()) for g in g_dyn))
        g = ca.vertcat(*g_parts)
        self.lbg = np.concatenate([np.zeros(self._n_dyn), np.zeros(g.numel() - self._n_dyn)])
        self.ubg = np.concatenate([np.zeros(self._n_dyn), np.full(g.numel() - self._n_dyn, _INF)])
        w = ca.vertcat(*self._w_parts)
        return {"x": w, "p": ca.vertcat(*params), "f": cost, "g": g}

    # ------------------------------------------------------------------ paper
    def _build_paper(self) -> dict:
        sh, cfg, rb = self.shape, self.cfg, self.robot
        A, S, n_obj, V, N = (
            sh.n_agents,
            sh.n_slots,
            sh.n_objectives,
            sh.n_vertices,
            cfg.horizon_steps,
        )
        self._w_parts = []
        p_x0 = ca.SX.sym("x0", 4, A)
        p_vx = [ca.SX.sym(f"vx{i}", S, V) for i in range(A)]
        p_vy = [ca.SX.sym(f"vy{i}", S, V) for i in range(A)]
        p_mask = ca.SX.sym("mask", S, A)
        p_rs = ca.SX.sym("rsoft", A)
        p_ob = ca.SX.sym("ob", 4 * n_obj, A)
        params = [ca.vec(p_x0)]
        for i in range(A):
            params += [ca.vec(p_vx[i]), ca.vec(p_vy[i])]
        p_goal = ca.SX.sym("goal", GOAL_ROW, A)
        params += [ca.vec(p_mask), p_rs, ca.vec(p_ob), ca.vec(p_goal)]
        self._param_sizes = [int(p.numel()) for p in params]
        r_v = rb.mpc_radius_m
        g_dyn: list[ca.SX] = []
        g_ineq: list[ca.SX] = []  # all written as g <= 0
        g_norm: list[ca.SX] = []
        cost = 0
        xs_all = []
        for i in range(A):
            u, x = self._agent_blocks(i, [("ax", S * N), ("ay", S * N), ("b", S * N), ("sw", N)])
            ax = ca.reshape(self._extra_syms[("ax", i)], S, N)
            ay = ca.reshape(self._extra_syms[("ay", i)], S, N)
            b = ca.reshape(self._extra_syms[("b", i)], S, N)
            sw = self._extra_syms[("sw", i)]
            gd, cu = self._dynamics_and_input_cost(p_x0[:, i], u, x)
            g_dyn.append(gd)
            cost += cu + self._progress_cost(x, p_ob[:, i]) + self._goal_cost(x, p_goal[:, i])
            cost += self._slack_cost(sw, hard=False)
            xs_all.append(x)
            m = ca.repmat(p_mask[:, i], 1, N)
            for v in range(V):
                # eq. (10): the piece's vertices on the far side, -(a·v - b) <= 0
                vx = ca.repmat(p_vx[i][:, v], 1, N)
                vy = ca.repmat(p_vy[i][:, v], 1, N)
                g_ineq.append(ca.vec(-(ax * vx + ay * vy - b) * m))
            ap = ax * ca.repmat(x[0, :], S, 1) + ay * ca.repmat(x[1, :], S, 1) - b
            g_ineq.append(ca.vec(ap + r_v * m))  # eq. (11), hard radius
            g_ineq.append(ca.vec(ap + p_rs[i] * m - ca.repmat(sw.T, S, 1)))  # soft radius
            g_norm.append(ca.vec(ax**2 + ay**2))  # eq. (12), ||a||² <= 1
        for j, (a, b_) in enumerate(self.pairs):
            sp = ca.SX.sym(f"sp{j}", N)
            self.layout.add("sp", j, N)
            self._w_parts.append(sp)
            cost += self._slack_cost(sp, hard=False)
            d2 = (xs_all[a][0, :] - xs_all[b_][0, :]) ** 2 + (
                xs_all[a][1, :] - xs_all[b_][1, :]
            ) ** 2
            g_ineq.append(ca.vec((2 * r_v) ** 2 - d2))
            g_ineq.append(ca.vec((p_rs[a] + p_rs[b_]) ** 2 - d2 - sp.T))
        gdyn = ca.vertcat(*g_dyn)
        gin = ca.vertcat(*g_ineq)
        gn = ca.vertcat(*g_norm)
        self._n_dyn = int(gdyn.numel())
        g = ca.vertcat(gdyn, gin, gn)
        self.lbg = np.concatenate(
            [np.zeros(self._n_dyn), np.full(gin.numel(), -_INF), np.full(gn.numel(), -_INF)]
        )
        self.ubg = np.concatenate(
            [np.zeros(self._n_dyn), np.zeros(gin.numel()), np.ones(gn.numel())]
        )
        w = ca.vertcat(*self._w_parts)
        return {"x": w, "p": ca.vertcat(*params), "f": cost, "g": g}

    # ------------------------------------------------------------------ solve
    def _params(self, inp: SetInputs) -> np.ndarray:
        sh, N = self.shape, self.cfg.horizon_steps
        A, n_obj = sh.n_agents, sh.n_objectives
        parts = [inp.x0.T.reshape(-1, order="F")]
        if sh.formulation == "fast":
            for i in range(A):
                # (N,S,·) -> (S,N) column-major flattening
                parts += [
                    inp.wall_normal[i, :, :, 0].T.reshape(-1, order="F"),
                    inp.wall_normal[i, :, :, 1].T.reshape(-1, order="F"),
                    # inert slots: zero normal and offset -1 (0 >= -1 always holds)
                    np.where(np.isfinite(inp.wall_offset[i]), inp.wall_offset[i], -1.0).T.reshape(
                        -1, order="F"
                    ),
                ]
            for j in range(len(self.pairs)):
                parts += [inp.pair_normal[j, :, 0], inp.pair_normal[j, :, 1]]
            pc = np.array([inp.r_soft[a] + inp.r_soft[b] for a, b in self.pairs])
            parts.append(pc if len(pc) else np.zeros(1))
        else:
            mask = ~np.isnan(inp.pieces[:, :, 0, 0])  # (A,S)
            verts = np.nan_to_num(inp.pieces)
            for i in range(A):
                parts += [
                    verts[i, :, :, 0].reshape(-1, order="F"),
                    verts[i, :, :, 1].reshape(-1, order="F"),
                ]
            parts += [mask.T.astype(float).reshape(-1, order="F"), inp.r_soft]
        parts.append(inp.objectives.reshape(A, 4 * n_obj).T.reshape(-1, order="F"))
        if sh.formulation == "fast":
            lanes = inp.lanes if inp.lanes is not None else np.zeros((A, N, 4))
            parts += [lanes[i].reshape(-1) for i in range(A)]  # (N,4) row-major = vec of (4,N)
        goals = inp.goals if inp.goals is not None else np.zeros((A, GOAL_ROW))
        parts.append(goals.reshape(-1))  # (A,6) row-major = vec of (6,A)
        if sh.formulation == "fast":
            funnels = inp.funnels
            if funnels is None:  # no funnel: the paper's infinite lines
                funnels = np.zeros((A, n_obj, 3))
                funnels[..., 2] = 1.0e3
            parts.append(funnels.reshape(-1))  # (A,n_obj,3) row-major = vec of (3 n_obj, A)
        p = np.concatenate(parts)
        assert p.size == sum(self._param_sizes)
        return p

    def _bounds_and_guess(self, inp: SetInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sh, N, rb = self.shape, self.cfg.horizon_steps, self.robot
        lay = self.layout
        lbx = np.full(lay.n_w, -_INF)
        ubx = np.full(lay.n_w, _INF)
        w0 = np.zeros(lay.n_w)
        r_v = rb.mpc_radius_m
        for i in range(sh.n_agents):
            su = lay.sl("u", i)
            lbx[su] = np.tile(rb.action_low, N)
            ubx[su] = np.tile(rb.action_high, N)
            w0[su] = np.clip(inp.guess_u[i], rb.action_low, rb.action_high).reshape(-1)
            sx = lay.sl("x", i)
            lo = np.full((N, 4), -_INF)
            hi = np.full((N, 4), _INF)
            lo[:, 3] = rb.v_min_mps
            hi[:, 3] = inp.v_max[i]
            lbx[sx], ubx[sx] = lo.reshape(-1), hi.reshape(-1)
            gx = inp.guess_x[i, 1:].copy()
            gx[:, 3] = np.clip(gx[:, 3], rb.v_min_mps, inp.v_max[i])
            w0[sx] = gx.reshape(-1)
            ssw = lay.sl("sw", i)
            lbx[ssw] = 0.0
            if sh.formulation == "fast":
                ubx[ssw] = max(inp.r_soft[i] - r_v, 0.0)
                lbx[lay.sl("hw", i)] = 0.0
            else:
                sa = lay.sl("ax", i)
                # Warm start of a, b from the numpy hyperplanes: a = -n, b = -support.
                if inp.wall_normal is not None:
                    nrm = inp.wall_normal[i]  # (N,S,2)
                    w0[sa] = -nrm[:, :, 0].T.reshape(-1, order="F")
                    w0[lay.sl("ay", i)] = -nrm[:, :, 1].T.reshape(-1, order="F")
                    off = np.where(np.isfinite(inp.wall_offset[i]), inp.wall_offset[i], 0.0)
                    sup = off - inp.r_soft[i]
                    w0[lay.sl("b", i)] = np.where(
                        np.isfinite(inp.wall_offset[i]), -sup, 0.0
                    ).T.reshape(-1, order="F")
        for j, (a, b) in enumerate(self.pairs):
            lbx[lay.sl("sp", j)] = 0.0
            if sh.formulation == "fast":
                ubx[lay.sl("sp", j)] = max(inp.r_soft[a] + inp.r_soft[b] - 2 * r_v, 0.0)
                lbx[lay.sl("hp", j)] = 0.0
        return lbx, ubx, w0

    def solve(
        self, inp: SetInputs, warm: SetSolution | None = None, max_qp: int | None = None
    ) -> SetSolution:
        """Solve once; never raises on solver trouble (the status says what happened).

        SQP: one call of ``MPCConfig.sqp_iter_per_call`` iterations (QPs), continued from its
        iterate while it still violates the constraints, up to ``fast_continuations`` more
        calls and ``max_qp`` QPs in all (None: no cap).
        """
        sh, N = self.shape, self.cfg.horizon_steps
        A = sh.n_agents
        t0 = time.perf_counter()
        p = self._params(inp)
        lbx, ubx, w0 = self._bounds_and_guess(inp)
        lbg = self.lbg
        args = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": self.ubg}
        if warm is not None and warm.lam_g is not None and warm.lam_g.size == self.lbg.size:
            args["lam_g0"] = warm.lam_g
            args["lam_x0"] = warm.lam_x
        tol = self.cfg.inexact_tol
        try:
            iters, res = 0, None
            n_calls = 1 + (self.cfg.fast_continuations if self.kind == "sqp" else 0)
            for _call in range(n_calls):
                if res is not None:
                    if max_qp is not None and iters + self.cfg.sqp_iter_per_call > max_qp:
                        break
                    # Real-time iteration with a budget: the capped SQP ended short of
                    # feasibility; continue from its iterate (primal and dual) once more.
                    args.update(x0=res["x"], lam_x0=res["lam_x"], lam_g0=res["lam_g"])
                res = self.solver(**args)
                stats = self.solver.stats()
                ok = bool(stats.get("success", False))
                iters += max(int(stats.get("iter_count", -1)), 0)
                gval = np.asarray(res["g"]).reshape(-1)
                viol = float(
                    np.max(np.concatenate([lbg - gval, gval - self.ubg, [0.0]]), initial=0.0)
                )
                if ok or viol <= tol or not np.isfinite(viol):
                    break
            w = np.asarray(res["x"]).reshape(-1)
            solver_status = str(stats.get("return_status", "unknown"))
            lam_x = np.asarray(res["lam_x"]).reshape(-1)
            lam_g = np.asarray(res["lam_g"]).reshape(-1)
        except Exception as exc:  # a solver failure is a value, not a crash (DESIGN 5)
            w, ok, solver_status, iters, lam_x, lam_g = (
                w0,
                False,
                f"exception: {exc}",
                -1,
                None,
                None,
            )
            viol = _INF
        xs = np.empty((A, N + 1, 4))
        us = np.empty((A, N, 2))
        lay = self.layout
        for i in range(A):
            xs[i, 0] = inp.x0[i]
            xs[i, 1:] = w[lay.sl("x", i)].reshape(N, 4)
            us[i] = w[lay.sl("u", i)].reshape(N, 2)
        finite = bool(np.all(np.isfinite(w))) and np.isfinite(viol)
        hard = (
            hard_radius_violation(
                xs[:, :, :2],
                inp.pieces,
                self.robot.mpc_radius_m,
                midpoints=sh.formulation == "fast" and self.cfg.segment_constraints,
                offsets=inp.piece_offsets if sh.formulation == "fast" else None,
            )
            if finite
            else _INF
        )
        # A converged solve is "ok"; a non-converged iterate that satisfies the constraints
        # (dynamics defect, walls, agents) to MPCConfig.inexact_tol is "inexact" and still
        # applied; the rest goes to the caller's fallback.
        if not finite:
            status = SolveStatus.SOLVER_FAILED
        elif hard > self.cfg.hard_violation_tol_m or "nfeasible" in solver_status:
            status = SolveStatus.INFEASIBLE
        elif ok and viol <= tol:
            status = SolveStatus.OK
        elif viol <= tol:
            status = SolveStatus.INEXACT
        else:
            status = SolveStatus.SOLVER_FAILED
            if sh.formulation == "fast":
                # Out of iterations with a dynamics defect or a linearised constraint still
                # violated: the iterate's inputs, rolled out through the model, give a plan
                # that is consistent by construction; usable ("inexact") if that plan keeps
                # the hard radius on the true geometry.
                rolled = self._rollout(inp, us)
                hard_r = hard_radius_violation(
                    rolled[:, :, :2],
                    inp.pieces,
                    self.robot.mpc_radius_m,
                    midpoints=self.cfg.segment_constraints,
                    offsets=inp.piece_offsets,
                )
                if hard_r <= self.cfg.hard_violation_tol_m:
                    xs, hard, status = rolled, hard_r, SolveStatus.INEXACT
                    solver_status += " (inputs rolled out)"
                else:  # still the better point to re-linearise around (a repair round)
                    xs, hard = rolled, hard_r
                    solver_status += " (rolled-out inputs not clear)"
        start = 0.0
        if status is SolveStatus.INFEASIBLE:  # how far inside the agents are already (x0: pos. 1)
            start = hard_radius_violation(
                np.repeat(inp.x0[:, None, :2], 2, axis=1),
                inp.pieces,
                self.robot.mpc_radius_m,
                offsets=None if inp.piece_offsets is None else inp.piece_offsets[:, [0, 0]],
            )
        dt = time.perf_counter() - t0
        return SetSolution(
            x=xs,
            u=us,
            status=status,
            solver_status=solver_status,
            iterations=iters,
            solve_time_s=dt,
            hard_violation_m=hard,
            constraint_violation=viol,
            start_violation_m=start,
            lam_x=lam_x,
            lam_g=lam_g,
            w=w,
        )

    def _rollout(self, inp: SetInputs, us: np.ndarray) -> np.ndarray:
        """States ``(A, N+1, 4)`` of inputs ``us (A, N, 2)`` from ``inp.x0``, with ``v`` held in
        its bounds as the physics does."""
        cfg = self.cfg
        return rk4_rollout(
            inp.x0, us, cfg.step_s, cfg.rk4_substeps, self.robot.v_min_mps, inp.v_max
        )

    def dynamics_defect(self, sol: SetSolution) -> float:
        """Max |x_{k+1} - f(x_k, u_k)| of a solution (0 for a converged solve)."""
        err = 0.0
        for k in range(self.cfg.horizon_steps):
            nxt = rk4_numpy(sol.x[:, k], sol.u[:, k], self.cfg.step_s, self.cfg.rk4_substeps)
            err = max(err, float(np.max(np.abs(nxt - sol.x[:, k + 1]))))
        return err


class ProblemCache:
    """Compiled problems by shape, built once each (DESIGN 8: build once, parameters after).

    The cache is an object owned by a policy (no global state); share one between policies
    to share compiled solvers.

    Example:
        >>> from semnav_env.robot import RobotParams
        >>> cache = ProblemCache(MPCConfig(), RobotParams())
        >>> p = cache.get(ProblemShape("fast", 1, 8, 4))
        >>> cache.get(ProblemShape("fast", 1, 8, 4)) is p
        True
    """

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        self.config, self.robot = config, robot
        self._problems: dict[ProblemShape, CompiledProblem] = {}
        self.builds = 0
        self.build_time_s = 0.0

    def get(self, shape: ProblemShape) -> CompiledProblem:
        prob = self._problems.get(shape)
        if prob is None:
            prob = CompiledProblem(shape, self.config, self.robot)
            self._problems[shape] = prob
            self.builds += 1
            self.build_time_s += prob.build_time_s
        return prob

    def __contains__(self, shape: ProblemShape) -> bool:
        return shape in self._problems

    def __len__(self) -> int:
        return len(self._problems)
