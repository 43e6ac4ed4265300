"""The read-only world view that controllers use instead of reaching into the env.

It is live (it reads the env's current state on each call) and never hands out pymunk objects or
mutable internals: states are copies, routes tuples, the world model a frozen snapshot.

Example:
    >>> import semnav_env
    >>> env = semnav_env.parallel_env("scenario1")
    >>> _ = env.reset(seed=0)
    >>> view = env.world_view
    >>> view.mode("robot_0"), view.state("robot_0").shape
    (0, (4,))
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from semnav_env.api import RouteLeg
from semnav_env.observations import ObservationLayout
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import GoalPose, RelevantElements, Scenario, WorldModel

if TYPE_CHECKING:
    from semnav_env.env import SemnavParallelEnv
    from semnav_env.moving import MovingObstacle
    from semnav_env.semantics import SemanticMap


class WorldView:
    """Read-only view of one env (see ``semnav_env/env_contract.md``); implements the
    :class:`semnav_env.api.WorldView` protocol.

    Args:
        env: The env it reads; controllers get the view from ``env.world_view``.
    """

    __slots__ = ("_env",)

    def __init__(self, env: SemnavParallelEnv) -> None:
        self._env = env

    @property
    def robot(self) -> RobotParams:
        return self._env.robot

    @property
    def timing(self) -> Timing:
        return self._env.timing

    @property
    def observation_layout(self) -> ObservationLayout:
        """The named slices of the observation vector (same as ``env.observation_layout``)."""
        return self._env.observation_layout

    @property
    def scenario(self) -> Scenario:
        return self._env.scenario

    @property
    def world(self) -> WorldModel:
        """The world now (``env.world``): the semantic map's snapshot with every moving
        obstacle at its current pose; a new object after each run-time edit or step with
        moving obstacles, its ``version`` unique per state."""
        return self._env.world

    @property
    def semantic_map(self) -> SemanticMap:
        """The live map, for queries; controllers must not edit it."""
        return self._env.semantic_map

    @property
    def graph_version(self) -> int:
        """Version of the graph (run-time edits only; moving obstacles do not edit it)."""
        return self._env.semantic_map.version

    @property
    def time_s(self) -> float:
        """Env time since reset: ``step_count * timing.control_period_s`` [s]."""
        return self._env.step_count * self._env.timing.control_period_s

    @property
    def step_count(self) -> int:
        """Control steps since reset."""
        return self._env.step_count

    @property
    def agents(self) -> tuple[str, ...]:
        """Agents still active (same as ``env.agents``)."""
        return tuple(self._env.agents)

    @property
    def possible_agents(self) -> tuple[str, ...]:
        return tuple(self._env.possible_agents)

    def route(self, agent: str) -> tuple[str, ...]:
        """The agent's route (areas, in order)."""
        return self._env.route(agent)

    def legs(self, agent: str) -> tuple[RouteLeg, ...]:
        """The agent's route as interface legs, ``legs[j]`` leading from ``route[j]`` into
        ``route[j + 1]`` (frozen; ``legs[mode]`` is the active interface while one is left).

        Example:
            >>> import semnav_env
            >>> env = semnav_env.parallel_env("scenario1")
            >>> view = env.world_view
            >>> len(view.legs("robot_0")) == len(view.route("robot_0")) - 1
            True
        """
        return self._env.legs(agent)

    def goal(self, agent: str) -> GoalPose | None:
        """The agent's goal pose in its route's last area (None: the route ends on entering it)."""
        return self._env.goal(agent)

    def mode(self, agent: str) -> int:
        """Index into the route of the agent's current area."""
        return self._env.mode(agent)

    def area(self, agent: str) -> str:
        """The agent's current area (``route[mode]``)."""
        return self.route(agent)[self.mode(agent)]

    def state(self, agent: str) -> np.ndarray:
        """A copy of the agent's state ``(x [m], y [m], theta [rad], v [m/s])``.

        Per agent, unlike ``env.state()``: that is PettingZoo's global state vector.
        """
        return self._env.agent_state(agent)

    def states(self) -> dict[str, np.ndarray]:
        """Copies of the states of the active agents."""
        return {a: self._env.agent_state(a) for a in self._env.agents}

    def global_state(self) -> np.ndarray:
        """PettingZoo's global state (``env.state()``; layout ``semnav_env.env.STATE_FIELDS``)."""
        return self._env.state()

    @property
    def moving_obstacles(self) -> Mapping[str, MovingObstacle]:
        """The env's moving obstacles by name (frozen; ``position(t)`` gives their motion).

        The graph holds each at its reference pose (the first waypoint) and :attr:`world` at
        its current one; a controller that predicts their motion reads it here (env time is
        :attr:`time_s`).
        """
        return self._env.moving_obstacles

    def relevant_elements(self, agent: str, horizon: int = 2) -> RelevantElements:
        """Algorithm 1 for ``agent`` at its current mode over ``horizon`` areas (N_h)."""
        return self._env.semantic_map.relevant_elements(
            agent, self.route(agent), self.mode(agent), horizon
        )
