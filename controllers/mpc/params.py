"""Configuration of the semantic MPC (paper, Table I).

Robot limits and radii are *not* repeated here: they are read from
:class:`semnav_env.robot.RobotParams`, the single source of robot parameters. This dataclass
holds what belongs to the controller only: horizon, step, weights, solver settings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True, kw_only=True)
class MPCConfig:
    """Semantic MPC parameters, Table I of the paper unless marked otherwise.

    Example:
        >>> cfg = MPCConfig()
        >>> (cfg.horizon_steps, cfg.step_s, cfg.r_input)
        (25, 0.5, (0.05, 0.5))
        >>> MPCConfig(horizon_steps=10).horizon_steps
        10
    """

    horizon_steps: int = 25  # N_t
    step_s: float = 0.5  # ΔT, prediction time step [s]
    r_input: tuple[float, float] = (0.05, 0.5)  # R = diag(r_a, r_omega), eq. (8)
    q_quadratic: float = 1.0  # Q of the terminal progress cost, eq. (9)
    q_linear: float = 10.0  # q of the terminal progress cost, eq. (9)
    semantic_horizon: int = 2  # N_h (Algorithm 1)
    coordination_horizon: int = 1  # N_hA (Algorithm 2)
    # Not in the paper: areas thinner than this (a door area) do not count towards N_hA
    # (controllers.coordination.Dynamic); None: 2 r_soft; 0: the paper's reading.
    coordination_min_depth_m: float | None = None
    ipopt_max_iter: int = 150  # the paper's IPOPT setting (Implementation)
    # Paper formulation: IPOPT options on top of IPOPT's defaults and max_iter (the paper's
    # do-mpc set-up passes no others); the "tuned" addition (paper+tuned) sets ours.
    paper_ipopt_options: dict = field(default_factory=dict)

    # Eq. (7) sums n_i inside the sum over k, the text calls it a final cost: "terminal"
    # (default, the text) or "all" (eq. (7) literally).
    progress_cost_stages: str = "terminal"
    # Not in the paper: in addition to the terminal cost, every predicted position k = 1..N-1
    # pays ``progress_stage_weight / N * n_i(x_k)`` (the same eq. (9) cost, the same weights
    # w_o). It makes *arriving earlier* cheaper: with the terminal cost alone the timing is
    # free once the target is reachable within the horizon and the input cost makes the plan
    # crawl (the colleague's scenario 4: 162 steps against the paper's ~100). Normalised by N
    # so the terminal cost stays the dominant term and the scaling against the soft-constraint
    # penalties is unchanged. 0 gives the paper's cost exactly.
    progress_stage_weight: float = 1.0
    # Not in the paper (fast formulation): keep right in corridors. Every predicted position
    # k = 1..N in a corridor (an area with two interfaces) pays lane_weight * e², e its lateral
    # offset from a lane lane_offset_m right of the corridor's centre line (less where the
    # corridor is too narrow to keep r_soft from the wall). Two robots meeting head-on then
    # pass on their right-hand sides, and one waiting at a junction's stop line waits on its
    # side instead of in the middle (measured: the squeeze past a waiting robot was most of
    # the infeasible runs of scenario 4). 0 disables it.
    lane_weight: float = 1.0
    lane_offset_m: float = 0.45

    # Not in the paper: a goal pose at a route's end (scenario ``goal``) is pulled to by the
    # pseudo-Huber distance sqrt(r² + δ²) - δ, smooth within this δ of the goal [m].
    goal_smoothing_m: float = 0.25
    goal_heading_weight: float = 1.0  # w_θ of a goal with a heading (times q)

    # Not in the paper (fast formulation): the hyperplane of a static piece that stands across
    # the way (its normal opposes the direction of travel) is turned towards the side with the
    # wider gap, as far as the shifted plan keeps r_soft from it (geometry.open_hyperplanes);
    # square-on it closes the free space and the plan stalls in front of the piece (an
    # obstacle in the lane, the wall beside a door, the inner corner of an L-shaped room).
    open_hyperplanes: bool = True
    # Not in the paper (fast formulation): the terminal progress cost measures the distance to
    # each objective's *segment* (plus how far the last position lies beside it, while the
    # line is ahead; CompiledProblem._funnel), smoothed over this length [m]. False: the
    # paper's distance to the infinite line.
    objective_funnel: bool = True
    funnel_smoothing_m: float = 0.1

    # --- not in the paper: our choices, documented -------------------------------------------
    rk4_substeps: int = 2  # RK4 substeps per ΔT of the prediction model (error < 1e-4 m)
    soft_weight_linear: float = 100.0  # penalty on the soft-constraint slack [1/m]
    soft_weight_quadratic: float = 1000.0  # [1/m^2]
    hard_weight_linear: float = 1.0e4  # fast formulation: exact L1 penalty on hard violation
    hard_weight_quadratic: float = 1.0e4
    hard_violation_tol_m: float = 1.0e-3  # above this the solve is reported "infeasible"
    # Fast formulation: each position is constrained by the hyperplanes of the two prediction
    # segments it ends/starts, so the whole chord between samples is kept clear (see README of
    # controllers/mpc: the paper's collisions "between sample points").
    segment_constraints: bool = True
    # fast, cold start: rounds of (re-)linearisation; for a joint set the first is each agent
    # planned alone (cheap), the second the joint problem from those plans (3 measured no
    # better over 24 runs of scenarios 3-4, and 60-100 ms slower at the first step).
    first_solve_rounds: int = 2
    repair_rounds: int = 1  # fast: extra re-linearisations when a round is not ok/inexact
    fast_solver: str = "sqp"  # "sqp" (CasADi sqpmethod over a sparse QP) or "ipopt"
    fast_qpsol: str = "piqp"  # QP solver of the SQP loop (measured: piqp best)
    # QP Hessian of the SQP loop: "gauss-newton" (the objective's Hessian only, PSD: convex
    # QPs) or "exact" (the Lagrangian's, convexified by regularisation).
    # Measured: gauss-newton cycles here (the objective is nearly linear, the curvature that
    # matters is the dynamics'), "regularize" damps every step; per-block eigen-clip of the
    # exact Hessian (blocks (x_k, u_k)) converges in 1-3 iterations from the shifted plan.
    fast_hessian: str = "eigen-clip"
    fast_hessian_reg: float = 0.0  # gauss-newton: + this * I (Levenberg-Marquardt damping)
    fast_max_iter_ls: int = 3  # SQP line-search backtracking steps (CasADi's default 3)
    # PIQP's iteration cap (its default is 250): an ill-conditioned QP near a tight passing
    # otherwise took 40 ms instead of ~10 at 4 agents; 30 changed no outcome in 24 runs of
    # scenarios 3 and 4 (always, dynamic).
    piqp_options: dict = field(default_factory=lambda: {"max_iter": 30})
    fast_continuations: int = 1  # fast/sqp: re-call the solver from a still-infeasible iterate
    # Real-time budget (fast/sqp): SQP iterations (= QP solves) per solver call, and the cap on
    # QP solves per coordinating set and control step over continuations and repair rounds (a
    # usable first result is applied at once; the best usable one otherwise; see
    # SemanticMPC._solve_set). Measured over 25 runs of scenarios 3-4 x always/dynamic, with
    # unconverged iterates applied as their rolled-out inputs: 3 / 9 against 6 / 12 changes no
    # completion or collision, QPs per step 3.6 -> 2.7, worst step after the cold start about
    # 25% lower, runs with a failed solve 0,1,0,0 -> 1,1,0,0; 2 / 6 fails more (scenario 3
    # dynamic, 4 runs: 2 runs with a failed solve against 0).
    sqp_iter_per_call: int = 3
    # SQP stopping rule (fast/sqp): stop at the first iterate after at least one QP whose
    # constraint violation (dynamics defect, linearised walls and agents) is below sqp_tol_pr
    # [m] and whose dual infeasibility is below sqp_tol_du. The default does not wait for
    # optimality: a real-time iteration, the next steps refine the shifted plan. Measured over
    # 25 runs each of scenarios 2-4 x always/dynamic against a dual tolerance of 1e-2: QP
    # solves per step 2.6 -> 2.3 (always, scenario 4), the same completions, no collision.
    sqp_tol_pr: float = 1.0e-4
    sqp_tol_du: float = math.inf
    qp_budget: int = 9
    qp_budget_cold: int = 18  # the first step (cold start, first_solve_rounds re-linearisations)
    # A non-converged iterate is applied ("inexact") when its constraint violation (dynamics
    # defect, walls, agents) is below this [m]: small against r_v - footprint = 0.1 m.
    inexact_tol: float = 5.0e-3
    fast_max_iter: int = 6  # fast/ipopt: IPOPT iterations per round (sqp: see qp_budget)
    # boundary slots are padded to a multiple of this (shapes are precompiled at reset, so
    # small multiples cost compile time only; 8 kept ~12% inert wall rows in scenario 4)
    slot_multiple: int = 2
    objective_multiple: int = 4  # objective slots are padded to a multiple of this
    # An agent whose shifted plan stands still (|v| below this everywhere) and that no stop line
    # holds is warm-started by turning towards its objective (to within stall_heading_rad) and
    # creeping forward at stall_creep_mps (SemanticMPC._turn_guess: the SQP's v = 0 stall).
    stall_speed_mps: float = 0.05
    stall_heading_rad: float = 0.3
    stall_creep_mps: float = 0.3
    fallback_max_age_steps: int = 8  # reuse a previous plan for at most this many control steps
    # After this many consecutive control steps on the fallback, an agent's next solve starts
    # afresh from where it stands (a cold start, turned towards its way when standing) instead
    # of from its last failed iterate: the same iterate from the same braked state failed the
    # same way for good (a robot beside a door's jamb). None: never.
    fresh_start_after_failures: int | None = 4
    # Junction right of way (not in the paper, see controllers/mpc/traffic.py): an agent about
    # to enter a junction (an area with >= 3 interfaces) that another agent holds from a
    # different side treats its entry interface as a virtual boundary until the junction is
    # free. Grants are first come, first served, and bind the whole fleet unless the strategy
    # shares none (never).
    junction_yield: bool = True
    junction_min_interfaces: int = 3
    # An area with two interfaces whose free width is below this is a narrow passage, granted
    # like a junction (traffic.free_width); None: 4 r_soft, two robots abreast. 0 disables.
    passing_width_m: float | None = None
    # An area with >= junction_min_interfaces interfaces is a junction only when its largest
    # inscribed circle is narrower than this (None: 1.5 passing widths, 6 r_soft): robots can
    # go round each other in an open hall's cells.
    junction_max_size_m: float | None = None
    junction_commit_margin_m: float = 0.3  # closer than braking distance + r_soft + this: go
    # Not in the paper: a coordinating set larger than this is solved as groups of at most
    # this size, each avoiding the nearest robots of earlier groups along their shifted plans
    # (SemanticMPC._solve_groups, measured there; not under "always"). None (default): every
    # set is one problem.
    max_set_size: int | None = None
    peer_slots: int = 3  # robots of earlier groups a robot avoids as moving discs
    peer_range_m: float = 6.0  # ... within this distance
    precompile: bool = True  # compile the shapes the scenario can need at reset
    # Set sizes compiled at reset; larger sets (big fleets) compile when first formed, since
    # compiling every size 1..N at reset takes minutes at 16-32 agents.
    precompile_max_set_size: int = 4
    # Issue 20: the sets of a step solved concurrently by this many worker processes (or Ray
    # actors), each keeping its compiled problems (controllers.mpc.parallel); the actions are
    # the serial solve's. 0 (default): solved one after another in this process.
    solve_workers: int = 0
    solve_backend: str = "process"  # "process" (local workers) or "ray" (actors)
    solve_timeout_s: float = 120.0  # a worker silent this long on one problem is restarted

    def __post_init__(self) -> None:
        checks = {
            "horizon_steps >= 2": self.horizon_steps >= 2,
            "step_s > 0": self.step_s > 0.0,
            "r_input > 0": len(self.r_input) == 2 and min(self.r_input) > 0.0,
            "q_quadratic >= 0": self.q_quadratic >= 0.0,
            "progress_stage_weight >= 0": self.progress_stage_weight >= 0.0,
            "lane_weight >= 0": self.lane_weight >= 0.0,
            "lane_offset_m >= 0": self.lane_offset_m >= 0.0,
            "goal_smoothing_m > 0": self.goal_smoothing_m > 0.0,
            "funnel_smoothing_m > 0": self.funnel_smoothing_m > 0.0,
            "goal_heading_weight >= 0": self.goal_heading_weight >= 0.0,
            "semantic_horizon >= 0": self.semantic_horizon >= 0,
            "coordination_horizon >= 0": self.coordination_horizon >= 0,
            "ipopt_max_iter >= 1": self.ipopt_max_iter >= 1,
            "rk4_substeps >= 1": self.rk4_substeps >= 1,
            "precompile_max_set_size >= 1": self.precompile_max_set_size >= 1,
            "max_set_size is None or >= 1": self.max_set_size is None or self.max_set_size >= 1,
            "peer_slots >= 0": self.peer_slots >= 0,
            "first_solve_rounds >= 1": self.first_solve_rounds >= 1,
            "sqp_iter_per_call >= 1": self.sqp_iter_per_call >= 1,
            "qp_budget >= sqp_iter_per_call": self.qp_budget >= self.sqp_iter_per_call,
            "sqp_tol_pr > 0": self.sqp_tol_pr > 0.0,
            "sqp_tol_du > 0": self.sqp_tol_du > 0.0,
            "progress_cost_stages in (terminal, all)": self.progress_cost_stages
            in ("terminal", "all"),
            "fast_hessian is a known strategy": self.fast_hessian
            in ("gauss-newton", "eigen-clip", "eigen-reflect", "regularize"),
            "fast_solver in (sqp, ipopt)": self.fast_solver in ("sqp", "ipopt"),
            "slot_multiple >= 1": self.slot_multiple >= 1,
            "objective_multiple >= 1": self.objective_multiple >= 1,
            "solve_workers >= 0": self.solve_workers >= 0,
            "solve_backend in (process, ray)": self.solve_backend in ("process", "ray"),
            "solve_timeout_s > 0": self.solve_timeout_s > 0.0,
        }
        failed = [name for name, ok in checks.items() if not ok]
        if failed:
            raise ValueError(f"MPCConfig: violated {', '.join(failed)} in {self!r}")
