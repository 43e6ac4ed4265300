"""The semnav PettingZoo ``ParallelEnv``: multi-robot navigation over a semantic map.

The env's specification (description, spaces, rewards, start, episode end, arguments, version
history) is the docstring of :class:`SemnavParallelEnv`: the one place that holds it.

``step`` is a fixed sequence of small stages (HighwayEnv style): validate and clip actions ->
physics substeps -> events (modes) -> observations -> reward terms (:mod:`semnav_env.rewards`)
-> terminations/truncations -> infos -> remove finished agents. The env orchestrates; the
physics (:mod:`semnav_env.physics`), observations (:mod:`semnav_env.observations`), rewards and
moving obstacles (:mod:`semnav_env.moving`) are computed in their own modules.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from semnav_env.api import RouteLeg
from semnav_env.moving import MovingObstacle
from semnav_env.observations import ObservationConfig, ObservationLayout, _observation_rows
from semnav_env.physics import PhysicsWorld, point_segment_distance
from semnav_env.rewards import REWARD_TERMS, Rewards, RewardWeights
from semnav_env.robot import RobotParams, Timing
from semnav_env.routes import crosses, point_in_polygon, route_legs
from semnav_env.semantics import UNCHANGED
from semnav_env.semantics.errors import StartPlacementError
from semnav_env.semantics.model import BoundaryKind, GoalPose, Point, Scenario, WorldModel
from semnav_env.world_view import WorldView

if TYPE_CHECKING:
    from semnav_env.render import Overlay, Renderer

RENDER_MODES = ("human", "rgb_array")
COLLISION_MODES = ("record", "terminate")

#: Fields of one robot's row of the global state (``env.state()``), in order. A robot that has
#: finished (goal or collision) has an all-zero row, so ``active`` tells rows apart.
STATE_FIELDS = (
    "active",  # 1.0 while the robot is in env.agents, else 0.0 (and the row is padding)
    "x",  # world frame [m]
    "y",  # world frame [m]
    "cos_theta",  # heading as cos/sin (continuous, as in the observations)
    "sin_theta",
    "v",  # speed [m/s]
    "route_progress",  # mode / (len(route) - 1)
    "areas_left",  # areas of the route still to enter
    "distance_to_go",  # [m], as in the observation's route_progress slice
)

#: Keys ``reset(options=...)`` takes (any other key is ignored with a ``UserWarning``).
RESET_OPTIONS = ("start_poses",)


@dataclass(frozen=True, kw_only=True)
class EnvConfig:
    """Options of the env, validated on creation.

    Attributes:
        render_mode: None, ``"human"`` or ``"rgb_array"``.
        max_cycles: Truncation after this many control steps; None takes the scenario's.
        collision_mode: ``"record"`` (report only) or ``"terminate"`` (end the agent's episode).
        physics_substeps: Fixed pymunk substeps per 0.25 s control period.
        observation: Observation settings.
        reward_weights: Weights of the reward terms.
        robot: Robot limits and footprint (Table I).
        start_heading_noise_rad: Half-width of the uniform heading perturbation at reset.
        start_clearance_m: Extra clearance of start poses to area edges, boundaries, agents.
        start_max_tries: Rejection-sampling draws per agent before giving up.
        render_size_px: Width of rendered frames in pixels (height follows the map's aspect).

    Example:
        >>> EnvConfig(max_cycles=100).collision_mode
        'record'
    """

    render_mode: str | None = None
    max_cycles: int | None = None
    collision_mode: Literal["record", "terminate"] = "record"
    physics_substeps: int = Timing().physics_substeps
    observation: ObservationConfig = field(default_factory=ObservationConfig)
    reward_weights: RewardWeights = field(default_factory=RewardWeights)
    robot: RobotParams = field(default_factory=RobotParams)
    start_heading_noise_rad: float = 0.1
    # r_soft - footprint: a start pose already satisfies the MPC's soft clearance (Table I).
    start_clearance_m: float = RobotParams().soft_radius_m - RobotParams().footprint_radius_m
    start_max_tries: int = 1000
    render_size_px: int = 640

    def __post_init__(self) -> None:
        if self.render_mode is not None and self.render_mode not in RENDER_MODES:
            raise ValueError(
                f"render_mode must be None or one of {RENDER_MODES}, got {self.render_mode!r}"
            )
        if self.max_cycles is not None and not (
            isinstance(self.max_cycles, int) and self.max_cycles >= 1
        ):
            raise ValueError(f"max_cycles must be None or an int >= 1, got {self.max_cycles!r}")
        if self.collision_mode not in COLLISION_MODES:
            raise ValueError(
                f"collision_mode must be one of {COLLISION_MODES}, got {self.collision_mode!r}"
            )
        for name in ("physics_substeps", "start_max_tries", "render_size_px"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        for name, typ in (
            ("observation", ObservationConfig),
            ("reward_weights", RewardWeights),
            ("robot", RobotParams),
        ):
            if not isinstance(getattr(self, name), typ):
                raise TypeError(f"{name} must be a {typ.__name__}, got {getattr(self, name)!r}")
        for name in ("start_heading_noise_rad", "start_clearance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")


ENV_OPTIONS = tuple(f.name for f in fields(EnvConfig))


def _polygon_segments(poly: Sequence[Point]) -> np.ndarray:
    pts = list(poly)
    return np.array([(*pts[i], *pts[(i + 1) % len(pts)]) for i in range(len(pts))], dtype=float)


_Leg = RouteLeg  # former private name


def _resolve_scenario(scenario: str | Path | Scenario) -> Scenario:
    from semnav_env.semantics import load_scenario

    if isinstance(scenario, Scenario):
        return scenario
    if not isinstance(scenario, (str, Path)):
        raise TypeError(f"scenario must be a name, a path or a Scenario, got {scenario!r}")
    return load_scenario(scenario)


class SemnavParallelEnv(ParallelEnv):  # type: ignore[misc]  # pettingzoo is untyped
    """Multi-robot navigation over a semantic map (PettingZoo ``ParallelEnv``).

    Build it through :func:`semnav_env.parallel_env`. What controllers may rely on beyond this
    (the world view, run-time edits) is in ``semnav_env/env_contract.md``.

    Description:
        Unicycle robots drive along routes of areas of a semantic map (RDF; walls, obstacles,
        virtual boundaries, interfaces between areas, labels such as speed limits). A
        robot's *mode* is the index into its route of the area it is in; it increments when
        the robot's centre crosses the active interface (the segment between its positions at
        the start and the end of the control step meets the interface line and ends on the
        next area's side; several crossings in one step all count). The physics is pymunk at
        a fixed 0.25 s control period with ``physics_substeps`` substeps. Walls and obstacles
        of the map are static shapes; moving obstacles (:meth:`add_moving_obstacle`) are
        kinematic bodies whose poses are state (:attr:`world`), not graph edits.

    Action Space:
        Per agent a ``Box`` of shape ``(2,)``, float32: ``[a, omega]`` (m/s², rad/s) within
        Table I's bounds (``RobotParams.action_low``/``action_high``). Every live agent must
        get an action; NaN/inf, a wrong shape or an unknown/finished agent is an error;
        finite out-of-bound values are **clipped** and ``infos[agent]["action_clipped"]`` says
        so. The speed ``v`` is clipped to ``[v_min, min(v_max, speed limit of the current
        area)]``, the area being the one at the start of the step.

    Observation Space:
        Per agent a ``Box`` of ``observation_layout.size`` float32 values in named slices
        (:mod:`semnav_env.observations`): own state, route progress, the active and the next
        interface in the agent's frame, range readings, the nearest neighbours. Equal boxes,
        one object per agent. ``state()`` is PettingZoo's global state (``state_space``; rows
        :data:`STATE_FIELDS` per possible agent, then the elapsed fraction of the episode).

    Rewards:
        ``sum(weight * term)`` over the terms of :mod:`semnav_env.rewards` (``progress``,
        ``goal``, ``collision``, ``control_effort``, ``time``), weights
        ``EnvConfig.reward_weights``; ``infos[agent]["reward_terms"]`` holds the unweighted
        terms under the names of the weights.

    Starting State:
        Uniform in the first route area (rejection sampling: the footprint inside the area
        with ``start_clearance_m`` to its edges and to every boundary, and ``2 r +
        start_clearance_m`` between agents; at most ``start_max_tries`` draws per agent, then
        a ``StartPlacementError``), heading at the midpoint of the first interface plus a
        uniform perturbation of ``+-start_heading_noise_rad``, ``v = 0``.
        ``reset(options={"start_poses": ...})`` gives some or all poses instead.

    Episode End:
        *Termination* when the agent's centre enters the last area of its route (the paper's
        task: reach I_3 after crossing S_0, S_1, S_2); where the scenario gives it a goal pose,
        once its centre is within the goal's tolerance in the last area (and its heading, if
        the goal has one). With ``collision_mode="terminate"`` also on its first collision:
        any contact of its footprint with another agent, a wall or an obstacle at any substep
        (depth >= 0, touching counts; ``"record"`` only reports it in ``infos``).
        *Truncation* after ``max_cycles`` control steps. Finished agents leave ``env.agents``;
        with the scenario's ``finish = "leave"`` (the paper's) they leave the physics too, with
        ``"park"`` an agent that reached its goal stays where it stopped as an obstacle of the
        map (``parked_<agent>``, removed at ``reset``).

    Arguments:
        scenario: A built-in scenario name, a scenario file, or a loaded ``Scenario``.
        config: The env options (:class:`EnvConfig`: render mode, max cycles, collision mode,
            substeps, observation settings, reward weights, robot, start sampling).
        semantic_map: The map to use instead of loading ``scenario.map_path`` (the env
            subscribes to it, so edits made to it reach the physics).

    Version History:
        * ``semnav_v0``: the current version (``metadata["name"]``); changes are listed in
          ``CHANGELOG.md``.

    Example:
        >>> import numpy as np, semnav_env
        >>> env = semnav_env.parallel_env("scenario1", max_cycles=5)
        >>> obs, infos = env.reset(seed=0)
        >>> obs, rew, term, trunc, infos = env.step(
        ...     {a: np.array([0.5, 0.0], np.float32) for a in env.agents})
        >>> infos["robot_0"]["mode"], sorted(infos["robot_0"]["reward_terms"])[:2]
        (0, ['collision', 'control_effort'])
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "semnav_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Path | Scenario,
        config: EnvConfig | None = None,
        semantic_map: Any | None = None,
    ) -> None:
        from semnav_env.semantics import load_map

        self.config = config if config is not None else EnvConfig()
        if not isinstance(self.config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig, got {self.config!r}")
        self.scenario = _resolve_scenario(scenario)
        self.semantic_map = (
            semantic_map if semantic_map is not None else load_map(self.scenario.map_path)
        )
        self.robot = self.config.robot
        self.timing = Timing(physics_substeps=self.config.physics_substeps)
        self.render_mode = self.config.render_mode
        self.max_cycles = (
            self.config.max_cycles
            if self.config.max_cycles is not None
            else self.scenario.max_cycles
        )
        self.possible_agents = list(self.scenario.agents)
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._routes = {r.agent: tuple(r.areas) for r in self.scenario.routes}
        for agent, route in self._routes.items():
            if len(route) < 2:
                raise ValueError(
                    f"{self.scenario.source}: agent {agent!r} has a route of "
                    f"{len(route)} area(s); it needs at least 2"
                )
        world = self.semantic_map.world
        self.physics = PhysicsWorld(world, self.possible_agents, self.robot, self.timing)
        self._goals = {r.agent: r.goal for r in self.scenario.routes}
        self._legs = {
            a: self._route_legs(world, r, self._goals[a]) for a, r in self._routes.items()
        }
        self._layout = ObservationLayout(self.config.observation)
        xmin, ymin, xmax, ymax = world.bounds()
        extent = max(abs(xmin), abs(ymin), abs(xmax), abs(ymax), xmax - xmin, ymax - ymin)
        self._obs_space = self._layout.space(
            extent + 10.0, self.robot.v_max_mps, max(len(r) for r in self._routes.values())
        )
        self._act_space = spaces.Box(
            low=np.array(self.robot.action_low, dtype=np.float32),
            high=np.array(self.robot.action_high, dtype=np.float32),
            dtype=np.float32,
        )
        # Every agent gets its own space objects: a space carries its own RNG, so with one
        # shared object seeding (or sampling) one agent's space would move every agent's.
        self._obs_spaces = {a: _copy_box(self._obs_space) for a in self.possible_agents}
        self._act_spaces = {a: _copy_box(self._act_space) for a in self.possible_agents}
        self.state_space = self._make_state_space()
        self._act_lo = np.array(self.robot.action_low, dtype=float)
        self._act_hi = np.array(self.robot.action_high, dtype=float)
        # lo_a, lo_w, hi_a, hi_w
        self._act_bounds = (*self._act_lo.tolist(), *self._act_hi.tolist())
        # Per-agent step state as Python lists: a handful of agents, read and written one
        # scalar at a time, where numpy's scalar indexing costs more than the arithmetic.
        self._modes = [0] * len(self.possible_agents)
        self._togo = [0.0] * len(self.possible_agents)
        self._rng = np.random.default_rng()
        self._has_reset = False
        self.step_count = 0
        self._graph_changed = False
        self._speed_limits = self._area_speed_limits(world)
        # Per agent and mode, everything the step needs that only changes with the mode (or a
        # graph edit): cached as nested lists, indexed ``[agent][mode]``.
        self._legs_of = [self._legs[a] for a in self.possible_agents]
        self._n_legs = [len(legs) for legs in self._legs_of]
        self._geom = self._leg_table()
        self._caps = self._cap_table()
        # The observation box's bounds in float64 (exact), for clipping without casts.
        self._obs_low = self._obs_space.low.astype(float)
        self._obs_high = self._obs_space.high.astype(float)
        self._rewards = Rewards(
            self.config.reward_weights,
            a_bound=max(abs(self.robot.a_min_mps2), abs(self.robot.a_max_mps2)),
            omega_bound=max(abs(self.robot.omega_min_radps), abs(self.robot.omega_max_radps)),
        )
        self._overlay: Overlay | None = None
        self._renderer: Renderer | None = None
        self.world_view = WorldView(self)
        self._map_version0 = self.semantic_map.version
        self._moving: dict[str, MovingObstacle] = {}
        # Moving obstacles are state, not graph edits: the graph holds each one at its
        # reference pose (its first waypoint) and ``world`` a snapshot with it where it is
        # now, whose version counts graph edits plus pose updates (so it is unique per state).
        self._pose_ticks = 0
        self._posed: WorldModel | None = None
        self._parked: list[str] = []  # boundary names of the robots parked this episode
        self.semantic_map.subscribe(self._on_graph_change)

    # -- spaces ---------------------------------------------------------------------------------

    def observation_space(self, agent: str) -> spaces.Box:
        """The agent's observation Box: equal for all agents, one object per agent (the same
        object on every call)."""
        self._check_known(agent)
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        """The agent's action Box (``[a, omega]`` within Table I's bounds): equal for all
        agents, one object per agent."""
        self._check_known(agent)
        return self._act_spaces[agent]

    def _make_state_space(self) -> spaces.Box:
        """The Box of :meth:`state`: one row of :data:`STATE_FIELDS` per possible agent, then
        the episode's elapsed fraction ``step_count / max_cycles``."""
        own = self._layout.slices["own_state"].start
        prog = self._layout.slices["route_progress"].start
        lo_obs, hi_obs = self._obs_space.low, self._obs_space.high
        # active, x, y, cos, sin, v from the observation's own_state bounds (v_cap dropped);
        # route progress, areas left, distance to go from its route_progress bounds.
        row_lo = np.concatenate(([0.0], lo_obs[own : own + 5], lo_obs[prog : prog + 3]))
        row_hi = np.concatenate(([1.0], hi_obs[own : own + 5], hi_obs[prog : prog + 3]))
        n = len(self.possible_agents)
        low = np.concatenate((np.tile(row_lo, n), [0.0])).astype(np.float32)
        high = np.concatenate((np.tile(row_hi, n), [1.0])).astype(np.float32)
        return spaces.Box(low=low, high=high, dtype=np.float32)

    def state(self) -> np.ndarray:
        """The global state (PettingZoo's ``state()``), for centralised critics.

        A float32 vector in ``state_space``: for every agent of ``possible_agents``, in that
        order, the row :data:`STATE_FIELDS` (all zeros once the agent has finished), then the
        elapsed fraction of the episode (``step_count / max_cycles``). Its size is fixed:
        ``len(possible_agents) * len(STATE_FIELDS) + 1``. One agent's raw
        ``(x, y, theta, v)`` is ``env.world_view.state(agent)``.

        Raises:
            RuntimeError: before ``reset``.

        Example:
            >>> import semnav_env
            >>> env = semnav_env.parallel_env("scenario1")
            >>> _ = env.reset(seed=0)
            >>> s = env.state()
            >>> s.shape == env.state_space.shape and env.state_space.contains(s)
            True
        """
        if not self._has_reset:
            raise RuntimeError("state() called before reset(); call env.reset(seed=...) first")
        k = len(STATE_FIELDS)
        out = np.zeros(len(self.possible_agents) * k + 1)
        states = self.physics.states.tolist()
        for a in self.agents:
            i = self._index[a]
            x, y, theta, v = states[i]
            n = self._n_legs[i]
            m = self._modes[i]
            out[i * k : (i + 1) * k] = (
                1.0,
                x,
                y,
                math.cos(theta),
                math.sin(theta),
                v,
                m / n,
                n - m,
                self._togo[i],
            )
        out[-1] = min(self.step_count / self.max_cycles, 1.0)
        return np.clip(out, self.state_space.low, self.state_space.high).astype(np.float32)

    @property
    def observation_layout(self) -> ObservationLayout:
        """The named slices of the observation vector."""
        return self._layout

    # -- read access (for the world view) -------------------------------------------------------

    def route(self, agent: str) -> tuple[str, ...]:
        self._check_known(agent)
        return self._routes[agent]

    def legs(self, agent: str) -> tuple[RouteLeg, ...]:
        self._check_known(agent)
        return self._legs[agent]

    def goal(self, agent: str) -> GoalPose | None:
        self._check_known(agent)
        return self._goals[agent]

    def mode(self, agent: str) -> int:
        self._check_known(agent)
        return int(self._modes[self._index[agent]])

    def agent_state(self, agent: str) -> np.ndarray:
        """A copy of one agent's ``(x, y, theta, v)`` (``world_view.state(agent)`` reads it;
        ``state()`` is PettingZoo's global state)."""
        self._check_known(agent)
        row: np.ndarray = self.physics.states[self._index[agent]].copy()
        return row

    # -- run-time graph edits -------------------------------------------------------------------

    def set_area_label(
        self,
        area: str,
        *,
        speed_limit_mps: Any = UNCHANGED,
        clearance_m: Any = UNCHANGED,
        keep_out: Any = UNCHANGED,
    ) -> WorldModel:
        """Change an area's labels; ``None`` removes a numeric label, unset ones stay.

        Forwards to ``SemanticMap.set_area_label`` (which validates the values); the
        physics and the world view follow at once, and the next step's infos say
        ``graph_changed``.

        Example:
            >>> import semnav_env
            >>> env = semnav_env.parallel_env("scenario1")
            >>> _ = env.reset(seed=0)
            >>> env.set_area_label("H_0_0", speed_limit_mps=0.3).areas["H_0_0"].speed_limit_mps
            0.3
        """
        return self.semantic_map.set_area_label(
            area, speed_limit_mps=speed_limit_mps, clearance_m=clearance_m, keep_out=keep_out
        )

    def add_boundary(
        self,
        name: str,
        kind: BoundaryKind,
        vertices: Sequence[Point],
        *,
        areas: Sequence[str],
        closed: bool = True,
    ) -> WorldModel:
        """Add a wall, obstacle or virtual boundary (``SemanticMap.add_boundary``)."""
        return self.semantic_map.add_boundary(name, kind, vertices, areas=areas, closed=closed)

    def move_boundary(self, name: str, vertices: Sequence[Point]) -> WorldModel:
        """Move a boundary to new vertices (``SemanticMap.move_boundary``)."""
        return self.semantic_map.move_boundary(name, vertices)

    def remove_boundary(self, name: str) -> WorldModel:
        """Remove a boundary (``SemanticMap.remove_boundary``)."""
        return self.semantic_map.remove_boundary(name)

    # -- moving obstacles -----------------------------------------------------------------------

    def add_moving_obstacle(
        self,
        name: str,
        outline: Sequence[Point],
        waypoints: Sequence[Point],
        speed_mps: float,
        *,
        areas: Sequence[str],
        motion: Literal["pingpong", "loop"] = "pingpong",
    ) -> MovingObstacle:
        """Add an obstacle that moves along ``waypoints`` at ``speed_mps`` (issue 7).

        It becomes an ``sn:Obstacle`` of ``areas`` in the graph at its first waypoint (so
        Algorithm 1 hands it to every agent whose semantic horizon covers one of them) and a
        kinematic body in the physics. Every control step the env moves the body along its
        path; the graph is not edited: ``world`` (and the world view's) has it at its current
        pose, and ``world_view.moving_obstacles`` gives its motion (see
        :mod:`semnav_env.moving`). Contacts with it are collisions of kind ``"obstacle"``.
        Added before ``reset`` it starts at the first waypoint at every reset; added during an
        episode it starts there now. It stays across resets until removed.

        Args:
            name: New boundary name.
            outline: Polygon ring around the reference point (body frame), metres.
            waypoints: Path of the reference point (>= 2 points), metres.
            speed_mps: Constant speed along the path.
            areas: Every area the obstacle can enter.
            motion: ``"pingpong"`` (back and forth) or ``"loop"``.

        Example:
            >>> import numpy as np, semnav_env
            >>> env = semnav_env.parallel_env("scenario1")
            >>> box = [(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)]
            >>> _ = env.add_moving_obstacle("cart", box, [(4.0, 1.0), (7.0, 1.0)], 0.5,
            ...                             areas=["H_0_0"])
            >>> _ = env.reset(seed=0)
            >>> env.world_view.world.boundaries["cart"].vertices[0]
            (3.8, 0.8)
            >>> _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
            >>> env.world_view.world.boundaries["cart"].vertices[0]  # 0.5 m/s for 0.25 s
            (3.925, 0.8)
            >>> env.semantic_map.world.boundaries["cart"].vertices[0]  # the graph: unchanged
            (3.8, 0.8)
        """
        t = self.step_count * self.timing.control_period_s if self._has_reset else 0.0
        ob = MovingObstacle(
            name,
            tuple(outline),
            tuple(waypoints),
            float(speed_mps),
            tuple(areas),
            motion,
            start_time_s=t,
        )
        if name in self._moving:
            raise ValueError(f"moving obstacle {name!r} already exists")
        self.semantic_map.add_boundary(
            name, BoundaryKind.OBSTACLE, ob.vertices_at(t), areas=ob.areas, closed=True
        )
        self._moving[name] = ob
        self._posed = None
        self.physics.add_kinematic(name, ob.outline, ob.position(t))
        return ob

    def remove_moving_obstacle(self, name: str) -> WorldModel:
        """Remove a moving obstacle from the graph and the physics."""
        if name not in self._moving:
            raise KeyError(f"no moving obstacle {name!r} (have: {sorted(self._moving)})")
        del self._moving[name]
        self._posed = None
        self.physics.remove_kinematic(name)
        return self.semantic_map.remove_boundary(name)

    @property
    def moving_obstacles(self) -> Mapping[str, MovingObstacle]:
        """The moving obstacles by name (read-only copy)."""
        return dict(self._moving)

    def _stage_moving_paths(self) -> None:
        """Hand the physics each moving obstacle's path over the coming control step."""
        if not self._moving:
            return
        dt = self.timing.substep_s
        t0 = self.step_count * self.timing.control_period_s
        times = t0 + dt * np.arange(self.timing.physics_substeps + 1)
        for name, ob in self._moving.items():
            self.physics.set_kinematic_path(name, ob.positions(times))

    @property
    def world(self) -> WorldModel:
        """The world now: the graph's snapshot, with every moving obstacle at its current pose.

        Without moving obstacles it is ``semantic_map.world``. With them it is a snapshot the
        graph does not hold (``SemanticMap.posed``), built once per control step when first
        read; its ``version`` is unique per state (graph edits plus pose updates), so caches
        keyed on it follow the obstacles, while ``semantic_map.version`` counts graph edits.
        """
        if not self._moving:
            return self.semantic_map.world
        version = self.semantic_map.version + self._pose_ticks
        posed = self._posed
        if posed is None or posed.version != version:
            t = self.step_count * self.timing.control_period_s
            posed = self._posed = self.semantic_map.posed(
                {n: ob.vertices_at(t) for n, ob in self._moving.items()}, version=version
            )
        return posed

    def _moved(self) -> None:
        """The moving obstacles have new poses (a step or a reset): a new ``world``."""
        if self._moving:
            self._pose_ticks += 1
            self._posed = None

    def _on_graph_change(self, world: WorldModel) -> None:
        # A moving obstacle removed from the graph (remove_boundary, here or on the map) is
        # removed for good: otherwise the next step would move a boundary that is gone.
        for name in [n for n in self._moving if n not in world.boundaries]:
            del self._moving[name]
            self.physics.remove_kinematic(name)
        self._posed = None
        self.physics.set_world(world)
        self._speed_limits = self._area_speed_limits(world)
        self._caps = self._cap_table()
        self._graph_changed = True

    # -- cached geometry ------------------------------------------------------------------------

    def _leg_table(self) -> list[list[list[float]]]:
        """``[agent][mode]`` -> 12 floats: the route_progress slice (distance to go left 0), the
        active interface's endpoints, the next one's and its exists flag."""
        table = np.zeros((len(self.possible_agents), max(self._n_legs) + 1, 12))
        for i, legs in enumerate(self._legs_of):
            n = len(legs)
            for m in range(n + 1):
                leg = legs[min(m, n - 1)]
                table[i, m, 0:7] = (m / n, n - m, 0.0, *leg.p0, *leg.p1)
                if m + 1 < n:
                    nl = legs[m + 1]
                    table[i, m, 7:12] = (*nl.p0, *nl.p1, 1.0)
        return table.tolist()

    def _cap_table(self) -> list[list[float]]:
        """``[agent][mode]``: the speed cap in force in each mode's area [m/s]."""
        caps = np.full((len(self.possible_agents), max(self._n_legs) + 1), self.robot.v_max_mps)
        for i, a in enumerate(self.possible_agents):
            for m, area in enumerate(self._routes[a]):
                lim = self._speed_limits.get(area)
                if lim is not None:
                    caps[i, m] = min(caps[i, m], lim)
        return [[float(c) for c in row] for row in caps]

    @staticmethod
    def _area_speed_limits(world: WorldModel) -> dict[str, float]:
        return {
            n: a.speed_limit_mps for n, a in world.areas.items() if a.speed_limit_mps is not None
        }

    @staticmethod
    def _route_legs(
        world: WorldModel, route: tuple[str, ...], goal: GoalPose | None = None
    ) -> tuple[RouteLeg, ...]:
        return route_legs(world, route, goal)

    # -- reset ----------------------------------------------------------------------------------

    def reset(
        self, seed: int | None = None, options: Mapping[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` makes it reproducible bit for bit.

        Args:
            seed: Seeds the start-pose sampling (None: continue the current generator).
            options: None, or a mapping of these keys (:data:`RESET_OPTIONS`; any other key
                is ignored with a ``UserWarning`` naming it):

                * ``"start_poses"``: ``{agent: (x, y, theta)}`` for some or all agents. Each
                  position must lie in the first area of the agent's route; the agents left
                  out are sampled as usual, clear of the given ones (the given poses are not
                  checked against walls or each other: that is the caller's choice).

        Raises:
            ValueError: a start pose that is malformed, not finite or outside its agent's
                first area.
            KeyError: a start pose for an unknown agent.

        Example:
            >>> import semnav_env
            >>> env = semnav_env.parallel_env("scenario1")
            >>> _ = env.reset(seed=0, options={"start_poses": {"robot_0": (3.0, 1.0, 0.0)}})
            >>> env.world_view.state("robot_0").tolist()
            [3.0, 1.0, 0.0, 0.0]
        """
        given = self._check_reset_options(options)
        if seed is not None:
            # numpy would take a bool or a float array and fail deep inside on -1 or "abc".
            if (
                isinstance(seed, bool | np.bool_)
                or not isinstance(seed, int | np.integer)
                or seed < 0
            ):
                raise ValueError(f"reset seed must be None or an integer >= 0, got {seed!r}")
            self._rng = np.random.default_rng(int(seed))
        self.agents = list(self.possible_agents)
        self._modes = [0] * len(self.possible_agents)
        self.step_count = 0
        for name in self._parked:  # last episode's parked robots
            self.semantic_map.remove_boundary(name)
        self._parked = []
        if self._moving:
            # Every moving obstacle starts over at its first waypoint (the episode's t = 0).
            self._moving = {n: replace(ob, start_time_s=0.0) for n, ob in self._moving.items()}
            for name, ob in self._moving.items():
                self.physics.remove_kinematic(name)
                self.physics.add_kinematic(name, ob.outline, ob.position(0.0))
            self._moved()
        self._graph_changed = False
        self.physics.reset(self._sample_starts(given))
        for i, (x, y, _, _) in enumerate(self.physics.states.tolist()):
            self._togo[i] = self._distance_to_go(i, x, y)
        self._has_reset = True
        obs = self._observe(list(range(len(self.agents))))
        infos = {
            a: {
                "mode": 0,
                "area": self._routes[a][0],
                "events": [],
                "collisions": [],
                "reward_terms": dict.fromkeys(REWARD_TERMS, 0.0),
                "graph_changed": False,
                "reached_goal": False,
                "action_clipped": False,
            }
            for a in self.agents
        }
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def _check_reset_options(
        self, options: Mapping[str, Any] | None
    ) -> dict[int, tuple[float, float, float]]:
        """The validated ``start_poses`` of ``reset(options=...)`` by agent index."""
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise TypeError(f"reset options must be a mapping or None, got {options!r}")
        unknown = sorted(map(str, set(options) - set(RESET_OPTIONS)))
        if unknown:
            # A warning, not an error: PettingZoo's own api_test and parallel_api_test call
            # reset(options={"options": 1}) and require it to be accepted.
            warnings.warn(
                f"unknown reset option(s) {unknown} ignored; known: {list(RESET_OPTIONS)}",
                UserWarning,
                stacklevel=3,
            )
        poses = options.get("start_poses") or {}
        if not isinstance(poses, Mapping):
            raise ValueError(f"start_poses must map agent -> (x, y, theta), got {poses!r}")
        world = self.semantic_map.world
        out = {}
        for agent, pose in poses.items():
            self._check_known(agent)
            try:
                p = np.asarray(pose, dtype=float)
            except (TypeError, ValueError) as err:
                raise ValueError(f"start pose of {agent!r} is not numeric: {pose!r}") from err
            if p.shape != (3,) or not np.isfinite(p).all():
                raise ValueError(
                    f"start pose of {agent!r} must be 3 finite floats (x, y, theta), got {pose!r}"
                )
            first = self._routes[agent][0]
            if not point_in_polygon(p[:2], world.areas[first].polygon):
                raise ValueError(
                    f"start pose of {agent!r} at {p[:2].tolist()} is not in the "
                    f"first area of its route, {first!r}"
                )
            x, y, theta = p.tolist()
            out[self._index[agent]] = (x, y, math.atan2(math.sin(theta), math.cos(theta)))
        return out

    def _sample_starts(
        self, given: Mapping[int, tuple[float, float, float]] | None = None
    ) -> np.ndarray:
        """Start poses by rejection sampling (see the module docstring); agents in ``given``
        (index -> ``(x, y, theta)``) start there and the others keep clear of them."""
        given = given or {}
        world = self.semantic_map.world
        r = self.robot.footprint_radius_m
        clear = self.config.start_clearance_m
        bsegs = [s for b in world.boundaries.values() for s in _segments_of(b.vertices, b.closed)]
        bseg = np.array(bsegs, dtype=float).reshape(-1, 4)
        states = np.zeros((len(self.possible_agents), 4))
        placed: list[tuple[float, float]] = [(x, y) for x, y, _ in given.values()]
        for i, agent in enumerate(self.possible_agents):
            if i in given:
                states[i] = (*given[i], 0.0)
                continue
            area = world.areas[self._routes[agent][0]]
            poly = area.polygon
            edges = _polygon_segments(poly)
            xs, ys = zip(*poly, strict=True)
            for _ in range(self.config.start_max_tries):
                x = self._rng.uniform(min(xs), max(xs))
                y = self._rng.uniform(min(ys), max(ys))
                if not point_in_polygon((x, y), poly):
                    continue
                p = np.array([[x, y]])
                if point_segment_distance(p, edges).min() < r + clear:
                    continue
                if bseg.size and point_segment_distance(p, bseg).min() < r + clear:
                    continue
                if any(math.dist((x, y), q) < 2 * r + clear for q in placed):
                    continue
                break
            else:
                sharing = sum(self._routes[a][0] == area.name for a in self.possible_agents)
                fit = _start_capacity(poly, edges, bseg, r + clear, 2 * r + clear)
                raise StartPlacementError(
                    self.scenario.source,
                    f"could not place agent {agent!r} in area {area.name!r} clear of walls "
                    f"and other agents after {self.config.start_max_tries} tries: "
                    f"{sharing} agent(s) start there and about {fit} fit (footprint radius "
                    f"{r:g} m, start_clearance_m {clear:g} m)",
                    agent=agent,
                    field="route",
                )
            leg = self._legs[agent][0]
            mx, my = (leg.p0[0] + leg.p1[0]) / 2, (leg.p0[1] + leg.p1[1]) / 2
            noise = self.config.start_heading_noise_rad
            heading = math.atan2(my - y, mx - x) + self._rng.uniform(-noise, noise)
            states[i] = (x, y, math.atan2(math.sin(heading), math.cos(heading)), 0.0)
            placed.append((x, y))
        return states

    # -- step -----------------------------------------------------------------------------------

    def step(
        self, actions: Mapping[str, Any]
    ) -> tuple[
        dict[str, np.ndarray], dict[str, float], dict[str, bool], dict[str, bool], dict[str, Any]
    ]:
        """Advance one control period (0.25 s) for all live agents.

        Raises:
            RuntimeError: before ``reset``.
            KeyError: an action for an unknown or finished agent, or none for a live agent.
            ValueError: an action of the wrong shape, or NaN/inf.
        """
        names = self.possible_agents
        index = self._index
        live = [index[a] for a in self.agents]
        act, clipped = self._stage_actions(actions, live)
        phys = self.physics
        prev_pos = phys.states.tolist()  # by agent index
        self._stage_moving_paths()
        contacts = phys.step(act, np.array(self._v_caps(range(len(names)))))
        self.step_count += 1
        self._moved()  # the world now has the obstacles at their new poses (no graph edit)
        events = self._stage_events(live, prev_pos)
        collisions: dict[int, list[dict[str, Any]]] = {i: [] for i in live}
        for c in contacts:
            collisions[c.agent].append({"with": c.other, "kind": c.kind, "depth_m": c.depth_m})
        modes = self._modes
        n_legs = self._n_legs
        reached = {i: modes[i] == n_legs[i] and self._at_goal(i) for i in live}
        obs = self._observe(live)
        rewards, terms = self._stage_rewards(live, act, collisions, reached)
        terminations, truncations, infos = {}, {}, {}
        truncate = self.step_count >= self.max_cycles
        end_on_hit = self.config.collision_mode == "terminate"
        changed = self._graph_changed
        self._graph_changed = False
        done = []
        for i in live:
            a = names[i]
            term = reached[i] or (end_on_hit and bool(collisions[i]))
            trunc = truncate and not term
            terminations[a] = term
            truncations[a] = trunc
            m = modes[i]
            infos[a] = {
                "mode": m,
                "area": self._routes[a][m],
                "events": events[i],
                "collisions": collisions[i],
                "reward_terms": terms[i],
                "graph_changed": changed,
                "reached_goal": reached[i],
                "action_clipped": clipped[i],
            }
            if term or trunc:
                done.append(a)
        park = self.scenario.finish == "park"
        for a in done:
            if park and reached[index[a]]:
                self._park(a)
            phys.remove_agent(index[a])
        if done:
            self.agents = [a for a in self.agents if a not in done]
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _stage_actions(
        self, actions: Mapping[str, Any], rows: list[int]
    ) -> tuple[np.ndarray, dict[int, bool]]:
        if not self._has_reset:
            raise RuntimeError("step() called before reset(); call env.reset(seed=...) first")
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a mapping agent -> [a, omega], got {actions!r}")
        agents = self.agents
        lo_a, lo_w, hi_a, hi_w = self._act_bounds
        # Fast path: exactly the live agents, each action a finite numeric ndarray of shape (2,)
        # (what policies return), in plain Python; at the first action that is anything else
        # the whole mapping goes through numpy and the per-agent checks, which name the
        # culprit (the same error, in the same agent order, as checking everything first).
        if len(actions) == len(agents):
            full = [[0.0, 0.0] for _ in self.possible_agents]
            clipped = {}
            for agent, i in zip(agents, rows, strict=True):
                u = actions.get(agent)
                if type(u) is not np.ndarray or u.shape != (2,) or u.dtype.kind not in "fiu":
                    break
                a, w = u.tolist()  # Python floats already for float arrays
                if u.dtype.kind != "f":
                    a, w = float(a), float(w)
                if not (math.isfinite(a) and math.isfinite(w)):
                    break
                ca, cw = min(max(a, lo_a), hi_a), min(max(w, lo_w), hi_w)
                full[i] = [ca, cw]
                clipped[i] = ca != a or cw != w
            else:
                return np.array(full), clipped
        u = None
        if (
            len(actions) == len(agents)
            and all(a in actions for a in agents)
            and all(_plain_numbers(actions[a]) for a in agents)
        ):
            try:
                u = np.array([actions[a] for a in agents], dtype=float)
            except (TypeError, ValueError):
                u = None
            if u is not None and u.shape != (len(agents), 2):
                u = None
        if u is None:
            u = self._check_actions(actions)
        bad = ~np.isfinite(u).all(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"action of agent {agents[k]!r} is not finite: {u[k].tolist()}")
        clipped_u = np.minimum(np.maximum(u, self._act_lo), self._act_hi)
        was = (clipped_u != u).any(axis=1).tolist()
        act = np.zeros((len(self.possible_agents), 2))
        act[rows] = clipped_u
        return act, dict(zip(rows, was, strict=True))

    def _check_actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The actions of the live agents as ``(n, 2)``, or the error that names what is wrong."""
        live = set(self.agents)
        for agent in actions:
            if agent not in live:
                if agent in self._index:
                    raise KeyError(
                        f"action for agent {agent!r}, which has already finished "
                        f"(live agents: {self.agents})"
                    )
                raise KeyError(
                    f"action for unknown agent {agent!r} (agents: {self.possible_agents})"
                )
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise KeyError(f"no action for live agent(s) {missing}; every live agent needs one")
        out = np.zeros((len(self.agents), 2))
        for k, agent in enumerate(self.agents):
            raw = actions[agent]
            if not _plain_numbers(raw):
                raise ValueError(
                    f"action of agent {agent!r} must be real numbers [a, omega] "
                    f"(not strings, bools or complex), got {raw!r}"
                )
            try:
                u = np.asarray(raw, dtype=float)
            except (TypeError, ValueError) as err:
                raise ValueError(f"action of agent {agent!r} is not numeric: {raw!r}") from err
            if u.shape != (2,):
                raise ValueError(
                    f"action of agent {agent!r} must have shape (2,) = [a, omega], "
                    f"got shape {u.shape}"
                )
            out[k] = u
        return out

    def _v_caps(self, rows: Iterable[int]) -> list[float]:
        """The speed caps of agents ``rows`` in their current modes (``v_max`` or the area's
        speed limit)."""
        caps, modes = self._caps, self._modes
        return [caps[i][modes[i]] for i in rows]

    def _stage_events(
        self, live: list[int], prev_pos: list[list[float]]
    ) -> dict[int, list[dict[str, Any]]]:
        """Mode increments of the live agents; ``prev_pos[i]`` starts with agent i's x, y
        at the start of the step."""
        events: dict[int, list[dict[str, Any]]] = {}
        pos = self.physics.states.tolist()
        modes = self._modes
        for i in live:
            legs = self._legs_of[i]
            p, q = prev_pos[i], pos[i]
            ev = []
            m = modes[i]
            while m < len(legs):  # routes.advance, inline: the env's rule for the next area
                leg = legs[m]
                if not crosses(p, q, leg):
                    break
                m += 1
                ev.append({"type": "entered_area", "area": leg.area, "interface": leg.interface})
            modes[i] = m
            events[i] = ev
        return events

    def _at_goal(self, i: int) -> bool:
        """In the last area (the caller checks the mode): is agent ``i`` at its goal pose?"""
        goal = self._goals[self.possible_agents[i]]
        if goal is None:
            return True
        x, y, theta, _ = self.physics.states[i].tolist()
        if math.dist((x, y), goal.position) > goal.tolerance_m:
            return False
        if goal.heading_rad is None:
            return True
        err = math.remainder(theta - goal.heading_rad, math.tau)
        return abs(err) <= goal.heading_tolerance_rad

    def _park(self, agent: str) -> None:
        """Leave ``agent`` where it stopped as an obstacle of every area its footprint meets."""
        x, y = self.physics.states[self._index[agent], :2].tolist()
        r = self.robot.footprint_radius_m
        # A regular 16-gon whose edges lie outside the footprint circle (circumscribed).
        rc = r / math.cos(math.pi / 16)
        ring = [
            (x + rc * math.cos(k * math.pi / 8), y + rc * math.sin(k * math.pi / 8))
            for k in range(16)
        ]
        world = self.semantic_map.world
        areas = [
            n
            for n, a in world.areas.items()
            if point_in_polygon((x, y), a.polygon)
            or point_segment_distance(np.array([[x, y]]), _polygon_segments(a.polygon)).min() < rc
        ]
        name = f"parked_{agent}"
        self.semantic_map.add_boundary(name, BoundaryKind.OBSTACLE, ring, areas=areas, closed=True)
        self._parked.append(name)

    def _distance_to_go(self, i: int, x: float, y: float) -> float:
        m = self._modes[i]
        legs = self._legs_of[i]
        if m >= len(legs):
            goal = self._goals[self.possible_agents[i]]
            return 0.0 if goal is None else math.dist((x, y), goal.position)
        leg = legs[m]
        # Plain-Python point-segment distance: a handful of agents, numpy's overhead dominates.
        (ax, ay), (bx, by) = leg.p0, leg.p1
        ex, ey = bx - ax, by - ay
        u = min(1.0, max(0.0, ((x - ax) * ex + (y - ay) * ey) / (ex * ex + ey * ey or 1.0)))
        d = math.hypot(x - ax - u * ex, y - ay - u * ey)
        return float(d) + leg.togo_after

    def _stage_rewards(
        self,
        live: list[int],
        act: np.ndarray,
        collisions: dict[int, list[dict[str, Any]]],
        reached: dict[int, bool],
    ) -> tuple[dict[str, float], dict[int, dict[str, float]]]:
        """Each live agent's reward terms and reward (:class:`semnav_env.rewards.Rewards`); the
        env supplies what they are made of: progress, goal, contacts, the applied action."""
        model = self._rewards
        states = self.physics.states.tolist()
        acts = act.tolist()
        togo_now = self._togo
        names = self.possible_agents
        rewards, terms = {}, {}
        for i in live:
            togo = self._distance_to_go(i, states[i][0], states[i][1])
            a, omega = acts[i]
            t = terms[i] = model.terms(
                progress_m=togo_now[i] - togo,
                reached=reached[i],
                collided=bool(collisions[i]),
                a=a,
                omega=omega,
            )
            togo_now[i] = togo
            rewards[names[i]] = model.reward(t)
        return rewards, terms

    def _observe(self, rows: list[int]) -> dict[str, np.ndarray]:
        geom, modes, togo = self._geom, self._modes, self._togo
        rows_geom = [geom[i][modes[i]] for i in rows]
        out = _observation_rows(
            self._layout,
            self.physics,
            rows,
            self._v_caps(rows),
            [(g[0], g[1], togo[i]) for g, i in zip(rows_geom, rows, strict=True)],
            [g[3:12] for g in rows_geom],
            self._obs_low,
            self._obs_high,
        )
        names = self.possible_agents
        return {names[i]: out[k] for k, i in enumerate(rows)}

    # -- rendering ------------------------------------------------------------------------------

    def set_overlay(self, overlay: Any | None) -> None:
        """Show a controller's predictions and coordinating sets (``render.Overlay``) or None."""
        from semnav_env.render import Overlay

        if overlay is not None and not isinstance(overlay, Overlay):
            raise TypeError(
                f"set_overlay needs a semnav_env.render.Overlay or None, got {overlay!r}"
            )
        self._overlay = overlay

    def render(self) -> np.ndarray | None:
        """Draw the scene: an RGB array (``rgb_array``), a window (``human``), or None."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from semnav_env.render import Renderer

            self._renderer = Renderer(
                self.render_mode, self.config.render_size_px, self.metadata["render_fps"]
            )
        return self._renderer.draw(self, self._overlay)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __reduce__(self) -> tuple[type, tuple[Scenario, EnvConfig]]:
        """Pickling (SuperSuit copies envs with cloudpickle) gives a *fresh* env of the same
        scenario and config: pymunk's C objects cannot be pickled, and run-time map edits and
        episode state are not carried over."""
        return (type(self), (self.scenario, self.config))

    def __deepcopy__(self, memo: dict[int, Any]) -> SemnavParallelEnv:
        """A fresh env of the same scenario and config, while that equals this one.

        That is before the first ``reset`` and before any edit of the map (run-time edits,
        moving obstacles). Afterwards the episode lives in pymunk's C objects, which cannot be
        copied, so this raises instead of returning an env that silently differs. To get an
        equal running env, build one with the same options and ``reset`` it with the same
        seed (and the same actions): episodes are reproducible bit for bit.

        Raises:
            TypeError: the env has been reset, or its map edited.
        """
        if self._has_reset or self._moving or self.semantic_map.version != self._map_version0:
            raise TypeError(
                "copy.deepcopy of a semnav env that has been reset or whose map was edited is "
                "not supported (its physics state lives in pymunk C objects); build a new env "
                "with the same options and reset it with the same seed instead"
            )
        new = type(self)(self.scenario, self.config)
        memo[id(self)] = new
        return new

    # -- helpers --------------------------------------------------------------------------------

    def _check_known(self, agent: str) -> None:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r} (agents: {self.possible_agents})")


def _copy_box(box: spaces.Box) -> spaces.Box:
    """An equal Box with its own arrays and RNG."""
    return spaces.Box(low=box.low.copy(), high=box.high.copy(), dtype=box.dtype)


def _plain_numbers(raw: Any) -> bool:
    """Whether an action holds only real numbers: numpy would silently turn ``"0.5"``,
    ``True`` or ``1+2j`` (dropping the imaginary part) into floats."""
    if isinstance(raw, np.ndarray):
        return raw.dtype.kind in "fiu"
    try:
        items = np.asarray(raw, dtype=object).ravel().tolist()
    except (TypeError, ValueError):
        return False
    return all(
        isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool | np.bool_)
        for x in items
    )


def _start_capacity(
    poly: Sequence[Point], edges: np.ndarray, bseg: np.ndarray, margin: float, spacing: float
) -> int:
    """How many start positions a hexagonal lattice of pitch ``spacing`` puts in ``poly`` at
    least ``margin`` from its edges and every boundary: the figure the start-placement error
    gives (the densest packing of equal discs, so rejection sampling seldom does better)."""
    xs, ys = zip(*poly, strict=True)
    row_h = spacing * math.sqrt(3.0) / 2.0
    gy = np.arange(min(ys), max(ys) + row_h, row_h)
    pts = [
        (x, y)
        for k, y in enumerate(gy)
        for x in np.arange(min(xs) + (spacing / 2.0 if k % 2 else 0.0), max(xs) + spacing, spacing)
    ]
    pts = [p for p in pts if point_in_polygon(p, poly)]
    if not pts:
        return 0
    p = np.array(pts, dtype=float)
    ok = point_segment_distance(p, edges).min(axis=1) >= margin
    if bseg.size:
        ok &= point_segment_distance(p, bseg).min(axis=1) >= margin
    return int(ok.sum())


def _segments_of(vertices: Sequence[Point], closed: bool) -> list[tuple[float, ...]]:
    pts = list(vertices)
    if closed and len(pts) > 2:
        pts.append(pts[0])
    return [(*pts[i], *pts[i + 1]) for i in range(len(pts) - 1)]
