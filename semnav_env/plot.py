"""Static figures with matplotlib: the map, routes and trajectories (paper, Fig. 4 style).

The live renderer is ``semnav_env.render`` (pygame); this module makes publication pictures.
matplotlib is imported lazily so that importing the env never pulls in a plotting backend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from semnav_env.semantics.model import BoundaryKind, Route, WorldModel

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# One palette for a robot everywhere: this module's PNGs, the pygame frames and MP4s
# (``semnav_env.render`` imports it), the report's plots. matplotlib's tab10 in its order, without
# brown and grey, which the pictures use for obstacles and walls.
AGENT_RGB: tuple[tuple[int, int, int], ...] = (
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
)
AGENT_COLOURS = tuple(f"#{r:02x}{g:02x}{b:02x}" for r, g, b in AGENT_RGB)
_BOUNDARY_STYLE = {
    BoundaryKind.WALL: {"facecolor": "0.35", "edgecolor": "0.2"},
    BoundaryKind.OBSTACLE: {"facecolor": "tab:brown", "edgecolor": "0.2"},
    BoundaryKind.VIRTUAL: {"facecolor": "none", "edgecolor": "tab:red", "linestyle": "--"},
}


def agent_colour(index: int) -> str:
    """The colour of the robot at ``index`` of ``possible_agents`` (hex, the palette repeats).

    Example:
        >>> agent_colour(0), agent_colour(len(AGENT_COLOURS))
        ('#1f77b4', '#1f77b4')
    """
    return AGENT_COLOURS[index % len(AGENT_COLOURS)]


def draw_map(
    world: WorldModel,
    *,
    ax: Axes,
    routes: Sequence[Route] = (),
    trajectories: Mapping[str, np.ndarray] | None = None,
    label_areas: bool = True,
) -> Axes:
    """Draw areas, interfaces, boundaries, routes (area centre lines) and trajectories on ``ax``.

    Args:
        world: the world model to draw.
        ax: matplotlib axes to draw on.
        routes: routes to highlight, one colour per agent in order.
        trajectories: agent name -> (T, 2) array of positions [m], drawn in the agent's colour.
        label_areas: write each area's name at its centroid.
    """
    from matplotlib.patches import Polygon

    for area in world.areas.values():
        face = "0.85" if area.keep_out else "white"
        ax.add_patch(Polygon(area.polygon, closed=True, facecolor=face, edgecolor="0.75", lw=0.5))
        if label_areas:
            cx, cy = np.mean(np.asarray(area.polygon), axis=0)
            ax.text(cx, cy, area.name, fontsize=5, ha="center", va="center", color="0.5")
    for boundary in world.boundaries.values():
        style = _BOUNDARY_STYLE[boundary.kind]
        if boundary.closed:
            ax.add_patch(Polygon(boundary.vertices, closed=True, lw=0.8, **style))
        else:
            xs, ys = zip(*boundary.vertices, strict=True)
            ax.plot(xs, ys, color=style["edgecolor"], ls="--", lw=1.2)
    for interface in world.interfaces.values():
        (x0, y0), (x1, y1) = interface.line
        ax.plot([x0, x1], [y0, y1], color="tab:green", lw=0.6, alpha=0.6)

    for index, route in enumerate(routes):
        colour = agent_colour(index)
        # A small diagonal offset per agent keeps shared stretches of routes apart.
        offset = 0.3 * (index - (len(routes) - 1) / 2.0)
        centres = np.array(
            [np.mean(np.asarray(world.areas[a].polygon), axis=0) + offset for a in route.areas]
        )
        ax.plot(
            centres[:, 0],
            centres[:, 1],
            color=colour,
            lw=6,
            alpha=0.25,
            solid_capstyle="round",
            label=f"{route.agent} route",
        )
        ax.annotate(
            "",
            xy=centres[-1],
            xytext=centres[-2] if len(centres) > 1 else centres[-1],
            arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.5},
        )
    if trajectories:
        names = [r.agent for r in routes]
        for agent, path in trajectories.items():
            index = names.index(agent) if agent in names else len(names)
            path = np.asarray(path)
            ax.plot(path[:, 0], path[:, 1], color=agent_colour(index), lw=1.2)
            ax.plot(*path[0, :2], "o", color=agent_colour(index), ms=3)

    xmin, ymin, xmax, ymax = world.bounds()
    ax.set_xlim(xmin - 0.5, xmax + 0.5)
    ax.set_ylim(ymin - 0.5, ymax + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def save_map_png(
    world: WorldModel,
    path: str | Path,
    *,
    routes: Sequence[Route] = (),
    trajectories: Mapping[str, np.ndarray] | None = None,
    title: str = "",
) -> Path:
    """Draw the map (with routes and trajectories) to a PNG file and return its path.

    Example:
        >>> from semnav_env.semantics import load_map
        >>> from semnav_env.semantics.scenario import maps_dir
        >>> world = load_map(maps_dir() / "example.ttl").world
        >>> save_map_png(world, "/tmp/example.png").name
        'example.png'
    """
    from matplotlib.figure import Figure  # no pyplot: no global figure state, no GUI backend

    fig = Figure(figsize=(7, 6.5), dpi=150)
    ax = fig.add_subplot()
    draw_map(world, ax=ax, routes=routes, trajectories=trajectories)
    if title:
        ax.set_title(title)
    if routes:
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out
