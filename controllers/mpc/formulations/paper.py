"""``paper``: the paper's formulation, hyperplanes as decision variables, solved by IPOPT.

For every agent, relevant boundary (convex piece) and prediction step a hyperplane ``(a, b)``
is a decision variable with ``a·v - b >= 0`` for the piece's vertices, ``a·p_k - b <= -r_v``
and ``||a|| <= 1`` (eq. (10)-(12)); agent-agent ``||p_i - p_j||² >= (2 r_v)²``; both
augmented with soft constraints at ``r_soft``. IPOPT, ``max_iter`` 150 (Implementation).
Unused piece slots and padding vertices are inert through a zero mask (and held strictly
inactive, see ``build``); the hyperplanes of unused slots are fixed by their bounds.
"""

from __future__ import annotations

from typing import Any, ClassVar

import casadi as ca
import numpy as np

from controllers.mpc.formulations.base import _INF, GOAL_ROW, CompiledProblem, Expr, SetInputs
from controllers.mpc.params import Options

TUNED_IPOPT: Options = (
    ("tol", 1e-6),
    ("acceptable_tol", 1e-3),
    ("acceptable_iter", 5),
    ("acceptable_constr_viol_tol", 1e-3),
    ("mu_strategy", "adaptive"),
    ("warm_start_init_point", "yes"),
    ("warm_start_bound_push", 1e-5),
    ("warm_start_mult_bound_push", 1e-5),
    ("bound_push", 1e-5),
    ("nlp_scaling_method", "gradient-based"),
)


class PaperFormulation(CompiledProblem):
    """Eq. (10)-(12) with hyperplane variables per agent, piece and step; IPOPT.

    Example:
        >>> from controllers.mpc.formulations import ProblemShape
        >>> from controllers.mpc.params import MPCConfig
        >>> from semnav_env.robot import RobotParams
        >>> prob = PaperFormulation(ProblemShape("paper", 1, 2, 4, 4), MPCConfig(), RobotParams())
        >>> [name for name, _ in prob.param_layout]
        ['x0', 'vertex_x0', 'vertex_y0', 'vertex_mask0', 'mask', 'r_soft', 'objectives', 'goals']
    """

    name = "paper"
    needs_vertices = True
    # As the paper wrote it: the terminal cost eq. (9) alone (no stage progress term), no
    # junction stop lines, Algorithm 2's sets as they are, IPOPT's defaults and max_iter 150
    # (the paper's do-mpc set-up).
    config_overrides: ClassVar[dict[str, dict[str, Any]]] = {
        "costs": {"progress_stage_weight": 0.0},
        "traffic": {"right_of_way": False},
        "sets": {"plan_merge_s": None, "solve_apart_m": None},
        "paper_ipopt": {"options": ()},
    }
    additions: ClassVar[dict[str, dict[str, dict[str, Any]]]] = {
        # junction right of way: stop lines as virtual boundaries (controllers/mpc/traffic.py)
        "traffic": {"traffic": {"right_of_way": True}},
        # sets whose plans meet are solved as one (SemanticMPC._merge_meeting)
        "merge": {"sets": {"plan_merge_s": 4.0}},
        # earlier progress is cheaper: eq. (9)'s linear term at every step (MPCConfig)
        "stage": {"costs": {"progress_stage_weight": 1.0}},
        # the IPOPT options this formulation had before issue 15 (warm start, adaptive mu)
        "tuned": {"paper_ipopt": {"options": TUNED_IPOPT}},
    }

    def build(self) -> dict[str, Any]:
        sh, cfg, rb = self.shape, self.cfg, self.robot
        A, S, n_obj, V, N = (
            sh.n_agents,
            sh.n_slots,
            sh.n_objectives,
            sh.n_vertices,
            cfg.horizon.steps,
        )
        p_x0 = ca.SX.sym("x0", 4, A)
        p_vx = [ca.SX.sym(f"vx{i}", S, V) for i in range(A)]
        p_vy = [ca.SX.sym(f"vy{i}", S, V) for i in range(A)]
        p_mask = ca.SX.sym("mask", S, A)
        # 1 for a piece's own vertices, 0 for the repeats that pad it to V (pad_pieces)
        p_vm = [ca.SX.sym(f"vmask{i}", S, V) for i in range(A)]
        p_rs = ca.SX.sym("rsoft", A)
        p_ob = ca.SX.sym("ob", 4 * n_obj, A)
        p_goal = ca.SX.sym("goal", GOAL_ROW, A)
        d = self._declare
        params = [d("x0", p_x0)]
        for i in range(A):
            params += [d(f"vertex_x{i}", p_vx[i]), d(f"vertex_y{i}", p_vy[i])]
            params.append(d(f"vertex_mask{i}", p_vm[i]))
        params += [d("mask", p_mask), d("r_soft", p_rs), d("objectives", p_ob)]
        params.append(d("goals", p_goal))
        r_v = rb.mpc_radius_m
        g_dyn: list[ca.SX] = []
        g_ineq: list[ca.SX] = []  # all written as g <= 0
        g_norm: list[ca.SX] = []
        cost: Expr = 0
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
                mv = ca.repmat(p_vm[i][:, v], 1, N)
                # Unused slots and padding vertices (mv = 0): -1 <= 0, strictly inactive. A
                # constant 0 row would hold its slack on the bound (a zero Jacobian row), and
                # a repeated vertex is a duplicate row (a rank-deficient Jacobian): measured,
                # either keeps IPOPT from converging in 150 iterations from a cold start.
                g_ineq.append(ca.vec(-(ax * vx + ay * vy - b) * mv - (1 - mv)))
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

    def make_solver(self, nlp: dict[str, Any]) -> ca.Function:
        # IPOPT's defaults (MUMPS; the paper's MA27 is not on PyPI), the paper's max_iter,
        # silent; MPCConfig.paper_ipopt.options on top (paper+tuned: TUNED_IPOPT).
        opts: dict[str, Any] = {
            "expand": True,
            "print_time": False,
            "error_on_fail": False,
            "ipopt": {
                "max_iter": self.cfg.paper_ipopt.max_iter,
                "print_level": 0,
                "sb": "yes",
                **dict(self.cfg.paper_ipopt.options),
            },
        }
        self.kind = "ipopt"
        return ca.nlpsol("mpc", "ipopt", nlp, opts)

    def pack_parts(self, inp: SetInputs) -> dict[str, np.ndarray]:
        A, n_obj = self.shape.n_agents, self.shape.n_objectives
        parts = {"x0": inp.x0.T.reshape(-1, order="F")}
        mask = ~np.isnan(inp.pieces[:, :, 0, 0])  # (A,S)
        verts = np.nan_to_num(inp.pieces)
        # a vertex equal to the one before it pads the piece (pad_pieces repeats the last)
        vmask = mask[:, :, None] & np.ones(verts.shape[:3], dtype=bool)
        vmask[:, :, 1:] &= np.any(verts[:, :, 1:] != verts[:, :, :-1], axis=-1)
        for i in range(A):
            parts[f"vertex_x{i}"] = verts[i, :, :, 0].reshape(-1, order="F")
            parts[f"vertex_y{i}"] = verts[i, :, :, 1].reshape(-1, order="F")
            parts[f"vertex_mask{i}"] = vmask[i].astype(float).reshape(-1, order="F")
        parts["mask"] = mask.T.astype(float).reshape(-1, order="F")
        parts["r_soft"] = inp.r_soft
        parts["objectives"] = inp.objectives.reshape(A, 4 * n_obj).T.reshape(-1, order="F")
        goals = inp.goals if inp.goals is not None else np.zeros((A, GOAL_ROW))
        parts["goals"] = goals.reshape(-1)  # (A,6) row-major = vec of (6,A)
        return parts

    def bounds_extra(
        self, inp: SetInputs, lbx: np.ndarray, ubx: np.ndarray, w0: np.ndarray
    ) -> None:
        lay, N = self.layout, self.cfg.horizon.steps
        for i in range(self.shape.n_agents):
            if inp.wall_normal is not None:
                assert inp.wall_offset is not None  # given with the normals
                # Warm start of a, b from the numpy hyperplanes: a = -n, b = -support.
                nrm = inp.wall_normal[i]  # (N,S,2)
                w0[lay.sl("ax", i)] = -nrm[:, :, 0].T.reshape(-1, order="F")
                w0[lay.sl("ay", i)] = -nrm[:, :, 1].T.reshape(-1, order="F")
                fin = np.isfinite(inp.wall_offset[i])
                sup = np.where(fin, inp.wall_offset[i], 0.0) - inp.r_soft[i]
                w0[lay.sl("b", i)] = np.where(fin, -sup, 0.0).T.reshape(-1, order="F")
            # Unused slots: a = 0, b = 1 fixed (every row then holds; IPOPT drops fixed
            # variables). Free, they are variables the cost never sees (a singular Hessian
            # block) started on the boundary a·p - b = 0.
            unused = np.repeat(np.isnan(inp.pieces[i, :, 0, 0])[:, None], N, axis=1)
            idx = np.flatnonzero(unused.reshape(-1, order="F"))
            for name, value in (("ax", 0.0), ("ay", 0.0), ("b", 1.0)):
                start = lay.blocks[(name, i)][0]
                lbx[start + idx] = ubx[start + idx] = w0[start + idx] = value
