"""What every formulation shares: the shape, the inputs and result of a solve, the decision
vector layout, the cost terms of the paper (eq. (2), (7)-(9)) and the solve loop.

A formulation is a subclass of :class:`CompiledProblem` in a module of its own that

* builds the NLP for a :class:`ProblemShape` (:meth:`CompiledProblem.build`),
* names its parameter layout (:attr:`CompiledProblem.param_layout`, ``(name, size)`` in
  order) and packs :class:`SetInputs` into it (:meth:`CompiledProblem.pack`),
* gives bounds and initial guess (:meth:`CompiledProblem.bounds_and_guess`), solves
  (:meth:`CompiledProblem.solve`) and unpacks the decision vector
  (:meth:`CompiledProblem.unpack`);

and declares, as class attributes, what the policy has to prepare for it (vertices of the
pieces, hyperplanes per prediction segment, moving pieces, real-time iteration, ...). It is
registered by name (:func:`controllers.mpc.formulations.register_formulation`).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import casadi as ca
import numpy as np

from controllers.mpc.geometry import StartRelief, hard_radius_violation
from controllers.mpc.model import rk4_numpy, rk4_step
from controllers.mpc.params import MPCConfig
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams

_INF = np.inf
# A cost being summed: a CasADi expression, or the number 0 before its first term.
Expr = ca.SX | float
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
    n_slots: int  # hyperplane slots per agent (padded; see CompiledProblem.selects_pieces)
    n_objectives: int  # objective slots per agent (padded)
    n_vertices: int = 0  # vertices per piece (formulations with needs_vertices only)


@dataclass
class SetInputs:
    """Numerical inputs of one solve of one coordinating set (``A`` agents, horizon ``N``).

    Shapes: ``x0 (A,4)``, ``guess_x (A,N+1,4)``, ``guess_u (A,N,2)``, ``pieces (A,S,V,2)``
    (NaN where unused), ``wall_normal (A,N,S,2)`` and ``wall_offset (A,N,S)`` (fast: per
    prediction segment, offset already includes ``r_soft``; its ``S`` slots hold each segment's
    nearest of the ``pieces``, which may be more), ``pair_normal (P,N,2)``,
    ``objectives (A,n_obj,4)`` rows ``(n_x, n_y, c, w)``, ``v_max (A,N)``, ``r_soft (A,)``;
    ``piece_offsets (A,N+1,S,2)``: fast, where each piece will have moved at the prediction
    times (moving obstacles; None: all static); ``lanes (A,N,4)``: fast, rows
    ``(r_x, r_y, c, w)`` of the keep-right cost ``w (r·p_k - c)²`` (None: none);
    ``goals (A,6)``: rows ``(g_x, g_y, cos θ_g, sin θ_g, w_p, w_θ)`` of the goal-pose cost
    (None: no goals); ``funnels (A,n_obj,3)``: fast, rows ``(m_x, m_y, a)`` measuring the
    terminal progress to each objective's segment (None: to the infinite lines);
    ``slot_pieces (A,N,S)``: the index into ``pieces`` of the piece each slot holds (None: slot
    ``s`` holds piece ``s``); ``relief``: how deep inside the hard radius the agents start,
    and for how long their plans may stay so (None: r_v from position 1).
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
    slot_pieces: np.ndarray | None = None
    relief: StartRelief | None = None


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
    # hard_violation_m without SetInputs.relief (None: no relief, the same number)
    depth_m: float | None = None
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

    ``CompiledProblem(shape, config, robot)`` builds the formulation registered under
    ``shape.formulation`` (a subclass of this one).

    Example:
        >>> from semnav_env.robot import RobotParams
        >>> prob = CompiledProblem(ProblemShape("fast", 1, 8, 4), MPCConfig(), RobotParams())
        >>> (type(prob).__name__, prob.shape.n_agents)
        ('FastFormulation', 1)
    """

    name: ClassVar[str] = ""
    # What the policy prepares for this formulation (SemanticMPC reads these, not the name).
    needs_vertices: ClassVar[bool] = False  # ProblemShape.n_vertices: pieces' vertices
    segment_hyperplanes: ClassVar[bool] = False  # one hyperplane per prediction segment
    # Slots are parameters per segment, so each may hold a different piece: the segment's
    # nearest (MPCConfig.constraints.nearest_pieces); SetInputs.pieces keeps every piece.
    selects_pieces: ClassVar[bool] = False
    moving_pieces: ClassVar[bool] = False  # SetInputs.piece_offsets (moving obstacles)
    opens_hyperplanes: ClassVar[bool] = False  # geometry.open_hyperplanes on the guess
    uses_lanes: ClassVar[bool] = False  # SetInputs.lanes
    uses_funnels: ClassVar[bool] = False  # SetInputs.funnels
    relieves_start: ClassVar[bool] = False  # SetInputs.relief (constraints.start_relief_s)
    # Real-time iteration (SemanticMPC._solve_set): cold-start rounds, repair rounds and the
    # QP budget per set and step; keep the last unapplied iterate to continue from.
    real_time_iteration: ClassVar[bool] = False
    # Set by build / make_solver: the constraint bounds and the solver kind ("ipopt", "sqp").
    lbg: np.ndarray
    ubg: np.ndarray
    kind: str
    # MPCConfig fields the formulation sets (the paper's own settings), and the additions
    # available to it by name ("paper+traffic"): each ``{group: {field: value}}``.
    config_overrides: ClassVar[dict[str, dict[str, Any]]] = {}
    additions: ClassVar[dict[str, dict[str, dict[str, Any]]]] = {}

    @classmethod
    def configure(cls, config: MPCConfig, additions: Sequence[str] = ()) -> MPCConfig:
        """``config`` with the formulation's own settings, then each addition's, applied.

        Example:
            >>> from controllers.mpc.formulations import formulation_class
            >>> formulation_class("fast").configure(MPCConfig()) == MPCConfig()
            True
        """
        for name in additions:
            if name not in cls.additions:
                raise ValueError(
                    f"formulation {cls.name!r} has no addition {name!r}; "
                    f"known: {tuple(sorted(cls.additions))}"
                )
        config = config.with_changes(cls.config_overrides)
        for name in additions:
            config = config.with_changes(cls.additions[name])
        return config

    def __new__(cls, shape: ProblemShape, *args: Any, **kwargs: Any) -> CompiledProblem:
        if cls is CompiledProblem:
            from controllers.mpc.formulations import formulation_class

            cls = formulation_class(shape.formulation)
        return super().__new__(cls)

    def __init__(self, shape: ProblemShape, config: MPCConfig, robot: RobotParams) -> None:
        t0 = time.perf_counter()
        self.shape, self.cfg, self.robot = shape, config, robot
        self.pairs = _pairs(shape.n_agents)
        self.layout = _Layout()
        self._w_parts: list[ca.SX] = []
        self._extra_syms: dict[tuple[str, int], ca.SX] = {}
        self.param_layout: list[tuple[str, int]] = []
        nlp = self.build()
        self.solver = self.make_solver(nlp)
        self.build_time_s = time.perf_counter() - t0

    # ------------------------------------------------------------------ the interface
    def build(self) -> dict[str, Any]:
        """The NLP ``{x, p, f, g}`` for ``self.shape``; sets ``param_layout``, ``lbg``,
        ``ubg`` and the decision-vector layout."""
        raise NotImplementedError

    def make_solver(self, nlp: dict[str, Any]) -> ca.Function:
        """The CasADi solver of ``nlp``; sets ``self.kind`` (``"ipopt"`` or ``"sqp"``)."""
        raise NotImplementedError

    def pack_parts(self, inp: SetInputs) -> dict[str, np.ndarray]:
        """``{parameter name: flat values}`` for every name of ``param_layout``."""
        raise NotImplementedError

    def bounds_extra(
        self, inp: SetInputs, lbx: np.ndarray, ubx: np.ndarray, w0: np.ndarray
    ) -> None:
        """Bounds and guess of the formulation's own variables (in place)."""

    def hard_violation(self, xs: np.ndarray, inp: SetInputs) -> float:
        """Deepest intrusion inside ``r_v`` of a plan ``xs (A,N+1,4)`` on the true geometry, at
        the positions 1..N (where the constraints are imposed)."""
        return hard_radius_violation(
            xs[:, :, :2], inp.pieces, self.robot.mpc_radius_m, midpoints=False
        )

    def recover(self, inp: SetInputs, us: np.ndarray) -> tuple[np.ndarray, float, bool, str] | None:
        """A plan for a solve that failed with its iterate violating the constraints:
        ``(xs, hard violation, usable, note)``, or None (nothing to offer)."""
        return None

    # ------------------------------------------------------------------ parameters
    def _declare(self, name: str, sym: ca.SX) -> ca.SX:
        """Append parameter ``name`` to the layout; returns its vectorised symbol."""
        v = ca.vec(sym)
        self.param_layout.append((name, int(v.numel())))
        return v

    def pack(self, inp: SetInputs) -> np.ndarray:
        """The parameter vector of ``inp``, in ``param_layout`` order (sizes checked)."""
        parts = self.pack_parts(inp)
        out = []
        for name, size in self.param_layout:
            if name not in parts:
                raise ValueError(f"{type(self).__name__}.pack: parameter {name!r} missing")
            v = np.asarray(parts[name], dtype=float).reshape(-1)
            if v.size != size:
                raise ValueError(
                    f"{type(self).__name__}.pack: parameter {name!r} has {v.size} values, "
                    f"the layout {size}"
                )
            out.append(v)
        return np.concatenate(out)

    # ------------------------------------------------------------------ common pieces
    def _agent_blocks(self, i: int, extra: list[tuple[str, int]]) -> tuple[ca.SX, ca.SX]:
        N = self.cfg.horizon.steps
        u = ca.SX.sym(f"u{i}", 2, N)
        x = ca.SX.sym(f"x{i}", 4, N)  # x_1 .. x_N (x_0 is a parameter, eq. (3))
        self.layout.add("u", i, 2 * N)
        self.layout.add("x", i, 4 * N)
        syms = [ca.vec(u), ca.vec(x)]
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
        f = ca.Function(
            "f", [s_, a_], [rk4_step(s_, a_, cfg.horizon.step_s, cfg.horizon.rk4_substeps)]
        )
        fmap = f.map(cfg.horizon.steps)
        g = ca.vec(x - fmap(xs[:, :-1], u))  # eq. (2)
        r = ca.DM(cfg.costs.r_input)
        cost = ca.sum2(ca.sum1((u**2) * ca.repmat(r, 1, cfg.horizon.steps)))  # eq. (8)
        return g, cost

    def _terminal_cost(self, x_n: ca.SX, ob: ca.SX, funnel: ca.SX | None = None) -> Expr:
        # eq. (9): Σ_o w_o [Q d² + q d], d = c - n·p_N (> 0 while the line is ahead).
        cost: Expr = 0
        for o in range(self.shape.n_objectives):
            nx, ny, c, w = ob[4 * o], ob[4 * o + 1], ob[4 * o + 2], ob[4 * o + 3]
            d = c - (nx * x_n[0] + ny * x_n[1])
            if funnel is not None:
                d += self._funnel(x_n, nx, ny, d, funnel[3 * o : 3 * o + 3])
            cost += w * (self.cfg.costs.q_quadratic * d**2 + self.cfg.costs.q_linear * d)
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
        soft = cfg.costs.funnel_smoothing_m * ca.log1p(
            ca.exp(beside / cfg.costs.funnel_smoothing_m)
        )
        gate = 1.0 / (1.0 + ca.exp(-d / cfg.costs.funnel_smoothing_m))
        return gate * soft

    def _stage_progress(self, x_k: ca.SX, ob: ca.SX) -> Expr:
        """The linear part of eq. (9) at an intermediate position: ``Σ_o w_o q d_o``."""
        cost: Expr = 0
        for o in range(self.shape.n_objectives):
            nx, ny, c, w = ob[4 * o], ob[4 * o + 1], ob[4 * o + 2], ob[4 * o + 3]
            cost += w * self.cfg.costs.q_linear * (c - (nx * x_k[0] + ny * x_k[1]))
        return cost

    def _progress_cost(self, x: ca.SX, ob: ca.SX, funnel: ca.SX | None = None) -> Expr:
        """``n_i`` of eq. (7)/(9): at the last prediction step only (``"terminal"``, the text's
        reading) or at every step (``"all"``, eq. (7) read literally)."""
        n = x.shape[1]
        if self.cfg.costs.progress_cost_stages == "all":
            return sum(self._terminal_cost(x[:, k], ob) for k in range(n))
        cost = self._terminal_cost(x[:, n - 1], ob, funnel)
        w = self.cfg.costs.progress_stage_weight
        if w > 0.0:
            # Our addition (MPCConfig.costs.progress_stage_weight): earlier progress is cheaper.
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
        delta = cfg.costs.goal_smoothing_m

        def rho(k: int) -> tuple[ca.SX, ca.SX]:
            r2 = (x[0, k] - goal[0]) ** 2 + (x[1, k] - goal[1]) ** 2
            return ca.sqrt(r2 + delta**2) - delta, r2

        rho_n, r2_n = rho(n - 1)
        cost = goal[4] * (cfg.costs.q_quadratic * r2_n + cfg.costs.q_linear * rho_n)
        heading = goal[2] * ca.cos(x[2, n - 1]) + goal[3] * ca.sin(x[2, n - 1])
        cost += goal[5] * cfg.costs.q_linear * (1.0 - heading)
        w = cfg.costs.progress_stage_weight
        if w > 0.0:
            cost += (w / n) * goal[4] * cfg.costs.q_linear * sum(rho(k)[0] for k in range(n - 1))
        return cost

    def _slack_cost(self, s: ca.SX, hard: bool) -> ca.SX:
        """Linear plus quadratic penalty of a soft (or, fast formulation, hard) slack."""
        cfg = self.cfg
        if hard:
            return cfg.costs.hard_weight_linear * ca.sum1(
                s
            ) + cfg.costs.hard_weight_quadratic * ca.sumsqr(s)
        return cfg.costs.soft_weight_linear * ca.sum1(
            s
        ) + cfg.costs.soft_weight_quadratic * ca.sumsqr(s)

    @staticmethod
    def _ipopt_options(max_iter: int) -> dict[str, Any]:
        """IPOPT through CasADi, silent, never raising on failure (the status says it)."""
        return {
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

    # ------------------------------------------------------------------ solve
    def bounds_and_guess(self, inp: SetInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``lbx, ubx, w0``: input bounds, speed limits (bounds on ``v``), slack bounds and the
        guess of the shifted plan; the formulation's own blocks by :meth:`bounds_extra`."""
        sh, N, rb = self.shape, self.cfg.horizon.steps, self.robot
        lay = self.layout
        lbx = np.full(lay.n_w, -_INF)
        ubx = np.full(lay.n_w, _INF)
        w0 = np.zeros(lay.n_w)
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
            lbx[lay.sl("sw", i)] = 0.0
        for j in range(len(self.pairs)):
            lbx[lay.sl("sp", j)] = 0.0
        self.bounds_extra(inp, lbx, ubx, w0)
        return lbx, ubx, w0

    def unpack(self, w: np.ndarray, inp: SetInputs) -> tuple[np.ndarray, np.ndarray]:
        """States ``(A,N+1,4)`` (with ``inp.x0``) and inputs ``(A,N,2)`` of a decision vector."""
        A, N = self.shape.n_agents, self.cfg.horizon.steps
        xs = np.empty((A, N + 1, 4))
        us = np.empty((A, N, 2))
        lay = self.layout
        for i in range(A):
            xs[i, 0] = inp.x0[i]
            xs[i, 1:] = w[lay.sl("x", i)].reshape(N, 4)
            us[i] = w[lay.sl("u", i)].reshape(N, 2)
        return xs, us

    def solve(
        self, inp: SetInputs, warm: SetSolution | None = None, max_qp: int | None = None
    ) -> SetSolution:
        """Solve once; never raises on solver trouble (the status says what happened).

        SQP: one call of ``MPCConfig.solver.sqp_iter_per_call`` iterations (QPs), continued from its
        iterate while it still violates the constraints, up to ``solver.continuations`` more
        calls and ``max_qp`` QPs in all (None: no cap).
        """
        t0 = time.perf_counter()
        p = self.pack(inp)
        lbx, ubx, w0 = self.bounds_and_guess(inp)
        lbg = self.lbg
        args: dict[str, Any] = {
            "x0": w0,
            "p": p,
            "lbx": lbx,
            "ubx": ubx,
            "lbg": lbg,
            "ubg": self.ubg,
        }
        if warm is not None and warm.lam_g is not None and warm.lam_g.size == self.lbg.size:
            args["lam_g0"] = warm.lam_g
            args["lam_x0"] = warm.lam_x
        tol = self.cfg.solver.inexact_tol
        try:
            iters, res = 0, None
            n_calls = 1 + (self.cfg.solver.continuations if self.kind == "sqp" else 0)
            for _call in range(n_calls):
                if res is not None:
                    if max_qp is not None and iters + self.cfg.solver.sqp_iter_per_call > max_qp:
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
            assert res is not None  # n_calls >= 1
            w = np.asarray(res["x"]).reshape(-1)
            solver_status = str(stats.get("return_status", "unknown"))
            lam_x = np.asarray(res["lam_x"]).reshape(-1)
            lam_g = np.asarray(res["lam_g"]).reshape(-1)
        except Exception as exc:  # a solver failure is a value (the status), not a crash
            w, ok, solver_status, iters, lam_x, lam_g = (
                w0,
                False,
                f"exception: {exc}",
                -1,
                None,
                None,
            )
            viol = _INF
        xs, us = self.unpack(w, inp)
        finite = bool(np.all(np.isfinite(w))) and np.isfinite(viol)
        hard = self.hard_violation(xs, inp) if finite else _INF
        # A converged solve is "ok"; a non-converged iterate that satisfies the constraints
        # (dynamics defect, walls, agents) to MPCConfig.solver.inexact_tol is "inexact" and still
        # applied; the rest goes to the caller's fallback.
        if not finite:
            status = SolveStatus.SOLVER_FAILED
        elif hard > self.cfg.constraints.hard_violation_tol_m or "nfeasible" in solver_status:
            status = SolveStatus.INFEASIBLE
        elif ok and viol <= tol:
            status = SolveStatus.OK
        elif viol <= tol:
            status = SolveStatus.INEXACT
        else:
            status = SolveStatus.SOLVER_FAILED
            rec = self.recover(inp, us)
            if rec is not None:
                xs, hard, usable, note = rec
                if usable:
                    status = SolveStatus.INEXACT
                solver_status += note
        start, depth = 0.0, None
        if inp.relief is not None:
            start = inp.relief.depth_m
            if status is SolveStatus.INFEASIBLE and start > 0.0:
                depth = self.hard_violation(xs, replace(inp, relief=None))
        elif status is SolveStatus.INFEASIBLE:  # how far inside the agents are already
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
            depth_m=depth,
            lam_x=lam_x,
            lam_g=lam_g,
            w=w,
        )

    def dynamics_defect(self, sol: SetSolution) -> float:
        """Max |x_{k+1} - f(x_k, u_k)| of a solution (0 for a converged solve)."""
        err = 0.0
        for k in range(self.cfg.horizon.steps):
            nxt = rk4_numpy(
                sol.x[:, k], sol.u[:, k], self.cfg.horizon.step_s, self.cfg.horizon.rk4_substeps
            )
            err = max(err, float(np.max(np.abs(nxt - sol.x[:, k + 1]))))
        return err
