"""``fast`` (default): hyperplanes fixed from the shifted plan, an SQP real-time iteration.

The hyperplanes are not optimised: they are computed in numpy from the shifted previous plan
(:func:`controllers.mpc.geometry.separating_hyperplanes`) and enter as *parameters* of linear
constraints ``n·p >= support + r``; the agent-agent constraints are linearised the same way
(``n·(p_i - p_j) >= r_i + r_j``, conservative for a unit ``n``). Each constraint is imposed on
both ends of its prediction segment, so the chord between two samples stays clear too. The
hard radius is enforced by bounding the soft slack (``0 <= s <= r_soft - r_v``) and a heavily
penalised, normally zero, "hard" slack keeps the problem always feasible. A plan that comes
inside the hard radius ``r_v`` of a piece or another agent, measured on the true geometry at
the samples and the segment midpoints (:func:`controllers.mpc.geometry.hard_radius_violation`),
is reported as ``infeasible``; a positive hard slack alone is not, since the linearisation is
conservative.

Solved by CasADi's SQP over a sparse QP solver (or IPOPT) warm-started from the shift. An
iterate that runs out of iterations still violating the constraints is replaced by its inputs
rolled out through the model, and applied if that plan keeps the hard radius. Moving obstacles
enter at their predicted pose per step (``SetInputs.piece_offsets``), and positions in
corridors pay a keep-right lane cost (``MPCConfig.traffic.lane_weight``).

Terminal cost (eq. (9)): ``Σ_o w_o [Q d_o² + q d_o]`` at the last predicted position, with
``d_o = c_o - n_o·p_N`` *positive while the objective line is still ahead* (see
:func:`controllers.mpc.geometry.objective_line`), so progress lowers the cost.

Unused slots are inert (zero normal and offset -1, or a zero weight).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from controllers.mpc.formulations.base import _INF, GOAL_ROW, CompiledProblem, Expr, SetInputs
from controllers.mpc.geometry import hard_radius_violation
from controllers.mpc.model import rk4_rollout


class FastFormulation(CompiledProblem):
    """Fixed hyperplanes as parameters, linear wall and agent constraints, SQP over PIQP.

    Example:
        >>> from controllers.mpc.formulations import ProblemShape
        >>> from controllers.mpc.params import MPCConfig
        >>> from semnav_env.robot import RobotParams
        >>> prob = FastFormulation(ProblemShape("fast", 2, 4, 4), MPCConfig(), RobotParams())
        >>> [name for name, _ in prob.param_layout][:4]
        ['x0', 'wall_nx0', 'wall_ny0', 'wall_c0']
    """

    name = "fast"
    segment_hyperplanes = True
    selects_pieces = True
    moving_pieces = True
    opens_hyperplanes = True
    uses_lanes = True
    uses_funnels = True
    real_time_iteration = True
    relieves_start = True

    def build(self) -> dict[str, Any]:
        sh, cfg = self.shape, self.cfg
        A, S, n_obj, N = sh.n_agents, sh.n_slots, sh.n_objectives, cfg.horizon.steps
        P = len(self.pairs)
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
        p_goal = ca.SX.sym("goal", GOAL_ROW, A)
        p_fun = ca.SX.sym("funnel", 3 * n_obj, A)
        d = self._declare
        params = [d("x0", p_x0)]
        for i in range(A):
            params += [d(f"wall_nx{i}", p_wx[i]), d(f"wall_ny{i}", p_wy[i])]
            params.append(d(f"wall_c{i}", p_wc[i]))
        for j in range(P):
            params += [d(f"pair_nx{j}", p_px[j]), d(f"pair_ny{j}", p_py[j])]
        params += [d("pair_c", p_pc), d("objectives", p_ob)]
        params += [d(f"lane{i}", p_lane[i]) for i in range(A)]
        params += [d("goals", p_goal), d("funnels", p_fun)]

        g_dyn, g_wall, g_pair = [], [], []
        cost: Expr = 0
        xs_all = []
        for i in range(A):
            u, x = self._agent_blocks(i, [("sw", N), ("hw", N)])
            sw, hw = self._extra_syms[("sw", i)], self._extra_syms[("hw", i)]
            gd, cu = self._dynamics_and_input_cost(p_x0[:, i], u, x)
            g_dyn.append(gd)
            cost += cu + self._progress_cost(x, p_ob[:, i], p_fun[:, i])
            cost += self._goal_cost(x, p_goal[:, i])
            lat = p_lane[i][0, :] * x[0, :] + p_lane[i][1, :] * x[1, :] - p_lane[i][2, :]
            cost += ca.sum2(p_lane[i][3, :] * lat**2)  # keep right (MPCConfig.traffic)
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

    def _segment_rows(
        self, nx: ca.SX, ny: ca.SX, c: ca.SX, px: ca.SX, py: ca.SX, slack: ca.SX
    ) -> list[ca.SX]:
        """Rows ``n·p - c + slack >= 0``, one hyperplane per prediction segment (columns
        k = 0..N-1): at the segment's end, position k+1 (column k of ``px``), and, with
        ``constraints.segment_constraints``, at its start, position k (k >= 1: x_0 is given)."""
        rows = [ca.vec(nx * px + ny * py - c + slack)]
        if self.cfg.constraints.segment_constraints:
            rows.append(
                ca.vec(nx[:, 1:] * px[:, :-1] + ny[:, 1:] * py[:, :-1] - c[:, 1:] + slack[:, :-1])
            )
        return rows

    def make_solver(self, nlp: dict[str, Any]) -> ca.Function:
        cfg = self.cfg
        if cfg.solver.method == "ipopt":
            opts = self._ipopt_options(cfg.solver.ipopt_iter_per_round)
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
        qp_opts: dict[str, Any] = {"error_on_fail": False}
        if cfg.solver.qpsol == "osqp":
            qp_opts["osqp"] = {
                "verbose": False,
                "eps_abs": 1e-5,
                "eps_rel": 1e-5,
                "max_iter": 4000,
                "polish": True,
            }
            qp_opts["warm_start_primal"] = True
            qp_opts["warm_start_dual"] = True
        elif cfg.solver.qpsol == "piqp":
            qp_opts["piqp"] = {"verbose": False, **dict(cfg.solver.piqp_options)}
        elif cfg.solver.qpsol == "qrqp":
            qp_opts["print_iter"] = False
            qp_opts["print_header"] = False
        opts = {
            "expand": True,
            "print_time": False,
            "error_on_fail": False,
            "qpsol": cfg.solver.qpsol,
            "qpsol_options": qp_opts,
            "max_iter": cfg.solver.sqp_iter_per_call,
            "print_header": False,
            "print_iteration": False,
            "print_status": False,
            "hessian_approximation": "exact",
            "convexify_strategy": "regularize"
            if cfg.solver.hessian == "gauss-newton"
            else cfg.solver.hessian,
            "convexify_margin": 1e-6,
            "tol_pr": cfg.solver.sqp_tol_pr,
            "tol_du": cfg.solver.sqp_tol_du,
            "min_iter": 1,  # a warm start that is already feasible still takes one QP step
            "min_step_size": 1e-6,
            "max_iter_ls": cfg.solver.max_iter_ls,
        }
        if cfg.solver.hessian == "gauss-newton":
            # Gauss-Newton / sequential convex programming: the QP's Hessian is the objective's
            # alone (convex quadratic in the variables for fixed parameters); the dynamics'
            # curvature (sin/cos times multipliers, indefinite) is dropped. PSD by
            # construction, so no convexification and the line search sees descent directions.
            w, p = nlp["x"], nlp["p"]
            lam_f = ca.SX.sym("lam_f")
            lam_g = ca.SX.sym("lam_g", nlp["g"].numel())
            hess = lam_f * ca.hessian(nlp["f"], w)[0]  # sqpmethod wants it full (symmetric)
            if cfg.solver.hessian_reg > 0.0:
                # Levenberg-Marquardt damping: heading and speed carry no cost curvature, so
                # without it the linearised dynamics allow long steps the line search rejects.
                hess = hess + cfg.solver.hessian_reg * ca.SX.eye(w.numel())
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

    def pack_parts(self, inp: SetInputs) -> dict[str, np.ndarray]:
        A, N, n_obj = self.shape.n_agents, self.cfg.horizon.steps, self.shape.n_objectives
        parts = {"x0": inp.x0.T.reshape(-1, order="F")}
        # This formulation's inputs always have hyperplanes.
        assert inp.wall_normal is not None and inp.wall_offset is not None
        assert inp.pair_normal is not None
        for i in range(A):
            # (N,S,·) -> (S,N) column-major flattening
            parts[f"wall_nx{i}"] = inp.wall_normal[i, :, :, 0].T.reshape(-1, order="F")
            parts[f"wall_ny{i}"] = inp.wall_normal[i, :, :, 1].T.reshape(-1, order="F")
            # inert slots: zero normal and offset -1 (0 >= -1 always holds)
            off = np.where(np.isfinite(inp.wall_offset[i]), inp.wall_offset[i], -1.0)
            parts[f"wall_c{i}"] = off.T.reshape(-1, order="F")
        for j in range(len(self.pairs)):
            parts[f"pair_nx{j}"] = inp.pair_normal[j, :, 0]
            parts[f"pair_ny{j}"] = inp.pair_normal[j, :, 1]
        pc = np.array([inp.r_soft[a] + inp.r_soft[b] for a, b in self.pairs])
        parts["pair_c"] = pc if len(pc) else np.zeros(1)
        parts["objectives"] = inp.objectives.reshape(A, 4 * n_obj).T.reshape(-1, order="F")
        lanes = inp.lanes if inp.lanes is not None else np.zeros((A, N, 4))
        for i in range(A):
            parts[f"lane{i}"] = lanes[i].reshape(-1)  # (N,4) row-major = vec of (4,N)
        goals = inp.goals if inp.goals is not None else np.zeros((A, GOAL_ROW))
        parts["goals"] = goals.reshape(-1)  # (A,6) row-major = vec of (6,A)
        funnels = inp.funnels
        if funnels is None:  # no funnel: the paper's infinite lines
            funnels = np.zeros((A, n_obj, 3))
            funnels[..., 2] = 1.0e3
        parts["funnels"] = funnels.reshape(-1)  # (A,n_obj,3) row-major = vec of (3 n_obj, A)
        return parts

    def bounds_extra(
        self, inp: SetInputs, lbx: np.ndarray, ubx: np.ndarray, w0: np.ndarray
    ) -> None:
        lay, r_v = self.layout, self.robot.mpc_radius_m
        # Positions 1..N of an agent that starts inside r_v may keep its start depth for a
        # while (SetInputs.relief): one soft slack per agent and step serves all its slots.
        relief = inp.relief
        held = 0.0 if relief is None else relief.hold(self.cfg.horizon.steps, midpoints=False)
        for i in range(self.shape.n_agents):
            deep = 0.0 if relief is None else float(np.max(relief.walls[i], initial=0.0))
            ubx[lay.sl("sw", i)] = max(inp.r_soft[i] - r_v, 0.0) + deep * held
            lbx[lay.sl("hw", i)] = 0.0
        for j, (a, b) in enumerate(self.pairs):
            deep = 0.0 if relief is None else float(relief.pairs[a, b])
            ubx[lay.sl("sp", j)] = max(inp.r_soft[a] + inp.r_soft[b] - 2 * r_v, 0.0) + deep * held
            lbx[lay.sl("hp", j)] = 0.0

    def hard_violation(self, xs: np.ndarray, inp: SetInputs) -> float:
        return hard_radius_violation(
            xs[:, :, :2],
            inp.pieces,
            self.robot.mpc_radius_m,
            midpoints=self.cfg.constraints.segment_constraints,
            offsets=inp.piece_offsets,
            relief=inp.relief,
        )

    def recover(self, inp: SetInputs, us: np.ndarray) -> tuple[np.ndarray, float, bool, str] | None:
        # Out of iterations with a dynamics defect or a linearised constraint still violated:
        # the iterate's inputs, rolled out through the model, give a plan that is consistent
        # by construction; usable ("inexact") if that plan keeps the hard radius on the true
        # geometry, else still the better point to re-linearise around (a repair round).
        rolled = self._rollout(inp, us)
        hard = self.hard_violation(rolled, inp)
        if hard <= self.cfg.constraints.hard_violation_tol_m:
            return rolled, hard, True, " (inputs rolled out)"
        return rolled, hard, False, " (rolled-out inputs not clear)"

    def _rollout(self, inp: SetInputs, us: np.ndarray) -> np.ndarray:
        """States ``(A, N+1, 4)`` of inputs ``us (A, N, 2)`` from ``inp.x0``, with ``v`` held in
        its bounds as the physics does."""
        cfg = self.cfg
        return rk4_rollout(
            inp.x0,
            us,
            cfg.horizon.step_s,
            cfg.horizon.rk4_substeps,
            self.robot.v_min_mps,
            inp.v_max,
        )
