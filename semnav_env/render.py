"""Rendering with pygame (imported lazily, only here) and a small video helper.

Draws areas (keep-out areas tinted), interfaces (active ones of any agent thick green, inactive
thin grey), boundaries (walls dark, obstacles brown, virtual boundaries red), each agent's route
(a polyline through its remaining interfaces' midpoints), agents with headings, and an
:class:`Overlay` a controller provides: predicted trajectories and coordinating sets (agents of one
set joined by lines of one colour).

Example:
    >>> import os; os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    'dummy'
    >>> import semnav_env
    >>> env = semnav_env.parallel_env("scenario1", render_mode="rgb_array")
    >>> _ = env.reset(seed=0)
    >>> env.render().dtype.name
    'uint8'
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from semnav_env.plot import AGENT_RGB

if TYPE_CHECKING:
    from semnav_env.env import SemnavParallelEnv

AGENT_COLOURS = AGENT_RGB  # the same colour per robot as in the PNGs (semnav_env.plot)
SET_COLOURS = ((0, 0, 0), (120, 0, 160), (0, 120, 120), (160, 90, 0))


@dataclass(frozen=True)
class Overlay:
    """What a controller wants drawn on top of the scene.

    Attributes:
        predicted: Agent -> ``(N, 2)`` predicted positions (e.g. the MPC's trajectory), metres.
        sets: Coordinating sets (a partition of the agents).

    Example:
        >>> import numpy as np
        >>> Overlay(predicted={"robot_0": np.zeros((3, 2))}, sets=(frozenset({"robot_0"}),)).sets
        (frozenset({'robot_0'}),)
    """

    predicted: Mapping[str, np.ndarray] = field(default_factory=dict)
    sets: tuple[frozenset[str], ...] = ()

    def __post_init__(self) -> None:
        pred = {}
        for agent, traj in self.predicted.items():
            arr = np.asarray(traj, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 2:
                raise ValueError(
                    f"Overlay.predicted[{agent!r}] must have shape (N, 2), got {arr.shape}"
                )
            pred[agent] = arr
        object.__setattr__(self, "predicted", MappingProxyType(pred))
        object.__setattr__(self, "sets", tuple(frozenset(s) for s in self.sets))


class Renderer:
    """Draws an env into a pygame surface (``rgb_array``) or window (``human``).

    Args:
        mode: ``"rgb_array"`` or ``"human"``.
        width_px: Frame width; the height follows the map's aspect ratio.
        fps: Frame rate of the ``human`` window.
    """

    def __init__(self, mode: str, width_px: int, fps: int) -> None:
        import pygame

        self._pg = pygame
        self.mode = mode
        self.width = width_px
        self.fps = fps
        # pygame objects, made by _setup on the first draw (pygame is imported lazily).
        self._window: Any = None
        self._clock: Any = None
        self._surface: Any = None
        self._font: Any = None

    def _setup(self, env: SemnavParallelEnv) -> None:
        pg = self._pg
        xmin, ymin, xmax, ymax = env.semantic_map.world.bounds()
        margin = 0.5
        self._origin = (xmin - margin, ymax + margin)
        self._scale = self.width / (xmax - xmin + 2 * margin)
        self.height = round((ymax - ymin + 2 * margin) * self._scale)
        if self.mode == "human":
            pg.display.init()
            self._window = pg.display.set_mode((self.width, self.height))
            pg.display.set_caption("semnav")
            self._clock = pg.time.Clock()
        self._surface = pg.Surface((self.width, self.height))
        pg.font.init()
        self._font = pg.font.Font(None, max(12, self.width // 60))

    def _px(self, p: Sequence[float] | np.ndarray) -> tuple[int, int]:
        return (
            round((p[0] - self._origin[0]) * self._scale),
            round((self._origin[1] - p[1]) * self._scale),
        )

    def draw(self, env: SemnavParallelEnv, overlay: Overlay | None) -> np.ndarray | None:
        """Draw the current state; the frame as ``(H, W, 3)`` uint8 in ``rgb_array`` mode."""
        pg = self._pg
        if self._surface is None:
            self._setup(env)
        surf = self._surface
        world = env.world  # moving obstacles where they are now
        surf.fill((255, 255, 255))
        for area in world.areas.values():
            colour = (
                (250, 215, 215)
                if area.keep_out
                else ((235, 240, 250) if area.speed_limit_mps is None else (250, 245, 215))
            )
            pg.draw.polygon(surf, colour, [self._px(p) for p in area.polygon])
            pg.draw.polygon(surf, (200, 205, 215), [self._px(p) for p in area.polygon], 1)
        view = env.world_view
        active = set()
        for a in env.agents:
            legs = view.legs(a)
            m = view.mode(a)
            if m < len(legs):
                active.add(legs[m].interface)
        for iface in world.interfaces.values():
            on = iface.name in active
            pg.draw.line(
                surf,
                (40, 170, 60) if on else (170, 170, 170),
                self._px(iface.line[0]),
                self._px(iface.line[1]),
                4 if on else 1,
            )
        for b in world.boundaries.values():
            pts = [self._px(p) for p in b.vertices]
            if b.kind.physical:
                colour = (60, 60, 70) if b.kind.value == "Wall" else (150, 90, 40)
                if b.closed and len(pts) > 2:
                    pg.draw.polygon(surf, colour, pts)
                else:
                    pg.draw.lines(surf, colour, False, pts, 3)
            elif len(pts) > 1:
                pg.draw.lines(surf, (220, 30, 30), b.closed, pts, 2)
        r_px = max(2, round(env.robot.footprint_radius_m * self._scale))
        for k, agent in enumerate(env.possible_agents):
            if agent not in env.agents:
                continue
            colour = AGENT_COLOURS[k % len(AGENT_COLOURS)]
            st = view.state(agent)
            legs = view.legs(agent)[view.mode(agent) :]
            route = [self._px(st[:2])] + [
                self._px(((lg.p0[0] + lg.p1[0]) / 2, (lg.p0[1] + lg.p1[1]) / 2)) for lg in legs
            ]
            if len(route) > 1:
                pg.draw.lines(surf, tuple(c // 2 + 127 for c in colour), False, route, 1)
        if overlay is not None:
            for k, agent in enumerate(env.possible_agents):
                traj = overlay.predicted.get(agent)
                if traj is not None and len(traj) > 1 and agent in env.agents:
                    pg.draw.lines(
                        surf,
                        AGENT_COLOURS[k % len(AGENT_COLOURS)],
                        False,
                        [self._px(p) for p in traj],
                        2,
                    )
            for s_i, group in enumerate(overlay.sets):
                members = [a for a in sorted(group) if a in env.agents]
                colour = SET_COLOURS[s_i % len(SET_COLOURS)]
                for one, two in itertools.pairwise(members):
                    pg.draw.line(
                        surf,
                        colour,
                        self._px(view.state(one)[:2]),
                        self._px(view.state(two)[:2]),
                        1,
                    )
        for k, agent in enumerate(env.possible_agents):
            if agent not in env.agents:
                continue
            colour = AGENT_COLOURS[k % len(AGENT_COLOURS)]
            x, y, th, _ = view.state(agent)
            c = self._px((x, y))
            pg.draw.circle(surf, colour, c, r_px)
            tip = self._px((x + 0.45 * np.cos(th), y + 0.45 * np.sin(th)))
            pg.draw.line(surf, (0, 0, 0), c, tip, 2)
            label = self._font.render(agent.split("_")[-1], True, (0, 0, 0))
            surf.blit(label, (c[0] + r_px, c[1] - r_px))
        text = self._font.render(f"step {env.step_count}  graph v{world.version}", True, (0, 0, 0))
        surf.blit(text, (4, 4))
        if self.mode == "human":
            self._window.blit(surf, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self._clock.tick(self.fps)
            return None
        return np.ascontiguousarray(np.transpose(pg.surfarray.array3d(surf), (1, 0, 2)))

    def close(self) -> None:
        if self._window is not None:
            self._pg.display.quit()
            self._window = None


def save_video(frames: Sequence[np.ndarray], path: str | Path, fps: int = 4) -> Path:
    """Write ``rgb_array`` frames to a video (``.mp4`` needs imageio-ffmpeg, ``.gif`` does not).

    Example:
        >>> import numpy as np, tempfile, os
        >>> p = save_video([np.zeros((8, 8, 3), np.uint8)] * 2,
        ...                os.path.join(tempfile.mkdtemp(), "a.gif"))
        >>> p.exists()
        True
    """
    import imageio.v2 as imageio

    path = Path(path)
    if not frames:
        raise ValueError("save_video needs at least one frame")
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, list(frames), duration=1.0 / fps, loop=0)
    else:
        imageio.mimsave(path, list(frames), fps=fps)
    return path
