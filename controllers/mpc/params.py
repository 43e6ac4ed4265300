"""Configuration of the semantic MPC (paper, Table I, and our additions), in frozen groups.

Robot limits and radii are *not* repeated here: they are read from
:class:`semnav_env.robot.RobotParams`, the single source of robot parameters. ``MPCConfig``
holds what belongs to the controller only, one group per concern. Why each default is what it
is (the measurements behind it) is in ``controllers/mpc/NOTES.md``.

A configuration is built from the groups (``MPCConfig(solver=Solver(qp_budget=6))``) or, from
JSON or a command line, from a nested mapping (:meth:`MPCConfig.from_dict`,
:meth:`MPCConfig.with_changes`), which rejects unknown keys by their path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Union

# Solver options as (name, value) pairs: immutable, so a configuration is hashable and frozen.
OptionValue = bool | int | float | str
Options = tuple[tuple[str, OptionValue], ...]


def _type_ok(value: Any, hint: Any) -> bool:
    """Whether ``value`` fits the annotation ``hint`` (the forms used in this module)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (Union, types.UnionType):
        return any(_type_ok(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        if len(value) != len(args):
            return False
        return all(_type_ok(v, a) for v, a in zip(value, args, strict=True))
    return isinstance(value, hint)


class _Group:
    """A frozen group of MPCConfig: checks its fields' types and ranges, naming the field."""

    path: ClassVar[str]
    _hints: ClassVar[dict[str, Any]]

    def _checks(self) -> dict[str, bool]:
        return {}

    def __post_init__(self) -> None:
        cls = type(self)
        if "_hints" not in cls.__dict__:
            cls._hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if not _type_ok(value, cls._hints[f.name]):
                raise TypeError(
                    f"MPCConfig.{self.path}.{f.name} must be {cls._hints[f.name]}, "
                    f"got {value!r} ({type(value).__name__})"
                )
        failed = [name for name, ok in self._checks().items() if not ok]
        if failed:
            raise ValueError(f"MPCConfig.{self.path}: violated {', '.join(failed)} in {self!r}")


def _options_ok(options: Options) -> bool:
    names = [name for name, _ in options]
    return len(set(names)) == len(names)


@dataclass(frozen=True, kw_only=True)
class Horizon(_Group):
    """Prediction and semantic horizons (Table I)."""

    path: ClassVar[str] = "horizon"
    steps: int = 25  # N_t
    step_s: float = 0.5  # ΔT, prediction time step [s]
    rk4_substeps: int = 2  # RK4 substeps per ΔT of the prediction model (error < 1e-4 m)
    semantic: int = 2  # N_h (Algorithm 1)
    # Areas thinner than this (a door) do not count towards N_h; None: 2 r_soft; 0: the paper.
    semantic_min_depth_m: float | None = None
    coordination: int = 1  # N_hA (Algorithm 2)
    # Areas thinner than this (a door) do not count towards N_hA; None: 2 r_soft; 0: the paper.
    coordination_min_depth_m: float | None = None

    def _checks(self) -> dict[str, bool]:
        return {
            "steps >= 2": self.steps >= 2,
            "step_s > 0": self.step_s > 0.0,
            "rk4_substeps >= 1": self.rk4_substeps >= 1,
            "semantic >= 0": self.semantic >= 0,
            "coordination >= 0": self.coordination >= 0,
            "semantic_min_depth_m is None or >= 0": self.semantic_min_depth_m is None
            or self.semantic_min_depth_m >= 0.0,
            "coordination_min_depth_m is None or >= 0": self.coordination_min_depth_m is None
            or self.coordination_min_depth_m >= 0.0,
        }


@dataclass(frozen=True, kw_only=True)
class Costs(_Group):
    """Objective terms: eq. (8)-(9) and our additions, and the slack penalties."""

    path: ClassVar[str] = "costs"
    r_input: tuple[float, float] = (0.05, 0.5)  # R = diag(r_a, r_omega), eq. (8)
    q_quadratic: float = 1.0  # Q of the terminal progress cost, eq. (9)
    q_linear: float = 10.0  # q of the terminal progress cost, eq. (9)
    # Eq. (7) sums n_i inside the sum over k, the text calls it a final cost: "terminal" or "all".
    progress_cost_stages: str = "terminal"
    # Every predicted position also pays weight/N of eq. (9)'s cost: arriving earlier is
    # cheaper (the terminal cost alone leaves the timing free). 0: the paper's cost.
    progress_stage_weight: float = 1.0
    # Pseudo-Huber pull to a goal pose, smooth within this distance of it [m].
    goal_smoothing_m: float = 0.25
    goal_heading_weight: float = 1.0  # w_θ of a goal with a heading (times q)
    # Measure progress to each objective's segment, not its infinite line (fast formulation).
    objective_funnel: bool = True
    funnel_smoothing_m: float = 0.1
    soft_weight_linear: float = 100.0  # penalty on the soft-constraint slack [1/m]
    soft_weight_quadratic: float = 1000.0  # [1/m^2]
    hard_weight_linear: float = 1.0e4  # fast formulation: exact L1 penalty on hard violation
    hard_weight_quadratic: float = 1.0e4

    def _checks(self) -> dict[str, bool]:
        return {
            "r_input > 0": min(self.r_input) > 0.0,
            "q_quadratic >= 0": self.q_quadratic >= 0.0,
            "progress_cost_stages in (terminal, all)": self.progress_cost_stages
            in ("terminal", "all"),
            "progress_stage_weight >= 0": self.progress_stage_weight >= 0.0,
            "goal_smoothing_m > 0": self.goal_smoothing_m > 0.0,
            "goal_heading_weight >= 0": self.goal_heading_weight >= 0.0,
            "funnel_smoothing_m > 0": self.funnel_smoothing_m > 0.0,
        }


@dataclass(frozen=True, kw_only=True)
class Constraints(_Group):
    """How the fast formulation states the collision constraints."""

    path: ClassVar[str] = "constraints"
    # Turn a static piece's hyperplane that stands across the way towards the wider gap:
    # square-on it closes the free space and the plan stalls in front of the piece.
    open_hyperplanes: bool = True
    # Constrain each position by both prediction segments it touches: the whole chord between
    # samples stays clear (the paper's collisions "between sample points").
    segment_constraints: bool = True
    hard_violation_tol_m: float = 1.0e-3  # above this the solve is reported "infeasible"
    # A failed plan that the next solve starts from, where it comes inside r_v of a static
    # piece, is pushed out to r_soft before the hyperplanes are taken from it
    # (geometry.push_out); off: held at its last clear point.
    push_guess: bool = False
    # Hyperplane slots per robot and prediction segment, filled with the pieces whose
    # linearised constraint has the least margin at the guess there (None: one slot per piece
    # of the semantic horizon). A joint QP's cost grows with its rows: 44 pieces at a junction.
    # Off by default: faster on such maps, but more layout runs with a failed solve (NOTES).
    nearest_pieces: int | None = None
    # A robot that starts inside r_v of a piece or robot (placed there, or pushed by the
    # physics) may stay as deep for the first half of this, then must be clear by its end
    # (geometry.StartRelief): from position 1 on such a start is infeasible whatever the plan.
    # 0: r_v from position 1 (the paper's constraint).
    start_relief_s: float = 8.0

    def _checks(self) -> dict[str, bool]:
        return {
            "hard_violation_tol_m >= 0": self.hard_violation_tol_m >= 0.0,
            "start_relief_s >= 0": self.start_relief_s >= 0.0,
            "nearest_pieces is None or >= 1": self.nearest_pieces is None
            or self.nearest_pieces >= 1,
        }


@dataclass(frozen=True, kw_only=True)
class Solver(_Group):
    """The fast formulation's solver: an SQP loop over a sparse QP, in real time."""

    path: ClassVar[str] = "solver"
    method: str = "sqp"  # "sqp" (CasADi sqpmethod over a sparse QP) or "ipopt"
    qpsol: str = "piqp"  # QP solver of the SQP loop (measured best)
    # QP Hessian: per-block eigen-clip of the exact one converges from the shifted plan.
    hessian: str = "eigen-clip"
    hessian_reg: float = 0.0  # gauss-newton: + this * I (Levenberg-Marquardt damping)
    max_iter_ls: int = 3  # SQP line-search backtracking steps (CasADi's default 3)
    # A cap below PIQP's 250 iterations: an ill-conditioned QP near a tight passing took 4x.
    piqp_options: Options = (("max_iter", 30),)
    continuations: int = 1  # re-call the solver from a still-infeasible iterate
    # Real-time iteration: QPs per solver call, and QPs per set and step (cold: first step).
    sqp_iter_per_call: int = 3
    qp_budget: int = 9
    qp_budget_cold: int = 18
    # Stop at the first iterate this feasible [m] (no wait for optimality: the next steps refine).
    sqp_tol_pr: float = 1.0e-4
    sqp_tol_du: float = math.inf
    # A non-converged iterate this close to feasible [m] is applied ("inexact"): << r_v - footprint.
    inexact_tol: float = 5.0e-3
    ipopt_iter_per_round: int = 6  # method "ipopt": IPOPT iterations per round
    # Cold start: rounds of (re-)linearisation (joint sets: each agent alone, then jointly).
    first_solve_rounds: int = 2
    repair_rounds: int = 1  # extra re-linearisations when a round is not ok/inexact

    def _checks(self) -> dict[str, bool]:
        return {
            "method in (sqp, ipopt)": self.method in ("sqp", "ipopt"),
            "hessian is a known strategy": self.hessian
            in ("gauss-newton", "eigen-clip", "eigen-reflect", "regularize"),
            "piqp_options names unique": _options_ok(self.piqp_options),
            "first_solve_rounds >= 1": self.first_solve_rounds >= 1,
            "sqp_iter_per_call >= 1": self.sqp_iter_per_call >= 1,
            "qp_budget >= sqp_iter_per_call": self.qp_budget >= self.sqp_iter_per_call,
            "sqp_tol_pr > 0": self.sqp_tol_pr > 0.0,
            "sqp_tol_du > 0": self.sqp_tol_du > 0.0,
        }


@dataclass(frozen=True, kw_only=True)
class PaperIpopt(_Group):
    """IPOPT of the paper formulation: the paper's do-mpc set-up passes max_iter only."""

    path: ClassVar[str] = "paper_ipopt"
    max_iter: int = 150
    options: Options = ()  # on top of IPOPT's defaults (paper+tuned sets ours)

    def _checks(self) -> dict[str, bool]:
        return {
            "max_iter >= 1": self.max_iter >= 1,
            "options names unique": _options_ok(self.options),
        }


@dataclass(frozen=True, kw_only=True)
class Traffic(_Group):
    """Traffic rules (not in the paper, controllers/mpc/traffic.py): lanes and right of way."""

    path: ClassVar[str] = "traffic"
    # Keep right in corridors: robots meeting head-on pass on their right. 0 disables it.
    lane_weight: float = 1.0
    lane_offset_m: float = 0.45
    # An agent about to enter a junction or narrow passage another holds from a different side
    # waits at a stop line (first come, first served, fleet-wide unless the strategy shares none).
    right_of_way: bool = True
    junction_min_interfaces: int = 3
    # A two-interface area narrower than this is a passage; None: 4 r_v (two abreast).
    passing_width_m: float | None = None
    # A junction's inscribed circle is below this; None: 6 r_soft (halls are open).
    junction_max_size_m: float | None = None
    commit_margin_m: float = 0.3  # closer than braking distance + r_soft + this: go
    # An exclusive area further on than the next is approached once its entry is this close
    # (+ r_soft), so the stop line comes while the robot can still stop. None: braking from
    # v_max + commit_margin_m + one control period at v_max; 0: the next area only.
    approach_m: float | None = None

    def _checks(self) -> dict[str, bool]:
        return {
            "lane_weight >= 0": self.lane_weight >= 0.0,
            "lane_offset_m >= 0": self.lane_offset_m >= 0.0,
            "approach_m is None or >= 0": self.approach_m is None or self.approach_m >= 0.0,
        }


@dataclass(frozen=True, kw_only=True)
class Recovery(_Group):
    """What an agent does when its plan stalls or its solves fail."""

    path: ClassVar[str] = "recovery"
    # A standing plan no stop line holds is warm-started turned towards its way, creeping.
    stall_speed_mps: float = 0.05
    stall_heading_rad: float = 0.3
    stall_creep_mps: float = 0.3
    fallback_max_age_steps: int = 8  # reuse a previous plan for at most this many control steps
    # ... and only while it keeps 2 r_v from every other robot's plan for this long; else brake.
    fallback_clear_s: float = 3.0
    # After this many steps on the fallback start cold: the last iterate failed the same way.
    fresh_start_after_failures: int | None = 4
    # A set whose plan comes inside r_v is solved once more from a clear guess (the last plans,
    # else braking): always when the plan cannot be applied, for at most this many steps
    # running when it is inside by less than the margin (a door barely wider than 2 r_v).
    # None: never.
    restore_patience: int | None = 4
    # After this many steps standing alone in its set at no stop line, warm-start turned towards
    # the way (a plan that puts off its start every step never moves). None: never.
    turn_after_still_steps: int | None = 16


@dataclass(frozen=True, kw_only=True)
class Sets(_Group):
    """Coordinating sets: merged where plans meet; large ones solved as groups (off by
    default: measured, no general fix)."""

    path: ClassVar[str] = "sets"
    # Robots of two sets whose plans come within 2 r_soft in the next this many seconds are
    # solved in one set (not under "never"); None: the strategy's sets as they are (the paper).
    plan_merge_s: float | None = 4.0
    # Robots of one set whose ways ahead (their last plans, over the prediction horizon) stay
    # farther apart than this are solved as separate problems: no pair constraint between them
    # could act, and a joint QP's cost grows faster than its robots. None: one problem per
    # set (not under "always", whose one joint problem is the paper's baseline). Off by
    # default: at 2 m a 128-robot fleet's plans met too late for the joint problem (NOTES).
    solve_apart_m: float | None = None
    max_size: int | None = None  # None: every set is one problem (not under "always")
    peer_slots: int = 3  # robots of earlier groups a robot avoids as moving discs
    peer_range_m: float = 6.0  # ... within this distance

    def _checks(self) -> dict[str, bool]:
        return {
            "max_size is None or >= 1": self.max_size is None or self.max_size >= 1,
            "peer_slots >= 0": self.peer_slots >= 0,
            "plan_merge_s is None or > 0": self.plan_merge_s is None or self.plan_merge_s > 0,
            "solve_apart_m is None or > 0": self.solve_apart_m is None or self.solve_apart_m > 0,
        }


@dataclass(frozen=True, kw_only=True)
class Shapes(_Group):
    """Compiled problem shapes: padding and what is compiled at reset."""

    path: ClassVar[str] = "shapes"
    slot_multiple: int = 2  # boundary slots padded to a multiple of this (fewer shapes)
    objective_multiple: int = 4  # objective slots likewise
    precompile: bool = True  # compile the shapes the scenario can need at reset
    # Larger sets compile when first formed: every size up to 16-32 agents takes minutes.
    precompile_max_set_size: int = 4

    def _checks(self) -> dict[str, bool]:
        return {
            "slot_multiple >= 1": self.slot_multiple >= 1,
            "objective_multiple >= 1": self.objective_multiple >= 1,
            "precompile_max_set_size >= 1": self.precompile_max_set_size >= 1,
        }


@dataclass(frozen=True, kw_only=True)
class Parallel(_Group):
    """The sets of a step solved concurrently (controllers.mpc.parallel); same actions."""

    path: ClassVar[str] = "parallel"
    workers: int = 0  # worker processes or Ray actors; 0: one after another in this process
    backend: str = "process"  # "process" (local workers) or "ray" (actors)
    timeout_s: float = 120.0  # a worker silent this long on one problem is restarted

    def _checks(self) -> dict[str, bool]:
        return {
            "workers >= 0": self.workers >= 0,
            "backend in (process, ray)": self.backend in ("process", "ray"),
            "timeout_s > 0": self.timeout_s > 0.0,
        }


@dataclass(frozen=True, kw_only=True)
class MPCConfig:
    """Semantic MPC parameters, one frozen group per concern.

    Example:
        >>> cfg = MPCConfig()
        >>> (cfg.horizon.steps, cfg.horizon.step_s, cfg.costs.r_input)
        (25, 0.5, (0.05, 0.5))
        >>> MPCConfig(horizon=Horizon(steps=10)).horizon.steps
        10
        >>> MPCConfig.from_dict({"solver": {"qp_budget": 6}}).solver.qp_budget
        6
        >>> MPCConfig.from_dict({"solver": {"qp_budgets": 6}})
        Traceback (most recent call last):
        ...
        ValueError: MPCConfig: unknown key 'solver.qp_budgets'; known in 'solver': ...
    """

    horizon: Horizon = field(default_factory=Horizon)
    costs: Costs = field(default_factory=Costs)
    constraints: Constraints = field(default_factory=Constraints)
    solver: Solver = field(default_factory=Solver)
    paper_ipopt: PaperIpopt = field(default_factory=PaperIpopt)
    traffic: Traffic = field(default_factory=Traffic)
    recovery: Recovery = field(default_factory=Recovery)
    sets: Sets = field(default_factory=Sets)
    shapes: Shapes = field(default_factory=Shapes)
    parallel: Parallel = field(default_factory=Parallel)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            group = getattr(self, f.name)
            cls = _GROUPS[f.name]
            if not isinstance(group, cls):
                raise TypeError(
                    f"MPCConfig.{f.name} must be a {cls.__name__}, got {type(group).__name__} "
                    "(a nested mapping: MPCConfig.from_dict)"
                )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> MPCConfig:
        """The default configuration with the nested mapping ``data`` applied (JSON, CLI)."""
        return cls().with_changes(data)

    def with_changes(self, changes: Mapping[str, Any]) -> MPCConfig:
        """This configuration with ``{group: {field: value}}`` applied; unknown keys raise.

        JSON lists become tuples, and a mapping given for solver options becomes their pairs.
        """
        if not isinstance(changes, Mapping):
            raise TypeError(f"MPCConfig: changes must be a mapping, got {type(changes).__name__}")
        groups: dict[str, Any] = {}  # group name -> its replaced instance
        for name, sub in changes.items():
            if name not in _GROUPS:
                raise ValueError(f"MPCConfig: unknown key {name!r}; known: {', '.join(_GROUPS)}")
            if not isinstance(sub, Mapping):
                raise TypeError(
                    f"MPCConfig.{name} must be a mapping of its fields, got {type(sub).__name__}"
                )
            known = {f.name for f in dataclasses.fields(_GROUPS[name])}
            for key in sub:
                if key not in known:
                    raise ValueError(
                        f"MPCConfig: unknown key '{name}.{key}'; known in {name!r}: "
                        f"{', '.join(sorted(known))}"
                    )
            values = {k: _from_json(v) for k, v in sub.items()}
            groups[name] = dataclasses.replace(getattr(self, name), **values)
        return dataclasses.replace(self, **groups) if groups else self

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The nested mapping :meth:`from_dict` reads back (tuples stay tuples)."""
        return {
            f.name: {
                g.name: getattr(getattr(self, f.name), g.name)
                for g in dataclasses.fields(getattr(self, f.name))
            }
            for f in dataclasses.fields(self)
        }


def _from_json(value: Any) -> Any:
    """JSON's lists as tuples and an options object as its (name, value) pairs."""
    if isinstance(value, Mapping):
        return tuple((str(k), _from_json(v)) for k, v in value.items())
    if isinstance(value, list):
        return tuple(_from_json(v) for v in value)
    return value


# Group name -> its dataclass (Any: mypy sees no dataclass in type[_Group]).
_GROUPS: dict[str, Any] = {
    "horizon": Horizon,
    "costs": Costs,
    "constraints": Constraints,
    "solver": Solver,
    "paper_ipopt": PaperIpopt,
    "traffic": Traffic,
    "recovery": Recovery,
    "sets": Sets,
    "shapes": Shapes,
    "parallel": Parallel,
}
