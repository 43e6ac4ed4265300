"""Moving obstacles: a rigid outline that travels along waypoints at constant speed.

The env (:meth:`semnav_env.env.SemnavParallelEnv.add_moving_obstacle`) owns them. Each control
step it

1. gives the physics the obstacle's path over the step (positions at the substep boundaries): a
   kinematic pymunk body follows it, pushes agents it runs into and its contacts are collisions
   of kind ``"obstacle"``;
2. moves it in the world now (``env.world``, ``WorldView.world``): the graph holds the obstacle
   at its reference pose (the first waypoint) and is **not** edited per step, so the graph
   version, the physics' static geometry and the controllers' set-ups of Algorithm 1's
   elements stay as they are; the world view's snapshot has it where it is now
   (``SemanticMap.posed``, a new ``version`` per pose).

The world view gives the motion too (``WorldView.moving_obstacles``): the semantic MPC
constrains each prediction step against the obstacle's pose at that step's time
(``SemanticMPC._obstacle_motion``).

The motion is a pure function of time, so episodes stay reproducible bit for bit: the obstacle
is at ``path_position(speed * t)`` where ``t`` is the time since reset (or since it was added
during an episode), going back and forth along the waypoints (``"pingpong"``) or round them
(``"loop"``, the last waypoint joined to the first).

Example:
    >>> ob = MovingObstacle("cart", ((-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)),
    ...                     ((0.0, 0.0), (2.0, 0.0)), speed_mps=0.5, areas=("H_0_0",))
    >>> ob.position(1.0), ob.position(5.0)   # 0.5 m along, then 2.5 m = back at 1.5 m
    ((0.5, 0.0), (1.5, 0.0))
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from semnav_env.semantics.model import Point

MOTIONS = ("pingpong", "loop")


@dataclass(frozen=True)
class MovingObstacle:
    """A moving obstacle's shape and motion.

    Attributes:
        name: Boundary name in the graph (an ``sn:Obstacle``).
        outline: Polygon ring in the obstacle's own frame (around its reference point), metres.
            It translates, it does not rotate.
        waypoints: The reference point's path, at least two points, metres.
        speed_mps: Constant speed along the path (0 keeps it at the first waypoint).
        areas: Areas the obstacle is related to in the graph (``hasBoundary``): every area it
            can enter, so that every agent whose semantic horizon covers its path considers it.
        motion: ``"pingpong"`` (back and forth) or ``"loop"``.
        start_time_s: Env time at which it was at the first waypoint.
    """

    name: str
    outline: tuple[Point, ...]
    waypoints: tuple[Point, ...]
    speed_mps: float
    areas: tuple[str, ...]
    motion: Literal["pingpong", "loop"] = "pingpong"
    start_time_s: float = 0.0
    _cum: np.ndarray = field(init=False, repr=False, compare=False)
    _path: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        outline = tuple((float(x), float(y)) for x, y in self.outline)
        pts = tuple((float(x), float(y)) for x, y in self.waypoints)
        if len(outline) < 3:
            raise ValueError(f"moving obstacle {self.name!r}: outline needs >= 3 vertices")
        if len(pts) < 2:
            raise ValueError(f"moving obstacle {self.name!r}: needs >= 2 waypoints")
        if not (math.isfinite(self.speed_mps) and self.speed_mps >= 0.0):
            raise ValueError(
                f"moving obstacle {self.name!r}: speed_mps must be finite and >= 0,"
                f" got {self.speed_mps!r}"
            )
        if self.motion not in MOTIONS:
            raise ValueError(f"moving obstacle {self.name!r}: motion must be one of {MOTIONS}")
        if isinstance(self.areas, str) or not self.areas:
            raise ValueError(f"moving obstacle {self.name!r}: areas must name at least one area")
        if self.motion == "loop":
            pts = (*pts, pts[0])
        seg = [math.dist(a, b) for a, b in itertools.pairwise(pts)]
        if min(seg) <= 0.0:
            raise ValueError(f"moving obstacle {self.name!r}: consecutive waypoints coincide")
        object.__setattr__(self, "outline", outline)
        object.__setattr__(
            self, "waypoints", tuple((float(x), float(y)) for x, y in self.waypoints)
        )
        object.__setattr__(self, "areas", tuple(self.areas))
        object.__setattr__(self, "_cum", np.concatenate(([0.0], np.cumsum(seg))))
        object.__setattr__(self, "_path", np.asarray(pts, dtype=float))

    @property
    def length_m(self) -> float:
        """Length of the waypoint path (of one lap for ``"loop"``)."""
        return float(self._cum[-1])

    def positions(self, times_s: Sequence[float] | np.ndarray) -> np.ndarray:
        """``(k, 2)`` positions of the reference point at env times ``times_s``."""
        t = np.maximum(np.asarray(times_s, dtype=float) - self.start_time_s, 0.0)
        s = self.speed_mps * t
        total = self.length_m
        if self.motion == "loop":
            s = np.mod(s, total)
        else:
            s = np.mod(s, 2.0 * total)
            s = np.where(s > total, 2.0 * total - s, s)
        path, cum = self._path, self._cum
        j = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        u = (s - cum[j]) / (cum[j + 1] - cum[j])
        out: np.ndarray = path[j] + u[:, None] * (path[j + 1] - path[j])
        return out

    def position(self, time_s: float) -> Point:
        """Position of the reference point at env time ``time_s``."""
        x, y = self.positions([time_s])[0].tolist()
        return (x, y)

    def vertices_at(self, time_s: float) -> tuple[Point, ...]:
        """The outline in the world frame at env time ``time_s`` (what the graph stores)."""
        x, y = self.position(time_s)
        return tuple((x + dx, y + dy) for dx, dy in self.outline)


__all__ = ["MOTIONS", "MovingObstacle"]
