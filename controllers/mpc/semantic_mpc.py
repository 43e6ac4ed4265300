"""The semantic MPC policy: configured from the graph, one MPC problem per coordinating set.

Reconfiguration (paper, Navigation Strategy) happens at the first step, whenever an agent enters
its next area (mode change), whenever the graph version changes and whenever the active agents
or (for per-step strategies) the partition change: Algorithm 1 per agent
(``view.relevant_elements(agent, horizon=N_h)``), the coordination strategy for the sets, and
the set-up of one problem per set, whose compiled solver comes from a cache keyed by shape.

Every control step (4 Hz) each set's problem is solved from the current states, warm-started
from the previous plan shifted by one control period (0.25 s = half a prediction step), and the
first input is applied for 0.25 s.

Two additions to the paper, both switchable in :class:`MPCConfig`: junction right of way
(:mod:`controllers.mpc.traffic`: inside a coordinating set, an agent waiting for a junction held
from another side gets its entry interface as a virtual boundary -- one reserved slot in every
shape) and precompilation of every shape the episode can need at :meth:`SemanticMPC.reset`.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import time
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from controllers.coordination import (
    Partition,
    Strategy,
    ThinAreas,
    closure,
    make_strategy,
    route_horizon,
)
from controllers.mpc.detour import detour, free_region
from controllers.mpc.formulations import (
    GOAL_ROW,
    ProblemCache,
    ProblemShape,
    SetInputs,
    SetSolution,
    parse_formulation,
)
from controllers.mpc.geometry import (
    StartRelief,
    consistent_hyperplanes_batch,
    element_pieces,
    hard_radius_violation,
    objective_line,
    open_hyperplanes,
    pad_pieces,
    pair_hyperplanes,
    piece_distances,
    pieces_inside,
    points_in_polygon,
)
from controllers.mpc.model import rk4_numpy, rk4_rollout, wrap_angle
from controllers.mpc.parallel import SetSolverPool, SolveRequest, make_pool, solve_here
from controllers.mpc.params import MPCConfig
from controllers.mpc.traffic import JunctionArbiter
from semnav_env.api import SolveStatus, WorldView
from semnav_env.robot import RobotParams
from semnav_env.semantics.model import Boundary, GoalPose, RelevantElements, WorldModel


@dataclass
class AgentSetup:
    """What Algorithm 1 gives one agent, turned into arrays for the MPC."""

    agent: str
    mode: int
    relevant: RelevantElements
    pieces: list[np.ndarray]  # convex pieces of W_i = B_i ∪ V_i
    piece_sources: list[str]  # element name of each piece
    piece_physical: list[bool]  # whether each piece is a wall or an obstacle
    obj_normal: np.ndarray  # (n_obj, 2)
    obj_offset: np.ndarray  # (n_obj,)
    obj_area: list[np.ndarray]  # polygon of the area each objective leaves (weights rule)
    obj_mid: np.ndarray  # (n_obj, 2) midpoint of each objective line
    obj_half: np.ndarray  # (n_obj,) half length of each objective line
    horizon_polys: list[np.ndarray]
    horizon_speed: list[float]
    horizon_lanes: list[tuple[float, float, float] | None]  # keep-right lane (r_x, r_y, c)
    r_soft: float
    goal: GoalPose | None = None  # the route's goal pose, once its last area is in the horizon


@dataclass
class Plan:
    x: np.ndarray  # (N+1, 4)
    u: np.ndarray  # (N, 2)
    step: int  # control step of the solve
    status: str


class Guess(NamedTuple):
    """A warm start (:meth:`SemanticMPC._guess`)."""

    x: np.ndarray  # (N+1, 4)
    u: np.ndarray  # (N, 2)
    cold: bool  # no plan to shift: the set's first solve
    around: bool  # a recovery guess round robots of its set that stand (SemanticMPC._turn_guess)
    failed: bool = False  # the shifted iterate of a failed solve (it may lie inside r_v)


def _set_key(agents: Sequence[str]) -> str:
    return "+".join(sorted(agents))


def _pad(n: int, multiple: int) -> int:
    return max(multiple, math.ceil(n / multiple) * multiple)


def _nearest_slots(
    positions: np.ndarray,
    normal: np.ndarray,
    offset: np.ndarray,
    k: int,
    segments: bool,
    keep: Sequence[frozenset[int]] = (),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``k`` hyperplanes per agent and segment whose constraint ``n·p >= c`` has the least
    margin at the guessed positions ``(A, N+1, 2)`` (both ends of a segment with
    ``segments``, else its end), in slot order, and the pieces ``keep[i]`` first:
    ``normal (A,N,S,2)``, ``offset (A,N,S)`` -> ``(A,N,k,2)``, ``(A,N,k)`` and the pieces'
    indices ``(A,N,k)``. Unused slots (offset -inf) come last.

    Example:
        >>> pos = np.zeros((1, 2, 2))
        >>> n = np.array([[[[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]]])
        >>> c = np.array([[[-3.0, -1.0, -2.0]]])
        >>> _nearest_slots(pos, n, c, 2, segments=True)[2]
        array([[[1, 2]]])
        >>> _nearest_slots(pos, n, c, 2, segments=True, keep=[frozenset({0})])[2]
        array([[[0, 1]]])
    """
    margin = np.einsum("ank,ansk->ans", positions[:, 1:], normal) - offset
    if segments:
        start = np.einsum("ank,ansk->ans", positions[:, :-1], normal) - offset
        margin[:, 1:] = np.minimum(margin[:, 1:], start[:, 1:])  # x_0 is given: not constrained
    margin = np.where(np.isfinite(offset), margin, np.inf)
    for i, forced in enumerate(keep):
        margin[i, :, sorted(forced)] = -np.inf
    idx = np.sort(np.argsort(margin, axis=-1, kind="stable")[..., :k], axis=-1)
    return (
        np.take_along_axis(normal, idx[..., None], axis=2),
        np.take_along_axis(offset, idx, axis=2),
        idx,
    )


class SemanticMPC:
    """Semantic MPC (de Vos et al.) as a :class:`controllers.policy.Policy`.

    Args:
        coordination: strategy name (``never``, ``always``, ``dynamic``, ``distance``,
            ``learned``) or a strategy object.
        formulation: a registered formulation (:mod:`controllers.mpc.formulations`):
            ``"fast"`` (fixed hyperplanes from the shifted plan, default) or ``"paper"``
            (the paper's as written: hyperplane variables, IPOPT max_iter 150), optionally
            with additions by name (``"paper+traffic+stage"``).
        config: MPC parameters (Table I).
        cache: a :class:`ProblemCache` to share compiled solvers between policies.

    Example:
        >>> from controllers.mpc.sandbox import corridor_case
        >>> view = corridor_case()
        >>> mpc = SemanticMPC(coordination="never")
        >>> mpc.reset(view)
        >>> actions, tel = mpc.predict({}, view)
        >>> sorted(actions), tel["status"] == {"robot_0": "ok"}
        (['robot_0'], True)
    """

    def __init__(
        self,
        coordination: str | Strategy = "dynamic",
        formulation: str = "fast",
        config: MPCConfig | None = None,
        *,
        cache: ProblemCache | None = None,
    ) -> None:
        # What the formulation needs prepared (vertices, segment hyperplanes, ...): its class;
        # it sets its own MPCConfig fields and those of the additions named ("paper+traffic").
        self._form, additions = parse_formulation(formulation)
        self.config = self._form.configure(config or MPCConfig(), additions)
        self.formulation = formulation
        kw = {}
        if coordination == "dynamic":
            depth = self.config.horizon.coordination_min_depth_m
            kw = {
                "horizon": self.config.horizon.coordination,
                # 2 r_soft of the default robot (the MPC's robot is known only at reset)
                "min_depth_m": 2.0 * RobotParams().soft_radius_m if depth is None else depth,
            }
        self.strategy: Strategy = make_strategy(coordination, **kw)
        self._cache = cache
        self._robot: RobotParams | None = None
        self._pool: SetSolverPool | None = None  # MPCConfig.parallel.workers > 0
        self.reset_state()

    # ------------------------------------------------------------------ protocol
    def reset_state(self) -> None:
        self._setups: dict[str, AgentSetup] = {}
        self._setup_cache: dict[tuple[str, tuple[str, ...], int, int], AgentSetup] = {}
        self._setup_version = -1
        self._sets: Partition = ()
        self._key: Any = None
        self._plans: dict[str, Plan] = {}
        # Real-time iteration: the last iterate of a solve that was not applied (still violating
        # the constraints) is where the next step's SQP continues from (not applied: fallback).
        self._iterates: dict[str, Plan] = {}
        self._failed_steps: dict[str, int] = {}  # agent -> consecutive steps on the fallback
        self._restored: set[str] = set()  # agents whose set was restored this step (_restore)
        self._restore_streak: dict[str, int] = {}  # agent -> restored steps since a solve held
        self._still_steps: dict[str, int] = {}  # agent -> consecutive steps standing, not held
        self._errors: dict[str, str] = {}
        self._warm: dict[tuple[str, ProblemShape], SetSolution] = {}
        self._step = 0
        self._stop_lines: dict[str, np.ndarray] = {}
        self._peers: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._motion: dict[str, np.ndarray] = {}  # moving obstacles' displacements (predict)
        self._moving_pieces: dict[str, list[np.ndarray]] = {}  # ... and their pieces now
        self._last_compile = 0.0
        if hasattr(self, "_arbiter"):
            self._arbiter.reset()

    def reset(self, view: WorldView) -> None:
        """Forget plans and configuration; read the robot parameters of the env."""
        self.reset_state()
        robot = getattr(view, "robot", None) or RobotParams()
        if self._cache is None or self._cache.robot != robot or self._cache.config != self.config:
            self._cache = ProblemCache(self.config, robot)
        self._robot = robot
        depth = self.config.horizon.semantic_min_depth_m
        self._thin = ThinAreas(2.0 * robot.soft_radius_m if depth is None else depth)
        if self._pool is not None and not self._pool.serves(self.config, robot):
            self.close()
        if self._pool is None:
            self._pool = make_pool(self.config, robot)
        timing = getattr(view, "timing", None)
        self.control_period_s = timing.control_period_s if timing is not None else 0.25
        traffic = self.config.traffic
        self._arbiter = JunctionArbiter(
            traffic.junction_min_interfaces,
            robot.a_min_mps2,
            traffic.commit_margin_m,
            # two robots abreast, each r_v clear of the walls and of the other
            traffic.passing_width_m
            if traffic.passing_width_m is not None
            else 4.0 * robot.mpc_radius_m,
            traffic.junction_max_size_m
            if traffic.junction_max_size_m is not None
            else 6.0 * robot.soft_radius_m,
            # A strategy written before the attribute existed shares them, like all but never.
            shared=getattr(self.strategy, "shares_grants", True),
            look_ahead_m=traffic.approach_m
            if traffic.approach_m is not None
            else robot.v_max_mps**2 / (2.0 * abs(robot.a_min_mps2))
            + traffic.commit_margin_m
            + robot.v_max_mps * self.control_period_s,
        )
        self.precompile_time_s = 0.0
        if self.config.shapes.precompile:
            t0 = time.perf_counter()
            # precompiling is an optimisation: never fail the reset on it
            with contextlib.suppress(Exception):
                self.precompile(view)
            self.precompile_time_s = time.perf_counter() - t0

    def precompile(self, view: WorldView) -> list[ProblemShape]:
        """Compile, at reset, every problem shape the episode can need (no compile mid-run).

        A set's shape is (size, max padded slot count of its members, ...). Algorithm 1 is run
        for every agent at every mode of its route (the query results are cached by the map);
        the shapes are all set sizes the strategy can produce (1 for ``never``, 1..A otherwise)
        times the padded slot counts that occur. Returns the shapes compiled.
        """
        agents = tuple(sorted(view.agents))
        per_agent: list[tuple[int, int, int]] = []
        for a in agents:
            route = tuple(view.route(a))
            for m in range(int(view.mode(a)), len(route)):
                rel = self._relevant_at(view, a, route, m)
                pieces = [p for el in rel.constraints for p in element_pieces(el)]
                nv = max((len(p) for p in pieces), default=2)
                per_agent.append((len(pieces), len(rel.objectives), nv))
        if not per_agent:
            return []
        cfg = self.config
        largest = min(len(agents), cfg.shapes.precompile_max_set_size)
        sizes = [1] if getattr(self.strategy, "name", "") == "never" else range(1, largest + 1)
        reserves = [1 if cfg.traffic.right_of_way else 0]
        if self._splits(len(agents)):  # groups of split sets carry their peers' discs
            reserves.append(reserves[0] + cfg.sets.peer_slots)
        slots = sorted({self._slots(n + r) for n, _, _ in per_agent for r in reserves})
        n_obj = _pad(max(o for _, o, _ in per_agent), cfg.shapes.objective_multiple)
        n_vert = _pad(max(v for _, _, v in per_agent), 4) if self._form.needs_vertices else 0
        shapes = [ProblemShape(self.formulation, k, s, n_obj, n_vert) for k in sizes for s in slots]
        for sh in shapes:
            self._prepare(sh)
        return shapes

    def _prepare(self, shape: ProblemShape) -> None:
        """Compile ``shape`` where it will be solved: here, or on a worker (not waited for)."""
        if self._pool is None:
            self.cache.get(shape)
        else:
            self._pool.prepare(shape)

    def close(self) -> None:
        """Stop the solver workers, if any (the next reset starts new ones)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __enter__(self) -> SemanticMPC:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _relevant_at(
        self, view: WorldView, agent: str, route: tuple[str, ...], mode: int
    ) -> RelevantElements:
        """Algorithm 1 anywhere on a route (the view only answers for the agent's mode), its
        horizon N_h counted without thin areas (``horizon.semantic_min_depth_m``): counted in
        areas, a door area 0.2 m deep used up one of the N_h, the walls of the room beyond were
        not in the problem, and plans ran through them (office floors)."""
        reach = len(
            route_horizon(route, mode, self.config.horizon.semantic, self._thin.of(view.world))
        )
        return view.semantic_map.relevant_elements(agent, route, mode, reach - 1)

    @property
    def cache(self) -> ProblemCache:
        assert self._cache is not None, "call reset(view) first"
        return self._cache

    @property
    def robot(self) -> RobotParams:
        """The env's robot parameters, read at reset."""
        assert self._robot is not None, "call reset(view) first"
        return self._robot

    def predict(
        self, observations: Mapping[str, np.ndarray], view: WorldView
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """One control step: (re)configure if needed, solve each set, return first inputs."""
        if self._robot is None:
            self.reset(view)
        agents = tuple(sorted(view.agents))
        config_time = self._maybe_reconfigure(view, agents)
        states = view.states()
        self._motion = self._obstacle_motion(view)
        if self.config.traffic.right_of_way:
            self._stop_lines = self._arbiter.stop_lines(
                view.world, view, states, self._sets, {a: self._setups[a].r_soft for a in agents}
            )
        groups = self._solve_groups(states)
        self._errors = {}
        actions: dict[str, np.ndarray] = {}
        tel: dict[str, Any] = {
            "sets": self._sets,
            "solve_groups": groups,
            "solve_time_s": {},
            "iterations": {},
            "status": {},
            "errors": self._errors,  # set key -> the exception a solve raised (status failed)
            "config_time_s": config_time,
            "predicted": {},
            "fallback": {},
            "formulation": self.formulation,
            "compile_time_s": self._last_compile if config_time is not None else None,
            "yielding": sorted(self._stop_lines),
            # agent -> (2, 2) stop line the arbiter gave it (on or behind its entry interface)
            "stop_lines": {a: line.copy() for a, line in self._stop_lines.items()},
        }
        self._restored = set()
        # sets whose plan came inside r_v and were solved again from a clear guess (_restore)
        tel["restored"] = []
        tel["rejoined"] = []  # problems of one set solved again as one (_rejoin)
        tel["started_inside"] = {}
        results = self._solve_all(groups, states, view, tel)
        if len(groups) > len(self._sets):  # sets solved apart: did their new plans meet?
            results = self._rejoin(results, states, view, tel)
        set_size = {a: len(m) for m in self._sets for a in m}
        cfg_tol = self.config.constraints.hard_violation_tol_m
        for names, (sol, status, iters, dt) in results:
            key = _set_key(names)
            tel["solve_time_s"][key] = dt
            tel["iterations"][key] = iters
            tel["status"][key] = status
            if sol is not None and sol.start_violation_m > cfg_tol:
                tel["started_inside"][key] = sol.start_violation_m
            if self._restored.issuperset(names):
                tel["restored"].append(key)
            for k, a in enumerate(names):
                act, pred, fell = self._action(a, k, sol, status, states[a])
                # A restored plan holds the robot up: it counts towards a fresh start.
                held_up = fell or a in self._restored
                self._failed_steps[a] = self._failed_steps.get(a, 0) + 1 if held_up else 0
                streak = self._restore_streak.get(a, 0)
                self._restore_streak[a] = (
                    streak + 1 if a in self._restored else (streak if status.failed else 0)
                )
                # Nothing but its own plan holds a robot alone in its set and at no stop line.
                alone = set_size[a] == 1
                still = alone and self._free_to_turn(a, np.asarray(states[a], dtype=float)[None])
                self._still_steps[a] = self._still_steps.get(a, 0) + 1 if still else 0
                actions[a] = act
                tel["predicted"][a] = pred
                tel["fallback"][a] = fell
        tel["restored"].sort()
        tel["braked"] = self._guard_fallbacks(states, actions, tel)
        times = list(tel["solve_time_s"].values())
        tel["solve_time_max_s"] = max(times, default=0.0)
        tel["solve_time_sum_s"] = float(sum(times))
        self._step += 1
        return actions, tel

    def _solve_groups(self, states: Mapping[str, np.ndarray]) -> Partition:
        """The problems solved this step: each coordinating set, or, for a set larger than
        ``MPCConfig.sets.max_size`` (not under ``always``), groups of at most that size.

        Not in the paper: a joint problem's cost grows faster than its size (measured: 7
        robots of an office floor in one set, 300 ms median per step and infeasible joint
        plans). The groups are formed in priority order (robots holding a junction or passage
        grant first, then by name), each from its first robot and its nearest ungrouped
        neighbours. A robot of a later group avoids the nearest robots of earlier groups of its
        set (``peer_slots`` of them within ``peer_range_m``) as discs moving along their
        shifted previous plans (prioritised planning), so the groups of a step are
        independent problems: solved in parallel, the step costs the largest one.

        Off by default (``sets.max_size=None``): measured on single layouts it is no general
        fix. An office floor's set of 7 went from 3 to 7 of 7 robots arriving (groups of 4,
        no contact), but a corridor with one-lane obstacles from 6 to 5 of 6, and groups of 2
        had contacts there and on a ring (a robot that could not get out of the way was driven
        into; with both sides avoiding each other's plans instead, the office did worse).
        """
        self._peers = {}
        parts = tuple(c for m in self._sets for c in self._apart(m, states))
        if not any(self._splits(len(m)) for m in parts):
            return parts
        k = self.config.sets.max_size
        assert k is not None  # _splits: a size is set
        out: list[frozenset[str]] = []
        held = {a for q in self._arbiter.queues.values() for a in q}
        for members in parts:
            if not self._splits(len(members)):
                out.append(members)
                continue
            left = sorted(members, key=lambda a: (a not in held, a))
            done: list[str] = []
            while left:
                seed = np.asarray(states[left[0]][:2], dtype=float)
                near = sorted(left, key=lambda a: float(np.linalg.norm(states[a][:2] - seed)))
                group = [left[0], *[a for a in near if a != left[0]][: k - 1]]
                for a in group:
                    self._peers[a] = self._nearest(a, done, states)
                done += group
                left = [a for a in left if a not in group]
                out.append(frozenset(group))
        return tuple(out)

    def _apart(
        self, members: frozenset[str], states: Mapping[str, np.ndarray]
    ) -> tuple[frozenset[str], ...]:
        """A set as the problems it falls into (``sets.solve_apart_m``): robots linked where
        their ways ahead come within that distance of each other at one time of the prediction
        horizon. Each robot must have a plan of the last step and no step on the fallback:
        otherwise its new plan may go anywhere its old one did not (a cold start, a recovery),
        and the set is one problem. What the set shares stays the set's (stop lines, grants)."""
        gap = self.config.sets.solve_apart_m
        if gap is None or len(members) < 2 or getattr(self.strategy, "name", "") == "always":
            return (members,)
        names = sorted(members)
        for a in names:
            plan = self._plans.get(a)
            if plan is None or plan.step != self._step - 1 or self._failed_steps.get(a, 0):
                return (members,)
        cfg = self.config.horizon
        times = cfg.step_s * np.arange(cfg.steps + 1)
        ways = np.stack(
            [self._way_ahead(a, np.asarray(states[a], dtype=float), times) for a in names]
        )
        near = np.linalg.norm(ways[:, None] - ways[None], axis=-1).min(axis=-1) < gap
        links = [(names[i], names[j]) for i, j in zip(*np.nonzero(near), strict=True)]
        return closure(names, links)

    def _rejoin(
        self,
        results: list[tuple[list[str], tuple[SetSolution | None, SolveStatus, int, float]]],
        states: Mapping[str, np.ndarray],
        view: WorldView,
        tel: dict[str, Any],
    ) -> list[tuple[list[str], tuple[SetSolution | None, SolveStatus, int, float]]]:
        """The step's results, with the problems of one set whose new plans came within
        2 r_soft of each other (:meth:`_apart` judged on the last plans) solved again as one.
        Groups of ``sets.max_size`` are not: they avoid each other by their peers' plans."""
        which = {a: i for i, m in enumerate(self._sets) for a in m}
        plans: dict[str, np.ndarray] = {}
        for names, (sol, *_rest) in results:
            for k, a in enumerate(names):
                if a in self._peers:  # a group of a set larger than sets.max_size
                    continue
                if sol is not None and np.all(np.isfinite(sol.x[k])):
                    plans[a] = sol.x[k, :, :2]
        part = {a: i for i, (names, _) in enumerate(results) for a in names}
        reach = 2.0 * self.robot.soft_radius_m
        links = [
            (a, b)
            for a, b in itertools.combinations(sorted(plans), 2)
            if which[a] == which[b]
            and part[a] != part[b]
            and float(np.linalg.norm(plans[a] - plans[b], axis=-1).min()) < reach
        ]
        if not links:
            return results
        joined = {part[a] for pair in links for a in pair}
        agents = sorted(a for i in joined for a in results[i][0])
        within = [(results[i][0][0], a) for i in joined for a in results[i][0]]
        merged = [m for m in closure(agents, [*within, *links]) if len(m) > 1]
        tel["solve_groups"] = (
            *(frozenset(results[i][0]) for i in range(len(results)) if i not in joined),
            *merged,
        )
        for a in agents:  # what the discarded solves left for the next step
            self._restored.discard(a)
            if (it := self._iterates.get(a)) is not None and it.step == self._step:
                del self._iterates[a]
        tel["rejoined"] = sorted(_set_key(sorted(m)) for m in merged)
        again = self._solve_all(tuple(merged), states, view, tel)
        # The discarded solves took their time too: the step paid for both.
        spent = [(set(results[i][0]), results[i][1][3]) for i in joined]
        out = [r for i, r in enumerate(results) if i not in joined]
        for names, (sol, status, iters, dt) in again:
            dt += sum(t for group, t in spent if group <= set(names))
            out.append((names, (sol, status, iters, dt)))
        return out

    def _splits(self, size: int) -> bool:
        """Is a set of ``size`` robots solved as smaller groups (see :meth:`_solve_groups`)?"""
        k = self.config.sets.max_size
        return k is not None and size > k and getattr(self.strategy, "name", "") != "always"

    def _nearest(
        self, agent: str, others: Sequence[str], states: Mapping[str, np.ndarray]
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Up to ``peer_slots`` robots of ``others`` within ``peer_range_m`` of ``agent``, as
        (disc polygon now, displacement ``(N+1, 2)`` along their shifted plans)."""
        cfg, robot = self.config, self.robot
        p = np.asarray(states[agent][:2], dtype=float)
        dist = sorted((float(np.linalg.norm(states[b][:2] - p)), b) for b in others)
        out = []
        ang = np.arange(8) * np.pi / 4
        rc = robot.mpc_radius_m / np.cos(np.pi / 8)  # octagon around the disc of radius r_v
        disc = rc * np.column_stack([np.cos(ang), np.sin(ang)])
        for d, b in dist[: cfg.sets.peer_slots]:
            if d > cfg.sets.peer_range_m:
                break
            xb = np.asarray(states[b], dtype=float)
            path = self._guess(b, xb).x[:, :2]
            out.append((disc + xb[:2], path - path[0]))
        return out

    def _obstacle_motion(self, view: WorldView) -> dict[str, np.ndarray]:
        """Displacement ``(N+1, 2)`` of each moving obstacle at the prediction times, from
        where it is now; and (``_moving_pieces``) its pieces there. The world view carries the
        obstacles' poses as state (``view.world`` has them where they are now, the graph, and so
        the set-ups of Algorithm 1's elements, at their reference pose)."""
        moving = getattr(view, "moving_obstacles", None) or {}
        if not moving:
            self._moving_pieces = {}
            return {}
        cfg = self.config
        now = view.step_count * self.control_period_s
        times = now + cfg.horizon.step_s * np.arange(cfg.horizon.steps + 1)
        world = view.world
        self._moving_pieces = {name: element_pieces(world.boundaries[name]) for name in moving}
        return {name: ob.positions(times) - ob.positions([now]) for name, ob in moving.items()}

    # ------------------------------------------------------------------ configuration
    def _maybe_reconfigure(self, view: WorldView, agents: tuple[str, ...]) -> float | None:
        where = {a: self._planning_route(view, a) for a in agents}
        key = (int(view.graph_version), tuple(where.items()))
        per_step = getattr(self.strategy, "per_step", False) or self._merges_plans()
        if key == self._key and not per_step:
            return None
        t0 = time.perf_counter()
        builds0, btime0 = self.cache.builds, self.cache.build_time_s
        changed = key != self._key
        if changed:
            world: WorldModel = view.world
            self._setups = {a: self._agent_setup(a, *where[a], view, world) for a in agents}
        sets = self.strategy(view)
        if self._merges_plans():
            sets = self._merge_meeting(sets, view.states())
        if not changed and sets == self._sets:
            return None
        self._sets = sets
        # Set-up of one problem per set: shapes and compiled solvers (cached by shape).
        for members in sets:
            if not self._splits(len(members)):  # a split set is solved as smaller groups
                self._prepare(self._shape(sorted(members)))
        for a in list(self._plans):
            if a not in agents:
                del self._plans[a]
        for a in list(self._iterates):
            if a not in agents:
                del self._iterates[a]
        self._key = key
        self._last_compile = self.cache.build_time_s - btime0
        self._last_builds = self.cache.builds - builds0
        return time.perf_counter() - t0

    def _merges_plans(self) -> bool:
        """Are sets whose plans meet merged (``MPCConfig.sets.plan_merge_s``)? Not under a
        blind strategy (``never``)."""
        return self.config.sets.plan_merge_s is not None and getattr(
            self.strategy, "shares_grants", True
        )

    def _merge_meeting(self, sets: Partition, states: Mapping[str, np.ndarray]) -> Partition:
        """``sets`` with any two merged whose robots' ways (their current plans, or braking)
        come within 2 r_soft of each other at one time in the next ``sets.plan_merge_s``.

        Not in the paper: Algorithm 2 coordinates by route horizons, counted in areas, and two
        robots head-on in one long area or in areas a horizon apart meet unseen by each other's
        problem. Measured on a ring corridor: two robots 2.6 m apart at 1 m/s towards each
        other, in separate sets, their plans 0.41 m apart; merged at 2.2 m, the joint solve
        failed and braking did not keep them apart (a 1.2 cm contact)."""
        assert self.config.sets.plan_merge_s is not None  # _merges_plans
        agents = sorted(states)
        if len(sets) < 2:
            return sets
        times = np.arange(0.0, self.config.sets.plan_merge_s + 1e-9, self.control_period_s)
        ways = np.stack(
            [self._way_ahead(a, np.asarray(states[a], dtype=float), times) for a in agents]
        )
        gap = np.linalg.norm(ways[:, None] - ways[None], axis=-1).min(axis=-1)
        reach = 2.0 * self.robot.soft_radius_m
        which = {a: i for i, members in enumerate(sets) for a in members}
        meets = [
            (agents[i], agents[j])
            for i, j in zip(*np.nonzero(np.triu(gap < reach, k=1)), strict=True)
            if which[agents[i]] != which[agents[j]]
        ]
        if not meets:
            return sets
        within = [(min(m), a) for m in sets for a in m]
        return closure(agents, [*within, *meets])

    @staticmethod
    def _planning_route(view: WorldView, agent: str) -> tuple[tuple[str, ...], int]:
        """Route and mode the agent's problem is configured at: its own, unless it is outside
        its current area (the env's mode only advances). Back in the previous area: the mode
        before. Pushed through an interface into an area off its route (by a collision, or by
        the fallback of a failed step): a detour from there back to its current area.
        Algorithm 1 at the env's mode leaves the way back unconstrained and the walls of the
        area the agent is in out of the problem, so it would plan blind to them. Measured
        twice: a robot pushed out of a junction drove into a corridor wall for the rest of the
        episode (a 32-robot fleet; scenario 4 with ``learned`` coordination)."""
        route, m = tuple(view.route(agent)), int(view.mode(agent))
        world = view.world
        p = np.asarray(view.state(agent)[:2], dtype=float)[None]

        def inside(area: str) -> bool:
            return bool(points_in_polygon(p, np.asarray(world.areas[area].polygon, float))[0])

        cur = route[m]
        if inside(cur):
            return route, m
        for name in world.areas[cur].interfaces:
            other = world.interfaces[name].other_area(cur)
            if inside(other):
                if m > 0 and other == route[m - 1]:
                    return route, m - 1
                return (other, *route[m:]), 0
        return route, m

    def _agent_setup(
        self, agent: str, route: tuple[str, ...], mode: int, view: WorldView, world: WorldModel
    ) -> AgentSetup:
        version = int(view.graph_version)
        if version != self._setup_version:
            # Entries of older graph versions are never hit again (moving obstacles make a new
            # version every step): drop them instead of letting the cache grow.
            self._setup_cache.clear()
            self._setup_version = version
        ck = (agent, route, mode, version)
        hit = self._setup_cache.get(ck)
        if hit is not None:
            return hit
        rel = self._relevant_at(view, agent, route, mode)
        pieces: list[np.ndarray] = []
        sources: list[str] = []
        physical: list[bool] = []
        for el in rel.constraints:  # W_i = B_i ∪ V_i (Algorithm 1)
            for p in element_pieces(el):
                pieces.append(p)
                sources.append(el.name)
                physical.append(isinstance(el, Boundary) and el.kind.physical)
        # Objectives in route order, one per crossing of the horizon (Algorithm 1: O_{i,j}),
        # oriented from the area the crossing leaves. They end at the first interface crossed a
        # second time (a turn-back: into a bay and out again): the two crossings' costs would
        # cancel, and the way back is the next horizon's.
        normals, offsets, areas, mids, halves = [], [], [], [], []
        leaving: dict[int, np.ndarray] = {}  # horizon position -> direction of travel out of it
        crossed: set[str] = set()
        for leg in rel.legs:
            if leg.interface in crossed:
                break
            crossed.add(leg.interface)
            for name in leg.objectives:
                n, c = objective_line(world.objectives[name], leg.from_area, world)
                leaving.setdefault(leg.position, n)
                normals.append(n)
                offsets.append(c)
                areas.append(np.asarray(world.areas[leg.from_area].polygon, dtype=float))
                ends = np.asarray(world.objectives[name].line, dtype=float)
                mids.append(ends.mean(axis=0))
                halves.append(0.5 * float(np.linalg.norm(ends[1] - ends[0])))
        # The route's goal pose, once its end is inside the semantic horizon.
        goal = view.goal(agent) if mode + len(rel.horizon_areas) >= len(route) else None
        robot = self._robot or RobotParams()
        cur = world.areas[rel.horizon_areas[0]]
        r_soft = cur.clearance_m if cur.clearance_m is not None else robot.soft_radius_m
        r_soft = max(float(r_soft), robot.mpc_radius_m)
        setup = AgentSetup(
            agent=agent,
            mode=mode,
            relevant=rel,
            pieces=pieces,
            piece_sources=sources,
            piece_physical=physical,
            obj_normal=np.array(normals, dtype=float).reshape(-1, 2),
            obj_offset=np.array(offsets, dtype=float),
            obj_area=areas,
            obj_mid=np.array(mids, dtype=float).reshape(-1, 2),
            obj_half=np.array(halves, dtype=float),
            horizon_polys=[np.asarray(world.areas[a].polygon, float) for a in rel.horizon_areas],
            horizon_speed=[
                lim if (lim := world.areas[a].speed_limit_mps) is not None else robot.v_max_mps
                for a in rel.horizon_areas
            ],
            horizon_lanes=[
                self._lane(world, a, leaving.get(k), r_soft)
                for k, a in enumerate(rel.horizon_areas)
            ],
            r_soft=r_soft,
            goal=goal,
        )
        self._setup_cache[ck] = setup
        return setup

    def _lane(
        self, world: WorldModel, name: str, travel: np.ndarray | None, r_soft: float
    ) -> tuple[float, float, float] | None:
        """Keep-right lane of a corridor travelled along ``travel`` (the unit normal of the
        objective line it leaves through): ``(r_x, r_y, c)``, ``r`` pointing to the right and
        ``c`` the lane's lateral coordinate ``r·p``; None elsewhere, and in a narrow passage
        (one lane: keeping right there pulled robots into the obstacle that narrows it).

        A corridor is an area with two interfaces, or a dead end whose one interface spans
        its whole width (a corridor's last segment, a bay): robots queued there for the area
        ahead stood across the way of the robot coming out of it. A room behind a door
        narrower than the room gets no lane."""
        if travel is None or self.config.traffic.lane_weight == 0.0:
            return None
        if not self._arbiter.has_lanes(world, name):
            return None
        right = np.array([travel[1], -travel[0]])
        across = np.asarray(world.areas[name].polygon, dtype=float) @ right
        half = 0.5 * float(across.max() - across.min())
        offset = min(self.config.traffic.lane_offset_m, half - r_soft)
        if offset <= 0.0:
            return None
        return float(right[0]), float(right[1]), 0.5 * float(across.max() + across.min()) + offset

    def _shape(self, names: Sequence[str]) -> ProblemShape:
        cfg = self.config
        reserve = 1 if cfg.traffic.right_of_way else 0  # the stop line (controllers.mpc.traffic)
        if any(a in self._peers for a in names):  # a group of a split set: its peers' discs
            reserve += cfg.sets.peer_slots
        n_pieces = max((len(self._setups[a].pieces) for a in names), default=0) + reserve
        n_obj = max((len(self._setups[a].obj_offset) for a in names), default=0)
        n_vert = 0
        if self._form.needs_vertices:
            nv = max((len(p) for a in names for p in self._pieces_of(a)), default=2)
            n_vert = _pad(nv, 4)
        return ProblemShape(
            self.formulation,
            len(names),
            self._slots(n_pieces),
            _pad(n_obj, cfg.shapes.objective_multiple),
            n_vert,
        )

    def _slots(self, n_pieces: int) -> int:
        """Hyperplane slots per agent for ``n_pieces`` pieces: padded, and at most
        ``constraints.nearest_pieces`` where the formulation selects pieces per segment."""
        cfg = self.config
        n = _pad(n_pieces, cfg.shapes.slot_multiple)
        k = cfg.constraints.nearest_pieces
        return min(n, k) if k is not None and self._form.selects_pieces else n

    # ------------------------------------------------------------------ solving
    def _guess(self, agent: str, x0: np.ndarray, standing: Sequence[np.ndarray] = ()) -> Guess:
        """Warm start: the previous plan shifted by the elapsed time (half a step at 4 Hz).

        States and inputs are interpolated at ``t_k = k + shift`` (in prediction steps); the
        last half step is extrapolated with the last input. The shifted *plan* (not a rollout
        of its inputs, which drifts over 12.5 s) is what the hyperplanes are computed from: it
        satisfied the previous constraints, so it lies in the free space. A cold start rolls
        out zero inputs from the current state. ``standing``: where the other robots of its set
        stand still; a recovery guess (:meth:`_turn_guess`) goes round them.
        """
        cfg = self.config
        N = cfg.horizon.steps
        plan = self._plans.get(agent)
        it = self._iterates.get(agent)
        if it is not None and (plan is None or it.step >= plan.step):  # >=: a restored plan
            plan = it
        patience = cfg.recovery.fresh_start_after_failures
        afresh = patience is not None and self._failed_steps.get(agent, 0) >= patience
        if plan is None or afresh:
            u = np.zeros((N, 2))
            if afresh and self._free_to_turn(agent, x0[None]):
                turned = self._turn_guess(agent, x0, standing)
                if turned is not None:
                    return Guess(*turned[:2], cold=True, around=turned[2])
            return Guess(
                rk4_rollout(x0[None], u[None], cfg.horizon.step_s, cfg.horizon.rk4_substeps)[0],
                u,
                cold=True,
                around=False,
            )
        xs, u = self._shifted(plan, x0)
        # A plan that stands, or one that keeps putting off its start while the robot, alone in
        # its set, has stood for turn_after_still_steps (beside a door, turned away from it, the
        # plan crept away and stopped, every step anew): start from turning towards the way.
        lingers = cfg.recovery.turn_after_still_steps
        stuck = lingers is not None and self._still_steps.get(agent, 0) >= lingers
        if self._free_to_turn(agent, x0[None] if stuck else xs):
            turned = self._turn_guess(agent, x0, standing)
            if turned is not None:
                return Guess(*turned[:2], cold=False, around=turned[2])
        braked = self._stop_guess(agent, x0, xs, u)
        if braked is not None:
            return Guess(*braked, cold=False, around=False)
        return Guess(xs, u, cold=False, around=False, failed=plan is it)

    def _in_the_way(
        self, agent: str, names: Sequence[str], states: Mapping[str, np.ndarray]
    ) -> list[np.ndarray]:
        """Where the robots of ``agent``'s set stand that a recovery guess goes round: standing
        still and not going its way (the next objectives' normals more than 60 degrees apart, or
        none). One queued ahead on the same way moves on: overtaking it, a robot took the
        obstacle's gap from it (obstacles seed 8: 5 -> 1 of 5 robots, 301 failed steps)."""
        mine = self._setups[agent].obj_normal
        out = []
        for b in names:
            if b == agent or abs(float(states[b][3])) >= self.config.recovery.stall_speed_mps:
                continue
            theirs = self._setups[b].obj_normal
            if len(mine) and len(theirs) and float(np.dot(mine[0], theirs[0])) > 0.5:
                continue
            out.append(np.asarray(states[b][:2], dtype=float))
        return out

    def _shifted(self, plan: Plan, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``plan`` shifted by its age, the measured state ``x0`` blended in at k = 0."""
        cfg, robot = self.config, self.robot
        N = cfg.horizon.steps
        shift = self._age_s(plan) / cfg.horizon.step_s
        ext_x = np.vstack(
            [
                plan.x,
                rk4_numpy(plan.x[-1:], plan.u[-1:], cfg.horizon.step_s, cfg.horizon.rk4_substeps),
            ]
        )
        ext_u = np.vstack([plan.u, plan.u[-1:]])
        t = np.arange(N + 1) + shift
        i0 = np.clip(np.floor(t).astype(int), 0, N)
        frac = np.clip(t - i0, 0.0, 1.0)[:, None]
        xs = (1 - frac) * ext_x[i0] + frac * ext_x[np.minimum(i0 + 1, N + 1)]
        xs[:, 3] = np.clip(xs[:, 3], robot.v_min_mps, robot.v_max_mps)
        u = ((1 - frac) * ext_u[np.minimum(i0, N)] + frac * ext_u[np.minimum(i0 + 1, N)])[:N]
        # Blend the measured state in at k = 0 and fade the correction out over the horizon.
        delta = x0 - xs[0]
        delta[2] = wrap_angle(delta[2])
        fade = np.exp(-np.arange(N + 1) / 4.0)[:, None]
        return xs + fade * delta, u

    def _free_to_turn(self, agent: str, xs: np.ndarray) -> bool:
        """States ``xs`` all stand still and no stop line holds the agent."""
        slow = float(np.max(np.abs(xs[:, 3]))) < self.config.recovery.stall_speed_mps
        return slow and agent not in self._stop_lines

    def _stop_guess(
        self, agent: str, x0: np.ndarray, xs: np.ndarray, u: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Guess for an agent told to yield whose shifted plan comes inside r_v of its stop
        line: brake to stand r_soft before the line (as hard as the bounds allow), turning as
        planned.

        The plan was made before the agent had to yield (typically it just joined a set whose
        other agent holds the junction): an SQP started there begins on the wrong side of the
        line, and its pair linearisation from the conflict the two plans had."""
        line = self._stop_lines.get(agent)
        if line is None:
            return None
        cfg, robot = self.config, self.robot
        r_soft = self._setups[agent].r_soft
        near = piece_distances(xs[None, :, :2], line[None, None])[0, :, 0]
        if float(near.min()) >= robot.mpc_radius_m:  # a plan made with the line keeps r_v
            return None
        room = float(piece_distances(x0[None, None, :2], line[None, None])[0, 0, 0]) - r_soft
        v = max(float(x0[3]), robot.v_min_mps)
        brake = min(-robot.a_min_mps2, v * v / (2.0 * max(room, 1e-3)))
        ub = np.zeros_like(u)
        for k in range(len(ub)):
            ub[k, 0] = -min(brake, (v - robot.v_min_mps) / cfg.horizon.step_s)
            v += ub[k, 0] * cfg.horizon.step_s
            ub[k, 1] = u[k, 1] if v > robot.v_min_mps else 0.0
        start = np.array(x0, dtype=float)
        start[2] = xs[0, 2]  # the plan's heading branch (see _inputs)
        return rk4_rollout(start[None], ub[None], cfg.horizon.step_s, cfg.horizon.rk4_substeps)[
            0
        ], ub

    def _turn_guess(
        self, agent: str, x0: np.ndarray, standing: Sequence[np.ndarray] = ()
    ) -> tuple[np.ndarray, np.ndarray, bool] | None:
        """Guess for an agent standing still (not held by a stop line): turn towards its
        objective and creep forward. At ``v = 0`` the positions do not depend on the heading to
        first order, and hyperplanes taken at a standing position can leave only a wedge the
        current heading does not point into, so an SQP linearised at a stationary plan stays
        put (the stall after braking hard at a stop line next to a corner). The flag: whether
        the guess goes round robots ``standing`` in its way."""
        cfg, robot = self.config, self.robot
        su = self._setups.get(agent)
        if su is None or not len(su.obj_offset):
            return None
        n = su.obj_normal[0]  # points from the current area into the next one
        heading = math.atan2(n[1], n[0])
        # Beside the opening (a robot next to the wall beside a door): head first for the point
        # in front of the part of the opening it fits through; straight across, it cuts the
        # door's corner, every plan comes inside r_v of it and the robot stays put for good.
        t = np.array([-n[1], n[0]])
        along = float(np.dot(x0[:2] - su.obj_mid[0], t))
        reach = max(float(su.obj_half[0]) - su.r_soft, 0.0)
        ahead = float(su.obj_offset[0] - np.dot(n, x0[:2]))  # to the line, along n
        target = x0[:2] + ahead * n + (np.clip(along, -reach, reach) - along) * t
        if abs(along) > reach:
            aim = su.obj_mid[0] + np.clip(along, -reach, reach) * t - su.r_soft * n
            d = aim - x0[:2]
            if float(np.dot(d, n)) > -su.r_soft and float(np.linalg.norm(d)) > 0.5 * su.r_soft:
                heading = math.atan2(d[1], d[0])
                target = aim
        # The guess creeps on past the line for the rest of its reach: its way there counts too
        # (an obstacle just past the line, in the lane the robot waited in).
        reach_m = cfg.recovery.stall_creep_mps * cfg.horizon.steps * cfg.horizon.step_s
        far = target + max(reach_m - float(np.linalg.norm(target - x0[:2])), su.r_soft) * n
        stops = [x0[:2], target, far]
        way, around = self._way(agent, stops), False
        if standing:
            # Round the robots of its set that stand where they are in the way (a junction's
            # holder nose to nose with the robot waiting where it leaves: 128-robot fleets).
            # Where they leave only a straight stub, the way round the obstacles alone (a
            # crowded Y-junction: junctions seed 3, 7 -> 0 of 7 robots when it was dropped).
            theirs = self._way(agent, stops, standing)
            if theirs is not None and len(theirs) > len(stops):
                around = way is None or way.shape != theirs.shape or not np.allclose(way, theirs)
                way = theirs
        if way is not None and len(way) > len(stops):  # bent: an obstacle in the way
            return (*self._follow(x0, way), around)
        err = wrap_angle(heading - x0[2])
        N, w_max = cfg.horizon.steps, float(robot.action_high[1])
        u = np.zeros((N, 2))
        left = float(err)
        v = max(float(x0[3]), 0.0)
        for k in range(N):
            u[k, 1] = np.clip(left / cfg.horizon.step_s, -w_max, w_max)
            left -= u[k, 1] * cfg.horizon.step_s
            if abs(left) < cfg.recovery.stall_heading_rad:  # roughly facing it: creep forward
                u[k, 0] = np.clip(
                    (cfg.recovery.stall_creep_mps - v) / cfg.horizon.step_s,
                    0.0,
                    robot.action_high[0],
                )
                v += u[k, 0] * cfg.horizon.step_s
        start = np.array(x0, dtype=float)
        start[3] = max(x0[3], robot.v_min_mps)
        x = rk4_rollout(start[None], u[None], cfg.horizon.step_s, cfg.horizon.rk4_substeps)[0]
        return x, u, False

    def _way(
        self, agent: str, stops: Sequence[np.ndarray], standing: Sequence[np.ndarray] = ()
    ) -> np.ndarray | None:
        """The shortest way through ``stops`` in the agent's horizon areas, clear of its pieces
        and of the robots ``standing`` there by halfway between r_v and r_soft (see
        :mod:`controllers.mpc.detour`): as many points as ``stops`` where the legs are
        straight; None where no way is found."""
        su = self._setups[agent]
        clearance = 0.5 * (self.robot.mpc_radius_m + su.r_soft)
        r_v = self.robot.mpc_radius_m
        region = free_region(su.horizon_polys, su.pieces, clearance, [(p, r_v) for p in standing])
        way: list[np.ndarray] = []
        for a, b in itertools.pairwise(stops):
            # From where the last leg ended: short of its stop where that is out of reach.
            leg = detour(region, way[-1] if way else a, b)
            if leg is None:
                return None
            way.extend(leg[1:] if way else leg)
        return np.array(way)

    def _follow(self, x0: np.ndarray, way: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Guess that steers along the polyline ``way`` (its first point the robot's position)
        at the creep speed, slowing to turn where it bends."""
        cfg, robot = self.config, self.robot
        N, dt = cfg.horizon.steps, cfg.horizon.step_s
        x = np.array(x0, dtype=float)
        x[3] = max(x[3], robot.v_min_mps)
        xs, u = [x.copy()], np.zeros((N, 2))
        w, near = 1, 0.5 * robot.mpc_radius_m  # a corner within this is passed: steer for the next
        for k in range(N):
            while w < len(way) - 1 and float(np.linalg.norm(way[w] - x[:2])) < near:
                w += 1
            d = way[w] - x[:2]
            err = wrap_angle(math.atan2(d[1], d[0]) - x[2])
            u[k, 1] = np.clip(err / dt, robot.action_low[1], robot.action_high[1])
            facing = abs(err - u[k, 1] * dt) < cfg.recovery.stall_heading_rad
            v_want = cfg.recovery.stall_creep_mps if facing else robot.v_min_mps
            u[k, 0] = np.clip((v_want - x[3]) / dt, robot.action_low[0], robot.action_high[0])
            x = rk4_numpy(x[None], u[k : k + 1], dt, cfg.horizon.rk4_substeps)[0]
            xs.append(x.copy())
        return np.array(xs), u

    def _inputs(
        self,
        names: Sequence[str],
        shape: ProblemShape,
        states: Mapping[str, np.ndarray],
        guesses: list[tuple[np.ndarray, np.ndarray]],
        weight_paths: list[np.ndarray],
        keep: Sequence[frozenset[int]] = (),
        push: Sequence[bool] = (),
    ) -> SetInputs:
        """The set's numerical inputs around ``guesses``; ``keep[i]``: pieces agent ``i``'s
        slots hold whatever their margin (see :meth:`_missed_pieces`); ``push[i]``: agent
        ``i``'s guess is a failed plan, pushed out of r_v before the hyperplanes are taken from
        it (``constraints.push_guess``)."""
        cfg, robot = self.config, self.robot
        N, A, S, n_obj = cfg.horizon.steps, shape.n_agents, shape.n_slots, shape.n_objectives
        V = max(
            shape.n_vertices,
            max((len(p) for a in names for p in self._pieces_of(a)), default=2),
        )
        x0 = np.array([states[a] for a in names], dtype=float)
        gx = np.stack([g[0] for g in guesses])
        # The env wraps headings into [-pi, pi); the plans are continuous. Give x0 the guess's
        # branch (the same angle up to 2 pi), or a plan heading west across the wrap would
        # start with a dynamics defect of 2 pi (the SQP then wanders far from a feasible guess).
        x0[:, 2] = gx[:, 0, 2]
        gu = np.stack([g[1] for g in guesses])
        own = [self._pieces_of(a) for a in names]
        # A formulation that selects pieces sees every piece; its S slots hold the nearest.
        S_all = max(S, max(map(len, own))) if self._form.selects_pieces else S
        pieces = np.stack([pad_pieces(p, S_all, V) for p in own])
        r_soft = np.array([self._setups[a].r_soft for a in names])
        # Fast: one hyperplane per prediction segment (both ends constrained); paper: the warm
        # start of a, b at the sampled positions 1..N. One numpy pass for all agents.
        form = self._form
        seg = cfg.constraints.segment_constraints and form.segment_hyperplanes
        offsets = self._piece_offsets(names, S_all) if form.moving_pieces else None
        pushed = cfg.constraints.push_guess and any(push)
        wn, sup = consistent_hyperplanes_batch(
            gx[:, :, :2],
            pieces,
            segments=seg,
            r_hard=robot.mpc_radius_m,
            offsets=offsets,
            push_to=np.where(np.asarray(push, dtype=bool), r_soft, 0.0) if pushed else None,
            braking=np.stack(
                [self._braking_way(x, cfg.horizon.step_s * np.arange(N + 1)) for x in x0]
            )
            if pushed
            else None,
        )
        if form.opens_hyperplanes and cfg.constraints.open_hyperplanes:
            wn, sup = self._open(names, gx, pieces, wn, sup, r_soft, offsets)
        wo = sup + r_soft[:, None, None]
        slot_pieces = None
        if S_all > S:
            wn, wo, slot_pieces = _nearest_slots(gx[:, :, :2], wn, wo, S, seg, keep)
        pairs = [(i, j) for i in range(A) for j in range(i + 1, A)]
        pn = np.zeros((len(pairs), N, 2))
        for p, (i, j) in enumerate(pairs):
            rel = gx[i, :, :2] - gx[j, :, :2]
            start = rel[:-1] if cfg.constraints.segment_constraints else rel[1:]
            pn[p] = pair_hyperplanes(start, rel[1:], chain_below=1e-3)
        # Terminal cost weights (paper, after eq. (9)): the objectives of areas the previous
        # prediction reached are weighted equally (1), the others 0; the current area's
        # objective always counts.
        ob = np.zeros((A, n_obj, 4))
        funnels = np.zeros((A, n_obj, 3))
        funnels[..., 2] = 1.0e3  # unused slots: no funnel
        goals = np.zeros((A, GOAL_ROW))
        vmax = np.empty((A, N))
        lanes = np.zeros((A, N, 4))
        for i, a in enumerate(names):
            su = self._setups[a]
            for t in range(len(su.obj_offset)):
                reached = t == 0 or bool(np.any(points_in_polygon(weight_paths[i], su.obj_area[t])))
                ob[i, t] = (*su.obj_normal[t], su.obj_offset[t], 1.0 if reached else 0.0)
                if cfg.costs.objective_funnel:
                    room = max(su.obj_half[t] - robot.mpc_radius_m, 0.0)
                    funnels[i, t] = (*su.obj_mid[t], room)
            # A goal pose takes over from the objective lines once the previous prediction
            # reached the route's last area (by the same rule as their weights): the lines
            # would pull the plan 5 m past the last interface, beyond the goal.
            if su.goal is not None and (
                not len(su.obj_offset)
                or bool(np.any(points_in_polygon(weight_paths[i], su.horizon_polys[-1])))
            ):
                ob[i, :, 3] = 0.0
                g = su.goal
                head = g.heading_rad
                goals[i] = (
                    *g.position,
                    math.cos(head) if head is not None else 0.0,
                    math.sin(head) if head is not None else 0.0,
                    1.0,
                    cfg.costs.goal_heading_weight if head is not None else 0.0,
                )
            # Speed limit of the area each guessed position lies in (semantic label).
            lim = np.full(N, su.horizon_speed[0] if su.horizon_speed else robot.v_max_mps)
            for poly, spd, lane in zip(
                su.horizon_polys[::-1],
                su.horizon_speed[::-1],
                su.horizon_lanes[::-1],
                strict=True,
            ):
                inside = points_in_polygon(gx[i, 1:, :2], poly)
                lim[inside] = spd
                # Keep right where the guess is in a corridor (and only there).
                lanes[i, inside] = (*lane, cfg.traffic.lane_weight) if lane is not None else 0.0
            reach = x0[i, 3] + robot.a_min_mps2 * cfg.horizon.step_s * np.arange(1, N + 1)
            vmax[i] = np.minimum(np.maximum(lim, reach), robot.v_max_mps)
            vmax[i] = np.maximum(vmax[i], robot.v_min_mps)
        relief = None
        if form.relieves_start and cfg.constraints.start_relief_s > 0.0:
            relief = StartRelief.at(
                x0[:, :2],
                pieces,
                robot.mpc_radius_m,
                None if offsets is None else offsets[:, 0],
                cfg.constraints.start_relief_s,
                cfg.horizon.step_s,
            )
        return SetInputs(
            x0=x0,
            guess_x=gx,
            guess_u=gu,
            pieces=pieces,
            objectives=ob,
            v_max=vmax,
            r_soft=r_soft,
            wall_normal=wn,
            wall_offset=wo,
            pair_normal=pn,
            piece_offsets=offsets,
            lanes=lanes if form.uses_lanes else None,
            goals=goals,
            funnels=funnels if form.uses_funnels else None,
            slot_pieces=slot_pieces,
            relief=relief,
        )

    def _open(
        self,
        names: Sequence[str],
        gx: np.ndarray,
        pieces: np.ndarray,
        wn: np.ndarray,
        sup: np.ndarray,
        r_soft: np.ndarray,
        offsets: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hyperplanes of static pieces across the way turned to the side to pass them
        (:func:`controllers.mpc.geometry.open_hyperplanes`); the direction of travel is that
        of the current area's objective (or, in the last area, towards the goal)."""
        A = len(names)
        travel = np.zeros((A, 2))
        n_open = max(max(len(self._setups[a].obj_offset) for a in names), 1)
        openings = np.full((A, n_open, 5), np.nan)
        for i, a in enumerate(names):
            su = self._setups[a]
            n = len(su.obj_offset)
            if n:
                travel[i] = su.obj_normal[0]
                openings[i, :n] = np.column_stack([su.obj_normal, su.obj_offset, su.obj_mid])
            elif su.goal is not None:  # in the last area: heading for the goal
                g = np.asarray(su.goal.position, dtype=float)
                f = g - gx[i, 0, :2]
                travel[i] = f / max(float(np.linalg.norm(f)), 1e-9)
                openings[i, 0] = (*travel[i], float(travel[i] @ g), *g)
        # Only walls and obstacles are passed round: virtual boundaries, inactive interfaces
        # and stop lines bound the way by design. Moving pieces keep their planes too.
        keep = np.ones(pieces.shape[:2], dtype=bool)
        for i, a in enumerate(names):
            keep[i, : len(self._setups[a].piece_physical)] = ~np.asarray(
                self._setups[a].piece_physical, dtype=bool
            )
        if offsets is not None:
            keep |= np.any(offsets != 0.0, axis=(1, 3))  # (A,S)
        pieces = np.where(keep[:, :, None, None], np.nan, pieces)
        return open_hyperplanes(gx[:, :, :2], pieces, wn, sup, travel, openings, r_soft)

    def _piece_offsets(self, names: Sequence[str], n_slots: int) -> np.ndarray | None:
        """``(A, N+1, S, 2)``: where each constrained piece will have moved at the prediction
        times (moving obstacles; the fast formulation constrains each step against that), or
        None when nothing in the set's pieces moves."""
        peers = [self._peers.get(a, ()) for a in names]
        if not self._motion and not any(peers):
            return None
        out = np.zeros((len(names), self.config.horizon.steps + 1, n_slots, 2))
        moves = False
        for i, a in enumerate(names):
            for s, src in enumerate(self._setups[a].piece_sources):
                d = self._motion.get(src)
                if d is not None:
                    out[i, :, s] = d
                    moves = True
            first = len(self._setups[a].pieces) + (a in self._stop_lines)
            for j, (_disc, disp) in enumerate(peers[i]):
                out[i, :, first + j] = disp
                moves = True
        return out if moves else None

    def _pieces_of(self, agent: str) -> list[np.ndarray]:
        """The agent's constrained pieces: Algorithm 1's, its stop line, its peers' discs."""
        stop = self._stop_lines.get(agent)
        pieces = list(self._setups[agent].pieces)
        if self._moving_pieces:  # moving obstacles where they are now, piece for piece
            seen: dict[str, int] = {}
            for s, src in enumerate(self._setups[agent].piece_sources):
                now = self._moving_pieces.get(src)
                if now is not None:
                    k = seen[src] = seen.get(src, -1) + 1
                    pieces[s] = now[k]
        if stop is not None:
            pieces.append(stop)
        pieces += [disc for disc, _ in self._peers.get(agent, ())]
        return pieces

    def _solve_all(
        self,
        groups: Partition,
        states: Mapping[str, np.ndarray],
        view: WorldView,
        tel: dict[str, Any],
    ) -> list[tuple[list[str], tuple[SetSolution | None, SolveStatus, int, float]]]:
        """Solve the step's groups: one after another, or concurrently on the worker pool
        (:mod:`controllers.mpc.parallel`, ``MPCConfig.parallel.workers``); the same results."""
        names = [sorted(m) for m in groups]
        if self._pool is None:
            out = []
            for n in names:
                t0 = time.perf_counter()
                out.append((n, (*self._solve_set(n, states, view), time.perf_counter() - t0)))
            return out
        gens = [self._set_solver(n, states, view) for n in names]
        sizes = [len(n) for n in names]
        return list(zip(names, self._pool.run(gens, tel, sizes), strict=True))

    def _solve_set(
        self, names: list[str], states: Mapping[str, np.ndarray], view: WorldView
    ) -> tuple[SetSolution | None, SolveStatus, int]:
        """Solve one set here, in this process."""
        return solve_here(self._set_solver(names, states, view), self.cache)

    def _set_solver(
        self, names: list[str], states: Mapping[str, np.ndarray], view: WorldView
    ) -> Generator[SolveRequest, SetSolution, tuple[SetSolution | None, SolveStatus, int]]:
        """One set's solve as a generator: it yields each problem to solve (a
        :class:`SolveRequest`) and is sent the solution, or has the solve's exception thrown
        in; it returns ``(solution, status, QPs)``. Whoever drives it solves the problems
        (here: :func:`solve_here`; a worker pool: :mod:`controllers.mpc.parallel`)."""
        shape = self._shape(names)
        guesses, cold = [], False
        paths, around, push = [], set(), []
        for a in names:
            standing = self._in_the_way(a, names, states)
            g = self._guess(a, np.asarray(states[a], dtype=float), standing)
            guesses.append((g.x, g.u))
            push.append(g.failed)
            cold |= g.cold
            if g.around:
                around.add(a)
            plan = self._plans.get(a)
            paths.append(plan.x[:, :2] if plan is not None else g.x[:, :2])
        wkey = (_set_key(names), shape)
        warm = self._warm.get(wkey)
        cfg = self.config
        fast = self._form.real_time_iteration
        rounds = cfg.solver.first_solve_rounds if cold and fast else 1
        # Fast formulation = real-time iteration: one short SQP call (solver.sqp_iter_per_call
        # QPs) from the shifted plan per control step, and its result is applied when converged
        # or inexact. Anything else is worked on further -- a continuation inside ``solve``
        # (still violating the constraints) or a repair round (the plan comes inside r_v, or
        # none was found: re-linearise around the relaxed solution) -- within a budget of QP
        # calls per set and step (MPCConfig.solver.qp_budget; qp_budget_cold on a cold start, whose
        # extra rounds re-linearise the agent-agent hyperplanes; the solo plans of a cold joint
        # start are outside it, each capped at sqp_iter_per_call). The best result is applied.
        max_rounds = rounds + (cfg.solver.repair_rounds if fast else 0)
        budget = (cfg.solver.qp_budget_cold if cold else cfg.solver.qp_budget) if fast else None
        best, best_rank = None, (-1, 0.0)
        sol, iters, r, solo_qps = None, 0, 0, 0
        if cold and len(names) > 1 and rounds > 1:
            # Cold start of a joint problem: first plan every agent as if alone, so the pair
            # linearisation then starts from paths that already show who reaches a conflict
            # first (a stationary guess gives "everybody waits" hyperplanes: a deadlock). The
            # single-agent problems are a fraction of the joint one's cost.
            guesses, paths, solo_qps = yield from self._solo_guesses(
                names, states, guesses, paths, keep=around
            )
            r = 1
        if len(names) > 1:
            guesses, paths = self._stagger(names, states, guesses, paths)
        while r < max_rounds and (budget is None or iters < budget):
            left = None if budget is None else budget - iters
            try:
                sol, qps = yield from self._solve_keeping(
                    names, shape, states, guesses, paths, warm, left, push=push
                )
            except Exception as exc:  # never crash the episode: the fallback acts
                self._errors[_set_key(names)] = f"{type(exc).__name__}: {exc}"
                return None, SolveStatus.SOLVER_FAILED, iters + solo_qps
            iters += qps
            r += 1
            finite = bool(np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u)))
            if sol.iterations < 0 or not finite:
                break  # the solver raised, or nothing to re-linearise around
            rank = self._rank(sol)
            if (rank, -sol.hard_violation_m) >= best_rank:  # the better, then the clearer
                best, best_rank = sol, (rank, -sol.hard_violation_m)
            guesses = [(sol.x[i], sol.u[i]) for i in range(len(names))]
            push = [sol.status.failed] * len(names)
            if not sol.status.failed:
                paths = [sol.x[i, :, :2] for i in range(len(names))]
                warm = sol
            if r >= rounds and rank >= 2:
                break  # converged or inexact: apply it (real-time iteration)
        failed = sol is None or sol.status is SolveStatus.SOLVER_FAILED
        if best is not None and (failed or best_rank[0] > 0):
            sol = best
        if sol is not None and not sol.status.failed:
            self._warm[wkey] = sol
        else:
            self._warm.pop(wkey, None)
        finite = sol is not None and bool(np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u)))
        restore = fast and self._restores(names, sol)
        if sol is not None and finite and fast and (restore or not self._usable(sol, sol.status)):
            for i, a in enumerate(names):
                self._iterates[a] = Plan(sol.x[i].copy(), sol.u[i].copy(), self._step, "iterate")
        if restore:
            # Applied instead of the failed plan; the next step still continues from the iterate.
            restored, qps = yield from self._restore(names, shape, states)
            iters += qps
            if restored is not None and self._rank(restored) >= 2:
                self._restored.update(names)
                return restored, restored.status, iters + solo_qps
        return sol, (sol.status if sol is not None else SolveStatus.SOLVER_FAILED), iters + solo_qps

    def _solve_keeping(
        self,
        names: list[str],
        shape: ProblemShape,
        states: Mapping[str, np.ndarray],
        guesses: list[tuple[np.ndarray, np.ndarray]],
        paths: list[np.ndarray],
        warm: SetSolution | None,
        max_qp: int | None,
        per_solve: int | None = None,
        inp: SetInputs | None = None,
        push: Sequence[bool] = (),
    ) -> Generator[SolveRequest, SetSolution, tuple[SetSolution, int]]:
        """Solve the set from ``guesses`` (``inp``: their inputs, if already made); while its
        plan comes inside r_v of pieces its slots missed (:meth:`_missed_pieces`), again from
        the same guesses with them kept. At most ``max_qp`` QPs in all (None: no cap) and
        ``per_solve`` per solve; returns the last solution and the QPs taken. ``push[i]``:
        agent ``i``'s guess is a failed plan (:meth:`_inputs`)."""
        keep: list[frozenset[int]] = [frozenset()] * len(names)
        if inp is None:
            inp = self._inputs(names, shape, states, guesses, paths, keep, push)
        qps = 0
        while True:
            left = None if max_qp is None else max_qp - qps
            caps = [c for c in (left, per_solve) if c is not None]
            sol = yield SolveRequest(shape, inp, warm, min(caps) if caps else None)
            qps += max(sol.iterations, 0)
            grown = [k | m for k, m in zip(keep, self._missed_pieces(inp, sol), strict=True)]
            out_of_qps = max_qp is not None and qps >= max_qp
            if grown == keep or out_of_qps or sol.iterations < 0:
                return sol, qps
            keep = grown
            inp = self._inputs(names, shape, states, guesses, paths, keep, push)

    def _missed_pieces(self, inp: SetInputs, sol: SetSolution) -> list[frozenset[int]]:
        """Per agent, the pieces its plan came inside r_v of that were not in its slots at every
        segment (``constraints.nearest_pieces``): nothing held the plan off them.

        Chosen by their margin at the guess, the slots miss where a plan goes far from it: a
        cold start from standing, planned 10 m down the corridor (the sandbox intersection with 4
        slots: infeasible at its first step, clear with the pieces it went through kept)."""
        if inp.slot_pieces is None or sol.status is not SolveStatus.INFEASIBLE:
            return [frozenset()] * len(sol.x)
        inside = pieces_inside(
            sol.x[:, :, :2],
            inp.pieces,
            self.robot.mpc_radius_m,
            midpoints=self.config.constraints.segment_constraints,
            offsets=inp.piece_offsets,
            tol=self.config.constraints.hard_violation_tol_m,
            relief=inp.relief,
        )
        out = []
        for i in range(len(sol.x)):
            always = set.intersection(*(set(row) for row in inp.slot_pieces[i].tolist()))
            out.append(frozenset(int(s) for s in np.flatnonzero(inside[i]) if s not in always))
        return out

    def _restores(self, names: list[str], sol: SetSolution | None) -> bool:
        """Is a failed set solved once more from a clear guess (:meth:`_restore`)? Always when its
        plan cannot be applied; when it can (inside r_v by less than the margin to the
        footprint), for the first ``recovery.restore_patience`` steps running only: a door
        barely wider than 2 r_v is passed on such plans (restored for good: office seed 7, 4 of
        8 robots). Limited to those steps for every failed plan, sets that failed at their cold
        start stood still (obstacles seed 0: 0 of 6 robots; queue seeds 0 and 1)."""
        patience = self.config.recovery.restore_patience
        if patience is None or (sol is not None and not sol.status.failed):
            return False
        if sol is None or not self._usable(sol, sol.status):
            return True
        return all(self._restore_streak.get(a, 0) < patience for a in names)

    def _restore(
        self, names: list[str], shape: ProblemShape, states: Mapping[str, np.ndarray]
    ) -> Generator[SolveRequest, SetSolution, tuple[SetSolution | None, int]]:
        """One more solve of a set whose plan came inside the hard radius, started from a clear
        guess (``recovery.restore_patience``): the agents' last plans, shifted, if all are recent
        and still clear, else every agent braking to a stand, if that is clear.

        The shifted plan the failed solve started from was inside r_v itself (a corner cut
        while turning, a pair planned through each other), and the SQP with hyperplanes fixed
        around it converged to a plan that stays inside (mixed seed 9: a robot beside a pillar,
        50 iterations, still 0.12 m inside). A clear guess is feasible for the constraints
        linearised around it, and an SQP started there keeps the exact penalty's slack at zero:
        the last plans keep the robots going; braking is the one manoeuvre that needs no plan
        (a fail-safe stop)."""
        x0 = {a: np.asarray(states[a], dtype=float) for a in names}
        brake = [self._brake_guess(x0[a]) for a in names]
        recent = {a: p for a in names if (p := self._recent_plan(a)) is not None}
        candidates = [brake]
        if len(recent) == len(names):  # the last plans, if still clear, first
            candidates.insert(0, [self._shifted(recent[a], x0[a]) for a in names])
        r_v = self.robot.mpc_radius_m
        for guesses in candidates:
            paths = [g[0][:, :2] for g in guesses]
            inp = self._inputs(names, shape, states, guesses, paths)
            inside = hard_radius_violation(
                inp.guess_x[:, :, :2],
                inp.pieces,
                r_v,
                offsets=inp.piece_offsets,
                relief=inp.relief,
            )
            if inside > self.config.constraints.hard_violation_tol_m:
                continue
            try:
                return (
                    yield from self._solve_keeping(
                        names,
                        shape,
                        states,
                        guesses,
                        paths,
                        None,
                        self.config.solver.qp_budget,
                        inp=inp,
                    )
                )
            except Exception:
                return None, 0
        return None, 0  # no stop in time either: the failed plan's fallback decides

    def _brake_guess(self, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States and inputs of braking to a stand as hard as the bounds allow, heading held."""
        cfg, robot = self.config, self.robot
        dt, N = cfg.horizon.step_s, cfg.horizon.steps
        u = np.zeros((N, 2))
        v = float(x0[3])
        for k in range(N):
            u[k, 0] = max(robot.a_min_mps2, -v / dt)
            v = max(v + u[k, 0] * dt, 0.0)
        return rk4_rollout(x0[None], u[None], dt, cfg.horizon.rk4_substeps)[0], u

    def _stagger(
        self,
        names: list[str],
        states: Mapping[str, np.ndarray],
        guesses: list[tuple[np.ndarray, np.ndarray]],
        paths: list[np.ndarray],
    ) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[np.ndarray]]:
        """A set starting afresh after failed solves: of two agents whose guesses come within
        2 r_v, the one farther from its objective line starts from standing where it is.

        Each agent's recovery guess (turned, round an obstacle, or alone) ignores the others;
        a robot queued 0.9 m behind another crept into it while the one ahead turned, and the
        joint SQP never left that conflict (obstacles seed 2: two robots stood 240 steps).
        Two robots standing nose to nose in a corridor, each turned round the other where it
        stood, both take the same side; the one that now stands is where the other's guess
        went round. (Staggering any two recovering robots, failed solves or not, made a robot
        queued behind another stand while the one ahead left: obstacles seed 8, 0 -> 300
        failed steps.)"""
        patience = self.config.recovery.fresh_start_after_failures
        if patience is None or all(self._failed_steps.get(a, 0) < patience for a in names):
            return guesses, paths

        def behind(a: str) -> float:
            su = self._setups[a]
            if not len(su.obj_offset):
                return 0.0
            p = np.asarray(states[a][:2], dtype=float)
            return float(su.obj_offset[0] - su.obj_normal[0] @ p)

        order = sorted(range(len(names)), key=lambda i: behind(names[i]))
        reach = 2.0 * self.robot.mpc_radius_m
        guesses, paths = list(guesses), list(paths)
        for rank, i in enumerate(order):
            for j in order[:rank]:
                gap = np.linalg.norm(guesses[i][0][1:, :2] - guesses[j][0][1:, :2], axis=1)
                if float(gap.min()) < reach:
                    x0 = np.asarray(states[names[i]], dtype=float)
                    stand = np.repeat(x0[None], len(guesses[i][0]), axis=0)
                    stand[:, 3] = 0.0
                    guesses[i] = (stand, np.zeros_like(guesses[i][1]))
                    paths[i] = stand[:, :2]
                    break
        return guesses, paths

    def _solo_guesses(
        self,
        names: list[str],
        states: Mapping[str, np.ndarray],
        guesses: list[tuple[np.ndarray, np.ndarray]],
        paths: list[np.ndarray],
        keep: set[str],
    ) -> Generator[
        SolveRequest, SetSolution, tuple[list[tuple[np.ndarray, np.ndarray]], list[np.ndarray], int]
    ]:
        """Each agent's plan when alone (one short solve each), as the joint problem's guess;
        and the QPs it took (a generator like :meth:`_set_solver`). The agents in ``keep``
        keep their guesses: recovery guesses round robots of the set that stand, which a plan
        made alone would run into (128-robot fleets: two robots nose to nose in a corridor,
        223 steps of failed solves restored to a stand)."""
        guesses, paths, qps = list(guesses), list(paths), 0
        for i, a in enumerate(names):
            if a in keep:
                continue
            cfg = self.config.solver
            try:
                sol, n = yield from self._solve_keeping(
                    [a],
                    self._shape([a]),
                    states,
                    [guesses[i]],
                    [paths[i]],
                    None,
                    cfg.qp_budget,
                    cfg.sqp_iter_per_call,
                )
            except Exception:  # keep the rolled-out guess; the joint solve reports trouble
                continue
            qps += n
            if np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u)):
                guesses[i] = (sol.x[0], sol.u[0])
                paths[i] = sol.x[0, :, :2]
        return guesses, paths, qps

    def _usable(self, sol: SetSolution | None, status: SolveStatus) -> bool:
        """Can ``sol`` be applied? Converged or inexact; or a relaxed ("infeasible") solution
        whose hard-radius violation stays inside the margin r_v - footprint (still
        collision-free, and it moves the agent out of the violation, typically a start inside
        the margin) or is no deeper than where the agents are now (pushed inside r_v, e.g.
        onto a virtual line, braking would keep them there for good). Depths on the true
        geometry, not relieved (``SetSolution.depth_m``): the relief already allows the start's
        depth, and counted twice a plan into a wall from 5 cm at full speed was applied."""
        if sol is None:
            return False
        margin = self.robot.mpc_radius_m - self.robot.footprint_radius_m
        allowed = max(margin, sol.start_violation_m + self.config.constraints.hard_violation_tol_m)
        depth = sol.hard_violation_m if sol.depth_m is None else sol.depth_m
        return not status.failed or (
            status is SolveStatus.INFEASIBLE
            and depth < allowed
            and sol.constraint_violation <= self.config.solver.inexact_tol
        )

    def _rank(self, sol: SetSolution) -> int:
        """ok 3 > inexact 2 > usable relaxed 1 > unusable 0."""
        if sol.status is SolveStatus.OK:
            return 3
        if sol.status is SolveStatus.INEXACT:
            return 2
        return 1 if self._usable(sol, sol.status) else 0

    def _action(
        self, agent: str, k: int, sol: SetSolution | None, status: SolveStatus, state: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        robot = self.robot
        plan: Plan | None
        if sol is not None and self._usable(sol, status):  # anything worse falls back
            plan = Plan(x=sol.x[k].copy(), u=sol.u[k].copy(), step=self._step, status=status)
            self._plans[agent] = plan
            if agent not in self._restored:
                self._iterates.pop(agent, None)
            u = plan.u[0]
            fell = False
        else:
            u, plan = self._fallback(agent, state)
            fell = True
        act = np.clip(u, robot.action_low, robot.action_high).astype(np.float32)
        pred = plan.x[:, :2].copy() if plan is not None else np.repeat(state[None, :2], 2, 0)
        return act, pred, fell

    def _fallback(self, agent: str, state: np.ndarray) -> tuple[np.ndarray, Plan | None]:
        """Safe action when a solve fails: the shifted previous plan if recent, else brake."""
        plan = self._plans.get(agent)
        recent = self._recent_plan(agent)
        if recent is not None:
            return self._plan_input(recent).copy(), recent
        brake = self.robot.a_min_mps2 if state[3] > 1e-3 else 0.0
        return np.array([brake, 0.0]), plan

    def _age_s(self, plan: Plan) -> float:
        """How long ago ``plan`` was made, seconds."""
        return (self._step - plan.step) * self.control_period_s

    def _recent_plan(self, agent: str) -> Plan | None:
        """The agent's previous plan if young enough to fall back on
        (``recovery.fallback_max_age_steps``)."""
        plan = self._plans.get(agent)
        if plan is None or self._step - plan.step > self.config.recovery.fallback_max_age_steps:
            return None
        return plan

    def _plan_input(self, plan: Plan) -> np.ndarray:
        """The input ``plan`` applies now."""
        cfg = self.config
        k = min(int(self._age_s(plan) / cfg.horizon.step_s), cfg.horizon.steps - 1)
        return np.asarray(plan.u[k])

    def _guard_fallbacks(
        self,
        states: Mapping[str, np.ndarray],
        actions: dict[str, np.ndarray],
        tel: dict[str, Any],
    ) -> list[str]:
        """Brake the agents whose fallback plan comes within 2 r_v of another agent's way in
        the next ``recovery.fallback_clear_s``; return them.

        A previous plan was made for the set of its time: two robots whose joint solves failed
        for some steps both followed plans made apart and drove into each other (measured on
        ring corridors: 1-2 cm contacts, once for the rest of the episode). A braking agent's
        way is its braking, so the robot behind one that brakes brakes too (repeated until no
        more do)."""
        cfg = self.config
        followed = [
            a for a in actions if tel["fallback"].get(a) and self._recent_plan(a) is not None
        ]
        if not followed:
            return []
        times = np.arange(0.0, cfg.recovery.fallback_clear_s + 1e-9, self.control_period_s)
        ways = {a: self._way_ahead(a, np.asarray(states[a], dtype=float), times) for a in actions}
        reach = 2.0 * self.robot.mpc_radius_m
        braked: list[str] = []
        changed = True
        while changed:
            changed = False
            for a in followed:
                if a in braked:
                    continue
                gaps = [
                    np.linalg.norm(ways[a] - w, axis=1).min() for b, w in ways.items() if b != a
                ]
                if min(gaps, default=np.inf) >= reach:
                    continue
                x = np.asarray(states[a], dtype=float)
                turn = self._plan_input(self._plans[a])[1] if x[3] > 1e-3 else 0.0
                u = np.array([self.robot.a_min_mps2 if x[3] > 1e-3 else 0.0, turn])
                actions[a] = np.clip(u, self.robot.action_low, self.robot.action_high).astype(
                    np.float32
                )
                ways[a] = self._braking_way(x, times)
                tel["predicted"][a] = ways[a].copy()
                braked.append(a)
                changed = True
        return sorted(braked)

    def _braking_way(self, state: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Positions at ``times`` braking as hard as the robot can, straight on."""
        v, decel = max(float(state[3]), 0.0), -self.robot.a_min_mps2
        t = np.minimum(times, v / decel)
        s = v * t - 0.5 * decel * t * t
        heading = np.array([math.cos(state[2]), math.sin(state[2])])
        return np.asarray(state[:2] + s[:, None] * heading, dtype=float)

    def _way_ahead(self, agent: str, state: np.ndarray, times: np.ndarray) -> np.ndarray:
        """Where the agent's current plan has it at ``times`` from now (s), moved to start at
        its measured position; braking without a plan of its age (``_fallback``)."""
        plan = self._recent_plan(agent)
        if plan is None:
            return self._braking_way(state, times)
        t = (self._age_s(plan) + times) / self.config.horizon.step_s
        k = np.arange(len(plan.x))
        xy = np.stack([np.interp(t, k, plan.x[:, 0]), np.interp(t, k, plan.x[:, 1])], axis=1)
        return np.asarray(xy + (state[:2] - xy[0]), dtype=float)

    # ------------------------------------------------------------------ introspection
    @property
    def sets(self) -> Partition:
        return self._sets

    def setup(self, agent: str) -> AgentSetup:
        """The arrays the MPC built for ``agent`` at its last configuration (for tests)."""
        return self._setups[agent]
