"""Per-agent observation vectors, laid out as documented named slices.

Every agent gets the same ``Box`` (one object, shared), of ``ObservationLayout.size`` float32
values. In order (``k`` = ``n_neighbours``, ``r`` = ``n_rays``):

=================  =====  ==========================================================================
slice              size   content
=================  =====  ==========================================================================
own_state          6      x [m], y [m] (world frame), cos θ, sin θ, v [m/s], v_cap [m/s] (the
                          speed cap in force: v_max or the current area's speed limit)
route_progress     3      mode / (len(route) - 1), areas left to enter, distance to go [m] (to the
                          active interface, then from interface midpoint to midpoint to the goal)
active_interface   4      endpoints of the active interface (current area -> next route area) in
                          the agent's frame (x forward, y left) [m]
next_interface     5      the interface after it, same frame [m], then 1.0 if it exists (else all 0)
ranges             r      range readings [m] to walls and obstacles, rays evenly spaced from
                          straight ahead counter-clockwise, clipped at ``ray_range_m``
neighbours         5 k    the k nearest other live agents within ``neighbour_range_m``, nearest
                          first: relative position and relative velocity in the agent's frame
                          [m, m/s], then 1.0 (padding rows are all 0)
=================  =====  ==========================================================================

Values are clipped into the space's bounds (they only bind for agents outside the map).

Example:
    >>> from semnav_env.observations import ObservationConfig, ObservationLayout
    >>> lay = ObservationLayout(ObservationConfig(n_rays=8, n_neighbours=2))
    >>> lay.size, lay.slices["ranges"]
    (36, slice(18, 26, None))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np
from gymnasium import spaces

from semnav_env.physics import PhysicsWorld

SLICE_NAMES = (
    "own_state",
    "route_progress",
    "active_interface",
    "next_interface",
    "ranges",
    "neighbours",
)


@dataclass(frozen=True, kw_only=True)
class ObservationConfig:
    """Observation settings.

    Attributes:
        n_rays: Range readings per agent (evenly spaced over 360°, the first straight ahead).
        ray_range_m: Maximum range of a reading, metres.
        n_neighbours: How many nearest other agents are described.
        neighbour_range_m: Agents farther than this are left out, metres.
    """

    n_rays: int = 16
    ray_range_m: float = 4.0
    n_neighbours: int = 3
    neighbour_range_m: float = 6.0

    def __post_init__(self) -> None:
        if not (isinstance(self.n_rays, int) and self.n_rays >= 0):
            raise ValueError(f"ObservationConfig.n_rays must be an int >= 0, got {self.n_rays!r}")
        if not (isinstance(self.n_neighbours, int) and self.n_neighbours >= 0):
            raise ValueError(
                f"ObservationConfig.n_neighbours must be an int >= 0, got {self.n_neighbours!r}"
            )
        for name in ("ray_range_m", "neighbour_range_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ObservationConfig.{name} must be finite and > 0, got {v!r}")


class ObservationLayout:
    """Sizes and slices of the observation vector for one configuration.

    Args:
        config: The observation settings.
    """

    def __init__(self, config: ObservationConfig) -> None:
        self.config = config
        sizes = {
            "own_state": 6,
            "route_progress": 3,
            "active_interface": 4,
            "next_interface": 5,
            "ranges": config.n_rays,
            "neighbours": 5 * config.n_neighbours,
        }
        self.slices: dict[str, slice] = {}
        start = 0
        for name in SLICE_NAMES:
            self.slices[name] = slice(start, start + sizes[name])
            start += sizes[name]
        self.size = start
        assert self.slices["ranges"].start == 18  # _assemble writes rows in this order
        # World-frame ray angles are heading + these offsets (evenly spaced, first ahead).
        self.ray_offsets = np.arange(config.n_rays) * (2.0 * math.pi / config.n_rays)

    def split(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The named parts of one observation (views, not copies)."""
        return {name: obs[s] for name, s in self.slices.items()}

    def space(self, extent_m: float, v_max: float, max_route_len: int) -> spaces.Box:
        """The Box shared by all agents.

        Args:
            extent_m: Bound on any coordinate or distance in metres (map size plus margins).
            v_max: Upper speed bound, m/s.
            max_route_len: Longest route, in areas.
        """
        low = np.full(self.size, -extent_m, dtype=np.float32)
        high = np.full(self.size, extent_m, dtype=np.float32)
        s = self.slices
        o = s["own_state"].start
        low[o + 2 : o + 4], high[o + 2 : o + 4] = -1.0, 1.0
        low[o + 4 : o + 6], high[o + 4 : o + 6] = 0.0, v_max
        r = s["route_progress"].start
        low[r : r + 3] = 0.0
        high[r], high[r + 1] = 1.0, float(max_route_len)
        n = s["next_interface"]
        low[n.stop - 1], high[n.stop - 1] = 0.0, 1.0
        low[s["ranges"]], high[s["ranges"]] = 0.0, self.config.ray_range_m
        nb = s["neighbours"].start
        for j in range(self.config.n_neighbours):
            row = nb + 5 * j
            low[row + 2 : row + 4], high[row + 2 : row + 4] = -2.0 * v_max, 2.0 * v_max
            low[row + 4], high[row + 4] = 0.0, 1.0
        return spaces.Box(low=low, high=high, dtype=np.float32)


def build_observations(
    layout: ObservationLayout,
    physics: PhysicsWorld,
    rows: np.ndarray,
    v_cap: np.ndarray,
    progress: np.ndarray,
    active_if: np.ndarray,
    next_if: np.ndarray,
    box: spaces.Box,
) -> np.ndarray:
    """Observations of the agents ``rows`` (indices into the physics' agents).

    The ray casting and the assembly of the rows are compiled kernels (numba): a few dozen
    scalars per agent for a handful of agents, where numpy's per-call overhead and plain
    Python's per-value cost dominated the arithmetic.

    Args:
        layout: The layout.
        physics: The physics world (states, ray casting).
        rows: ``(n,)`` indices of the agents to observe (live agents).
        v_cap: ``(n,)`` speed caps.
        progress: ``(n, 3)`` the route_progress slice.
        active_if: ``(n, 4)`` active interface endpoints, world frame.
        next_if: ``(n, 5)`` next interface endpoints, world frame, and the exists flag.
        box: The observation space (for clipping).

    Returns:
        ``(n, layout.size)`` float32.

    Example:
        >>> import numpy as np, semnav_env
        >>> env = semnav_env.parallel_env("scenario1")
        >>> _ = env.reset(seed=0)
        >>> rows = np.arange(2)
        >>> obs = build_observations(env.observation_layout, env.physics, rows, np.ones(2),
        ...     np.zeros((2, 3)), np.zeros((2, 4)), np.zeros((2, 5)),
        ...     env.observation_space("robot_0"))
        >>> obs.shape, obs.dtype.name
        ((2, 49), 'float32')
    """
    if rows.size == 0:
        return np.zeros((0, layout.size), dtype=np.float32)
    interfaces = np.hstack((active_if, next_if)).tolist()
    return _observation_rows(
        layout,
        physics,
        rows.tolist(),
        v_cap.tolist(),
        progress.tolist(),
        interfaces,
        box.low.astype(float),
        box.high.astype(float),
    )


def _observation_rows(
    layout: ObservationLayout,
    physics: PhysicsWorld,
    rows: list[int],
    v_cap: list[float],
    progress: list[Sequence[float]],
    interfaces: list[Sequence[float]],
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """:func:`build_observations` on Python lists (the env's step calls it directly).

    ``interfaces`` are the active interface's 4 values then the next one's 5; ``low`` and
    ``high`` are the box's bounds as float64 (float32 -> float64 is exact, so clipping against
    them equals clipping against the box).
    """
    cfg = layout.config
    n = len(rows)
    if n == 0:
        return np.zeros((0, layout.size), dtype=np.float32)
    # All agents live (most steps): the states array itself, no gather.
    st = physics.states if n == physics.states.shape[0] else physics.states[rows]
    if cfg.n_rays:
        ranges = physics.ranges(st[:, 0:2], st[:, 2:3] + layout.ray_offsets, cfg.ray_range_m)
    else:
        ranges = np.zeros((n, 0))
    return _assemble(
        st,
        np.array(v_cap, dtype=float),
        np.array(progress, dtype=float),
        np.array(interfaces, dtype=float),
        ranges,
        cfg.n_neighbours,
        float(cfg.neighbour_range_m),
        low,
        high,
    )


# Compiled (numba, cached on disk; see semnav_env.physics): a few dozen scalars per agent, where
# plain Python's per-value cost dominated the step. No fastmath, so the values are the same IEEE
# operations as plain Python's, bit for bit (a test checks it against a plain-Python reference).
@numba.njit(cache=True)
def _assemble(
    st: np.ndarray,
    v_cap: np.ndarray,
    progress: np.ndarray,
    interfaces: np.ndarray,
    ranges: np.ndarray,
    k: int,
    max_range: float,
    low: np.ndarray,
    high: np.ndarray,
) -> np.ndarray:
    """The observation rows ``(n, size)`` float32 of agents with states ``st`` (``x, y, theta,
    v`` rows), clipped into ``[low, high]``.

    Neighbours: the ``min(k, n - 1)`` nearest others (ties by index), relative position and
    velocity in the agent's frame and 1.0, multiplied by 0.0 beyond ``max_range`` (signed zeros
    kept); the remaining rows of the slice are all 0.
    """
    n, size = st.shape[0], low.shape[0]
    n_rays = ranges.shape[1]
    m = min(k, n - 1)
    c, s, vx, vy = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        c[i], s[i] = math.cos(st[i, 2]), math.sin(st[i, 2])
        vx[i], vy[i] = st[i, 3] * c[i], st[i, 3] * s[i]
    out = np.empty((n, size), dtype=np.float32)
    row = np.zeros(size)  # entries past the neighbours written are the all-0 padding rows
    order = np.empty(max(n - 1, 0), dtype=np.int64)
    dist = np.empty(n)
    # Element by element (no tuples or slice assignments): numba compiles those much slower.
    for i in range(n):
        x, y, ci, si = st[i, 0], st[i, 1], c[i], s[i]
        g = interfaces[i]
        row[0], row[1], row[2], row[3], row[4], row[5] = x, y, ci, si, st[i, 3], v_cap[i]
        row[6], row[7], row[8] = progress[i, 0], progress[i, 1], progress[i, 2]
        # Interface endpoints into the agent's frame: x ahead, y left.
        ax0, ay0, ax1, ay1 = g[0] - x, g[1] - y, g[2] - x, g[3] - y
        row[9] = ci * ax0 + si * ay0
        row[10] = -si * ax0 + ci * ay0
        row[11] = ci * ax1 + si * ay1
        row[12] = -si * ax1 + ci * ay1
        nx0, ny0, nx1, ny1, flag = g[4] - x, g[5] - y, g[6] - x, g[7] - y, g[8]
        row[13] = (ci * nx0 + si * ny0) * flag
        row[14] = (-si * nx0 + ci * ny0) * flag
        row[15] = (ci * nx1 + si * ny1) * flag
        row[16] = (-si * nx1 + ci * ny1) * flag
        row[17] = flag
        for e in range(n_rays):
            row[18 + e] = ranges[i, e]
        # The others by distance, ties by index (insertion sort: a handful of agents).
        q = 0
        for j in range(n):
            if j == i:
                continue
            dx, dy = st[j, 0] - x, st[j, 1] - y
            dist[j] = math.sqrt(dx * dx + dy * dy)
            p = q
            while p > 0 and dist[order[p - 1]] > dist[j]:
                order[p] = order[p - 1]
                p -= 1
            order[p] = j
            q += 1
        b = 18 + n_rays
        for r in range(m):
            j = order[r]
            dx, dy = st[j, 0] - x, st[j, 1] - y
            dvx, dvy = vx[j] - vx[i], vy[j] - vy[i]
            row[b] = ci * dx + si * dy
            row[b + 1] = -si * dx + ci * dy
            row[b + 2] = ci * dvx + si * dvy
            row[b + 3] = -si * dvx + ci * dvy
            row[b + 4] = 1.0
            if not dist[j] <= max_range:  # beyond the range (or NaN): each value * 0.0
                for e in range(b, b + 5):
                    row[e] *= 0.0
            b += 5
        # Clip as np.minimum(np.maximum(row, low), high) (NaN kept), then round to float32.
        for e in range(size):
            val = row[e]
            if not (val >= low[e] or val != val):
                val = low[e]
            if not (val <= high[e] or val != val):
                val = high[e]
            out[i, e] = val
    return out
