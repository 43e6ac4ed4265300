"""Reactive planners (navground's ORCA and HRVO) as semnav policies: the baselines a user picks
instead of the semantic MPC.

Each robot gets one navground behaviour with unicycle kinematics (navground's ``Ahead``: forward
speed in ``[0, v_max]``, angular speed in ``[-ω_max, ω_max]``) and the robot's footprint; every
step it is told the robot's pose and twist, the walls and obstacles near it, the other live
robots (as neighbours with their velocity) and a route-following direction, and its twist is
turned into the env's action ``[a, ω]``. The collision avoidance itself is navground's
(``pip install "semnav[baselines]"``, navground >= 0.7).

Example:
    >>> import semnav_env
    >>> from semnav_bench.rollout import run_episode
    >>> env = semnav_env.parallel_env("scenario1")
    >>> policy = make_reactive_policy("orca")  # or "hrvo"
    >>> record = run_episode(env, policy, seed=0, scenario="scenario1",
    ...                      configuration="orca")  # doctest: +SKIP
    >>> record.completed  # doctest: +SKIP
    True
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from semnav_env.api import WorldView

__all__ = ["BEHAVIORS", "REACTIVE_CONFIGURATIONS", "ReactivePolicy", "make_reactive_policy"]

BEHAVIORS = ("ORCA", "HRVO")
# Defaults that differ per behaviour (tuned on scenarios 1 and 3, seeds 0-4: complete, no
# contact). ORCA needs the braking inflation of neighbours (without it, two robots meeting at a
# junction touch); HRVO has no time horizon, so inflated neighbours leave it no valid velocity in
# a 2 m corridor, and it needs slower driving while turning to keep off the walls.
_BEHAVIOR_DEFAULTS: dict[str, dict[str, float]] = {
    "ORCA": {"braking_share": 0.5, "heading_power": 1.0},
    "HRVO": {"braking_share": 0.0, "heading_power": 4.0},
}
# Configuration names (as ``semnav bench`` spells them) -> behaviour.
REACTIVE_CONFIGURATIONS = {"orca": "ORCA", "hrvo": "HRVO"}


def _import_navground() -> Any:
    """``navground.core``, imported on first use so that semnav does not need it otherwise."""
    try:
        import navground.core as core
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(
            "controllers.reactive needs navground (>= 0.7): pip install 'semnav[baselines]' "
            "or pip install navground"
        ) from exc
    return core


def _boundary_segments(world: Any) -> np.ndarray:
    """The edges of the physical boundaries (walls, obstacles) as an ``(n, 2, 2)`` array.

    Virtual boundaries are left out: the physics does not stop a robot there, and the reactive
    planners know nothing of the graph's other semantics either.
    """
    segments: list[tuple[tuple[float, float], tuple[float, float]]] = []
    for boundary in world.boundaries.values():
        if not boundary.kind.physical:
            continue
        vertices = list(boundary.vertices)
        if boundary.closed and len(vertices) > 2:
            vertices.append(vertices[0])
        segments.extend(itertools.pairwise(vertices))
    if not segments:
        return np.zeros((0, 2, 2))
    return np.asarray(segments, dtype=float)


def _closest_on_segments(p: np.ndarray, seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parameter ``t`` in [0, 1] of the point of each segment closest to ``p``, and distance."""
    a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    length2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", p - a, d) / length2, 0.0, 1.0)
    return t, np.linalg.norm(a + t[:, None] * d - p, axis=1)


def interface_waypoint(
    p: np.ndarray, p0: np.ndarray, p1: np.ndarray, clearance: float
) -> np.ndarray:
    """The point of the interface ``p0``–``p1`` closest to ``p``, at least ``clearance`` from
    both endpoints (the midpoint if the interface is shorter than ``2 * clearance``).

    The endpoints are where the walls beside the opening start: heading at the clipped point
    takes the robot through the opening, not at the wall next to it.

    Example:
        >>> interface_waypoint(np.array([0.0, 5.0]), np.array([1.0, 0.0]), np.array([1.0, 2.0]),
        ...                    0.4).tolist()
        [1.0, 1.6]
    """
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    if length <= 2.0 * clearance:
        return 0.5 * (p0 + p1)
    s = float(np.clip(np.dot(p - p0, d) / length, clearance, length - clearance))
    return p0 + d * (s / length)


def lane_waypoint(p0: np.ndarray, p1: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The point of the interface ``p0``–``p1`` ``offset`` from its right end, seen crossing it
    along ``normal`` (the midpoint if the interface is shorter than ``2 * offset``).

    Example:
        >>> lane_waypoint(np.array([1.0, 0.0]), np.array([1.0, 2.0]), np.array([1.0, 0.0]),
        ...               0.6).tolist()
        [1.0, 0.6]
    """
    d = p1 - p0
    length = float(np.hypot(d[0], d[1]))
    if length <= 2.0 * offset:
        return 0.5 * (p0 + p1)
    right = np.array([normal[1], -normal[0]])
    start, end = (p0, p1) if np.dot(p0 - p1, right) > 0.0 else (p1, p0)
    return start + (end - start) * (offset / length)


class ReactivePolicy:
    """ORCA or HRVO (navground's implementations) per robot, following the route's interfaces.

    Per step and agent the behaviour is given:

    - the agent's pose and twist (``v`` along the heading);
    - walls and obstacles: ORCA gets the edges of the physical boundaries within ``horizon_m``
      as line segments. navground's HRVO ignores line obstacles, so it gets points every
      ``wall_sample_m`` along the edges within ``wall_range_m`` (static discs of radius
      ``wall_point_radius_m``);
    - the other live agents within ``horizon_m`` as neighbours (footprint radius, velocity from
      heading and speed), inflated by ``braking_share`` of the two robots' braking distances;
    - a direction target: towards a waypoint on the active interface pushed ``lookahead_m``
      across it into the next area. The waypoint is ``lane_offset_m`` from the interface's
      right end (keep right, like the MPC's lane term: robots meeting head-on in a corridor
      are already apart) or, with ``lane_offset_m=None``, the point closest to the agent, in
      both cases at least ``radius + safety_margin`` from the ends. A direction, not a point
      target: the agent advances (and at the last interface finishes) on crossing the line,
      and a point target on it would make the behaviour brake on arrival;
    - a preferred speed that lets the robot slow to ``ω_max * turn_radius_m`` before an
      interface after which the route turns (and the area's speed limit).

    The desired velocity ``d`` becomes a forward speed ``v_cmd = |d| cos(Δθ)^heading_power``
    (``Δθ``: heading error; power 1 is navground's own unicycle projection) and navground's
    turn ``ω = Δθ / rotation_tau_s``; the action is ``a = (v_cmd - v) / T`` and ``ω``, both
    clipped to the robot's bounds (``T``: the env's control period).

    Telemetry per step: ``solve_time_s`` (agent -> seconds spent on that agent: building its
    environment state and ``compute_cmd``), ``solve_time_max_s``, ``solve_time_sum_s``,
    ``status`` (agent -> ``"ok"``), ``target`` and ``desired_velocity`` (agent -> ``[x, y]``).

    Args:
        behavior: ``"ORCA"`` or ``"HRVO"``.
        safety_margin_m: Clearance kept over the footprint, metres (the MPC's r_v - footprint).
        horizon_m: Radius around the agent of the neighbours (and ORCA's walls) it is told of.
        time_horizon_s: ORCA's time horizon for other agents (navground's default: 10 s).
        static_time_horizon_s: ORCA's time horizon for walls (navground's default: 10 s).
        lookahead_m: How far past the interface the direction target points.
        wall_sample_m: HRVO only: spacing of the wall points.
        wall_range_m: HRVO only: wall points farther than this are left out (HRVO's velocity
            obstacles have no time horizon: far walls would close off every direction).
        wall_point_radius_m: HRVO only: radius of the wall points.
        rotation_tau_s: Relaxation time of the turn towards the desired velocity.
        turn_radius_m: Radius the robot should turn with at the route's corners.
        braking_share: Share of the braking distances added to the neighbours' radius
            (``None``: the behaviour's default, ORCA 0.5, HRVO 0).
        hrvo_zero_own_velocity: HRVO only: report the agent's own velocity as zero to HRVO
            (see ``_act``: gives static obstacles a plain velocity obstacle).
        heading_power: Exponent of ``cos(Δθ)`` in ``v_cmd`` (``None``: ORCA 1, HRVO 4).
        lane_offset_m: Keep-right offset of the waypoint, or ``None`` for the closest point.

    Example:
        >>> from controllers.policy import Policy
        >>> policy = ReactivePolicy("HRVO")
        >>> isinstance(policy, Policy), policy.behavior
        (True, 'HRVO')
    """

    def __init__(
        self,
        behavior: str = "ORCA",
        *,
        safety_margin_m: float = 0.1,
        horizon_m: float = 3.0,
        time_horizon_s: float = 10.0,
        static_time_horizon_s: float = 10.0,
        lookahead_m: float = 1.0,
        wall_sample_m: float = 0.15,
        wall_range_m: float = 0.8,
        wall_point_radius_m: float = 0.0,
        rotation_tau_s: float = 0.5,
        turn_radius_m: float = 0.5,
        braking_share: float | None = None,
        hrvo_zero_own_velocity: bool = True,
        heading_power: float | None = None,
        lane_offset_m: float | None = 0.6,
    ) -> None:
        name = behavior.upper()
        if name not in BEHAVIORS:
            raise ValueError(f"behavior must be one of {BEHAVIORS}, got {behavior!r}")
        if safety_margin_m < 0.0 or horizon_m <= 0.0 or wall_sample_m <= 0.0:
            raise ValueError("safety_margin_m >= 0, horizon_m > 0 and wall_sample_m > 0 needed")
        self.behavior = name
        self.safety_margin_m = safety_margin_m
        self.horizon_m = horizon_m
        self.time_horizon_s = time_horizon_s
        self.static_time_horizon_s = static_time_horizon_s
        self.lookahead_m = lookahead_m
        self.wall_sample_m = wall_sample_m
        self.wall_range_m = wall_range_m
        self.wall_point_radius_m = wall_point_radius_m
        self.rotation_tau_s = rotation_tau_s
        self.turn_radius_m = turn_radius_m
        defaults = _BEHAVIOR_DEFAULTS[name]
        self.braking_share = defaults["braking_share"] if braking_share is None else braking_share
        self.hrvo_zero_own_velocity = hrvo_zero_own_velocity
        self.heading_power = defaults["heading_power"] if heading_power is None else heading_power
        self.lane_offset_m = lane_offset_m
        self._ng: Any = None
        self._robot: Any = None
        self._dt = 0.25
        self._behaviors: dict[str, Any] = {}
        self._omega: dict[str, float] = {}
        self._segments = np.zeros((0, 2, 2))
        self._world_version: int | None = None

    def __repr__(self) -> str:
        return f"ReactivePolicy({self.behavior!r}, safety_margin_m={self.safety_margin_m})"

    # -- Policy protocol ---------------------------------------------------------------------

    def reset(self, view: WorldView) -> None:
        """Make one fresh navground behaviour per agent of the episode."""
        ng = self._ng = _import_navground()
        self._robot = view.robot
        timing = getattr(view, "timing", None)
        self._dt = float(timing.control_period_s) if timing is not None else 0.25
        self._behaviors = {a: self._make_behavior(ng) for a in view.possible_agents}
        self._omega = dict.fromkeys(view.possible_agents, 0.0)
        self._refresh_walls(view)

    def predict(
        self, observations: Mapping[str, np.ndarray], view: WorldView
    ) -> tuple[dict[str, np.ndarray], dict]:
        """Actions ``{agent: [a, ω] float32}`` for the live agents in ``observations``."""
        if self._ng is None:
            self.reset(view)
        self._refresh_walls(view)
        states = view.states()
        live = [a for a in observations if a in states]
        tel: dict[str, Any] = {
            "behavior": self.behavior,
            "solve_time_s": {},
            "status": {},
            "target": {},
            "desired_velocity": {},
        }
        actions: dict[str, np.ndarray] = {}
        for agent in live:
            t0 = time.perf_counter()
            action, target, desired = self._act(agent, states, view)
            tel["solve_time_s"][agent] = time.perf_counter() - t0
            tel["status"][agent] = "ok"
            tel["target"][agent] = target
            tel["desired_velocity"][agent] = desired
            actions[agent] = action
        times = list(tel["solve_time_s"].values())
        tel["solve_time_max_s"] = max(times, default=0.0)
        tel["solve_time_sum_s"] = float(sum(times))
        return actions, tel

    # -- internals ---------------------------------------------------------------------------

    def _make_behavior(self, ng: Any) -> Any:
        robot = self._robot
        kinematics = ng.kinematics.AheadKinematics(robot.v_max_mps, robot.omega_max_radps)
        cls = ng.behaviors.ORCABehavior if self.behavior == "ORCA" else ng.behaviors.HRVOBehavior
        b = cls(kinematics, robot.footprint_radius_m)
        b.safety_margin = self.safety_margin_m
        b.horizon = self.horizon_m
        b.rotation_tau = self.rotation_tau_s
        # The env integrates our action, which may differ from the command (acceleration
        # bounds); the behaviour reads the actuated twist we set from the true state instead.
        b.assume_cmd_is_actuated = False
        if self.behavior == "ORCA":
            b.time_horizon = self.time_horizon_s
            b.static_time_horizon = self.static_time_horizon_s
        return b

    def _refresh_walls(self, view: WorldView) -> None:
        """Re-read the boundary edges whenever the graph changed (run-time edits, moving
        obstacles, whose current outline is in the graph)."""
        world = view.world
        if world.version != self._world_version:
            self._segments = _boundary_segments(world)
            self._world_version = world.version

    def _route_target(self, agent: str, p: np.ndarray, view: WorldView) -> tuple[np.ndarray, float]:
        """Point past the active interface the agent heads for (see the class docstring), and
        the preferred speed there: slow enough to make the turn into the next leg."""
        legs, mode = view.legs(agent), view.mode(agent)
        leg = legs[min(mode, len(legs) - 1)]
        p0, p1 = np.asarray(leg.p0, float), np.asarray(leg.p1, float)
        clearance = self._robot.footprint_radius_m + self.safety_margin_m
        normal = _crossing_normal(leg)
        if self.lane_offset_m is None:
            waypoint = interface_waypoint(p, p0, p1, clearance)
        else:
            waypoint = lane_waypoint(p0, p1, normal, max(self.lane_offset_m, clearance))
        target = waypoint + self.lookahead_m * normal
        robot = self._robot
        speed = robot.v_max_mps
        if mode + 1 < len(legs):
            # The reactive planners do not know that a unicycle turning at ω_max needs a radius
            # v / ω_max (2 m at full speed: the corridors' width). Where the route turns after
            # this interface, arrive at the turn speed, braking at half the deceleration bound.
            cos_turn = float(np.dot(normal, _crossing_normal(legs[mode + 1])))
            corner = max(robot.omega_max_radps * self.turn_radius_m, speed * max(cos_turn, 0.0))
            distance = float(np.hypot(*(waypoint - p)))
            speed = min(speed, math.sqrt(corner**2 + abs(robot.a_min_mps2) * distance))
        return target, speed

    def _wall_state(self, p: np.ndarray) -> list[Any]:
        """The boundary edges near ``p``: segments (ORCA) or sampled points (HRVO)."""
        ng, seg = self._ng, self._segments
        if len(seg) == 0:
            return []
        t, dist = _closest_on_segments(p, seg)
        if self.behavior == "ORCA":
            return [ng.LineSegment(a, b) for a, b in seg[dist <= self.horizon_m]]
        near = dist <= self.wall_range_m
        # HRVO: the part of each near edge within the horizon, as points wall_sample_m apart,
        # centred on the closest point so that the nearest wall point is always one of them.
        discs = []
        for (a, b), t0, d0 in zip(seg[near], t[near], dist[near], strict=True):
            direction = b - a
            length = float(np.hypot(direction[0], direction[1]))
            if length < 1e-9:
                discs.append(ng.Disc(a, self.wall_point_radius_m))
                continue
            half = math.sqrt(max(self.wall_range_m**2 - d0**2, 0.0))
            s0 = t0 * length
            k = np.arange(
                -math.floor(half / self.wall_sample_m), math.floor(half / self.wall_sample_m) + 1
            )
            s = s0 + k * self.wall_sample_m
            s = s[(s >= 0.0) & (s <= length)]
            for si in s:
                discs.append(ng.Disc(a + direction * (si / length), self.wall_point_radius_m))
        return discs

    def _act(
        self, agent: str, states: Mapping[str, np.ndarray], view: WorldView
    ) -> tuple[np.ndarray, list[float], list[float]]:
        ng, robot = self._ng, self._robot
        b = self._behaviors[agent]
        x, y, theta, v = (float(q) for q in states[agent])
        p = np.array([x, y])
        b.pose = ng.Pose2(p, theta)
        heading = np.array([math.cos(theta), math.sin(theta)])
        twist = ng.Twist2(v * heading, self._omega[agent], frame=ng.Frame.absolute)
        if self.behavior == "HRVO" and self.hrvo_zero_own_velocity:
            # navground's HRVO models static obstacles as agents that share the avoidance: the
            # cone's apex sits at half our velocity, so a wall is avoided only halfway. With our
            # velocity reported as zero that apex is at the origin (a plain velocity obstacle).
            b.twist = ng.Twist2((0.0, 0.0), 0.0, frame=ng.Frame.absolute)
        else:
            b.twist = twist
        b.actuated_twist = twist

        state = b.environment_state
        neighbours = []
        for k, other in enumerate(sorted(states)):
            if other == agent:
                continue
            q = states[other]
            if math.hypot(q[0] - x, q[1] - y) > self.horizon_m:
                continue
            vel = q[3] * np.array([math.cos(q[2]), math.sin(q[2])])
            # Velocity obstacles assume velocities change at once; ours change by at most
            # |a_min| T a step. A moving neighbour is inflated by a share of its braking distance
            # (as is, below, the agent itself) so that the avoidance starts early enough.
            grow = self.braking_share * (q[3] ** 2 + v**2) / (2.0 * abs(robot.a_min_mps2))
            neighbours.append(ng.Neighbor(q[:2], robot.footprint_radius_m + grow, vel, k))
        state.neighbors = neighbours
        walls = self._wall_state(p)
        if self.behavior == "ORCA":
            state.line_obstacles = walls
        else:
            state.static_obstacles = walls

        target, speed = self._route_target(agent, p, view)
        limit = view.world.areas[view.route(agent)[view.mode(agent)]].speed_limit_mps
        b.optimal_speed = min(speed, limit) if limit is not None else speed
        b.target = ng.Target.Direction(target - p)

        cmd = b.compute_cmd(self._dt, ng.Frame.relative, True)
        desired = [float(c) for c in b.desired_velocity]
        v_cmd, omega = float(cmd.velocity[0]), float(cmd.angular_speed)
        speed = math.hypot(*desired)
        if speed > 0.0 and self.heading_power != 1.0:
            # navground drives at the desired velocity's component along the heading
            # (|d| cos Δθ); the rest of |d| is lateral error that a unicycle turning at 0.5 rad/s
            # carries for a while. A higher power slows the robot more while it turns.
            cos_error = (desired[0] * math.cos(theta) + desired[1] * math.sin(theta)) / speed
            v_cmd = min(robot.v_max_mps, speed * max(cos_error, 0.0) ** self.heading_power)
        if math.hypot(*desired) < 1e-3:
            # navground turns towards the direction of any non-zero desired velocity, even of
            # rounding noise (1e-8 m/s pointing backwards): stopped, face the target instead.
            v_cmd = 0.0
            error = math.remainder(math.atan2(target[1] - y, target[0] - x) - theta, math.tau)
            omega = error / self.rotation_tau_s
        omega = float(np.clip(omega, robot.omega_min_radps, robot.omega_max_radps))
        accel = float(np.clip((v_cmd - v) / self._dt, robot.a_min_mps2, robot.a_max_mps2))
        self._omega[agent] = omega
        return np.array([accel, omega], dtype=np.float32), target.tolist(), desired


def _crossing_normal(leg: Any) -> np.ndarray:
    """Unit normal of a route leg's interface, pointing into the area it leads to."""
    d = np.asarray(leg.p1, float) - np.asarray(leg.p0, float)
    # ``side`` is the sign of cross(p1 - p0, q - p0) for q in that area.
    return leg.side * np.array([-d[1], d[0]]) / max(float(np.hypot(d[0], d[1])), 1e-12)


def make_reactive_policy(name: str) -> ReactivePolicy:
    """The reactive baseline for a benchmark configuration name: ``"orca"`` or ``"hrvo"``.

    Example:
        >>> make_reactive_policy("hrvo")
        ReactivePolicy('HRVO', safety_margin_m=0.1)
    """
    key = name.lower()
    if key not in REACTIVE_CONFIGURATIONS:
        raise ValueError(
            f"unknown reactive configuration {name!r}; known: {sorted(REACTIVE_CONFIGURATIONS)}"
        )
    return ReactivePolicy(REACTIVE_CONFIGURATIONS[key])
