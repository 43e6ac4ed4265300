"""Scenarios: a map plus agents with routes, from TOML files.

Format (see ``maps/README.md``)::

    name = "scenario1"
    description = "Two agents whose routes never overlap."
    map = "warehouse.ttl"          # relative to the scenario file
    max_cycles = 400
    finish = "leave"               # or "park": finished robots stay as obstacles
    [[agents]]
    name = "robot_0"
    route = ["X_0_0", "H_0_0", "X_1_0"]
    goal = { position = [10.0, 1.0], heading_rad = 0.0, tolerance_m = 0.2 }   # optional
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any

from semnav_env.semantics.errors import ScenarioError
from semnav_env.semantics.maps import load_map
from semnav_env.semantics.model import FINISH_MODES, GoalPose, Route, Scenario, WorldModel
from semnav_env.semantics.paths import maps_dir

_TOP_KEYS = {
    "name": str,
    "description": str,
    "map": str,
    "max_cycles": int,
    "finish": str,
    "agents": list,
}
_REQUIRED_TOP = ("map", "agents")
_AGENT_KEYS = {"name": str, "route": list, "goal": dict}
_OPTIONAL_AGENT_KEYS = ("goal",)
_GOAL_KEYS = ("position", "heading_rad", "tolerance_m", "heading_tolerance_rad")
# Agent names become dict keys, file names, plot labels and (PettingZoo) agent ids: keep them
# plain identifiers, like the map's node names.
_AGENT_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]{0,63}$")
# Clearance a goal needs from every wall and obstacle: the default robot's footprint radius.
_GOAL_CLEARANCE_M = 0.3


def _natural(name: str) -> list[Any]:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def builtin_scenarios() -> tuple[str, ...]:
    """Names of the built-in scenarios: the ``*.toml`` stems in :func:`maps_dir`, natural order.

    Example:
        >>> "scenario1" in builtin_scenarios()
        True
    """
    return tuple(sorted((p.stem for p in maps_dir().glob("*.toml")), key=_natural))


def _resolve(name_or_path: str | Path) -> Path:
    if isinstance(name_or_path, str) and name_or_path in builtin_scenarios():
        return maps_dir() / f"{name_or_path}.toml"
    path = Path(name_or_path)
    if not path.exists():
        known = ", ".join(builtin_scenarios())
        raise ScenarioError(
            str(path), f"no such scenario file or built-in scenario (built-in: {known})"
        )
    return path


def _type_name(t: type) -> str:
    return {str: "a string", int: "an integer", list: "an array", dict: "a table"}[t]


def _check_type(source: str, value: Any, t: type, *, field: str, agent: str | None = None) -> None:
    ok = isinstance(value, t) and not (t is int and isinstance(value, bool))
    if not ok:
        raise ScenarioError(
            source, f"must be {_type_name(t)}, got {value!r}", agent=agent, field=field
        )


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by built-in name (``"scenario1"``) or path, with routes checked on its map.

    Checks: unknown keys, missing fields, wrong types, duplicate agent names, empty routes, routes
    naming unknown areas, consecutive route areas that share no interface, routes entering a
    keep-out area. The map itself is loaded and validated too (a bad map raises MapError).

    Raises:
        ScenarioError: naming the file, and the agent and field when there is one.
        MapError: the scenario's map is invalid.

    Example:
        >>> s = load_scenario("scenario1")
        >>> s.agents
        ('robot_0', 'robot_1')
    """
    path = _resolve(name_or_path)
    src = str(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(src, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(
            src, f"not a TOML text file: byte at offset {exc.start} is not UTF-8 (a binary file?)"
        ) from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(src, f"not valid TOML: {exc}") from None

    for key in sorted(data):
        if key not in _TOP_KEYS:
            raise ScenarioError(src, f"unknown key (allowed: {', '.join(_TOP_KEYS)})", field=key)
    for key in _REQUIRED_TOP:
        if key not in data:
            raise ScenarioError(src, "missing required field", field=key)
    for key, t in _TOP_KEYS.items():
        if key in data:
            _check_type(src, data[key], t, field=key)
    max_cycles = data.get("max_cycles", 400)
    if max_cycles <= 0:
        raise ScenarioError(src, f"must be > 0, got {max_cycles}", field="max_cycles")
    if not data["agents"]:
        raise ScenarioError(src, "a scenario needs at least one agent", field="agents")

    routes: list[Route] = []
    seen: set[str] = set()
    for k, entry in enumerate(data["agents"]):
        label = f"agents[{k}]"
        if not isinstance(entry, dict):
            raise ScenarioError(src, f"must be a table ([[agents]]), got {entry!r}", field=label)
        agent = entry.get("name")
        who = agent if isinstance(agent, str) else label
        for key in sorted(entry):
            if key not in _AGENT_KEYS:
                raise ScenarioError(
                    src, f"unknown key (allowed: {', '.join(_AGENT_KEYS)})", agent=who, field=key
                )
        for key, t in _AGENT_KEYS.items():
            if key not in entry:
                if key in _OPTIONAL_AGENT_KEYS:
                    continue
                raise ScenarioError(src, "missing required field", agent=who, field=key)
            _check_type(src, entry[key], t, field=key, agent=who)
        assert isinstance(agent, str)  # _check_type checked the "name" field
        if not _AGENT_NAME_RE.fullmatch(agent):
            raise ScenarioError(
                src,
                "agent name must be a letter or '_' then letters, digits, "
                f"'_', '.' or '-' (at most 64), got {agent!r}",
                agent=label,
                field="name",
            )
        if agent in seen:
            raise ScenarioError(src, "duplicate agent name", agent=agent, field="name")
        seen.add(agent)
        route = entry["route"]
        if not route:
            raise ScenarioError(src, "route is empty", agent=agent, field="route")
        for i, area in enumerate(route):
            if not isinstance(area, str):
                raise ScenarioError(
                    src,
                    f"route[{i}] must be an area name, got {area!r}",
                    agent=agent,
                    field="route",
                )
        goal = _goal(src, agent, entry["goal"]) if "goal" in entry else None
        routes.append(Route(agent=agent, areas=tuple(route), goal=goal))
    finish = data.get("finish", "leave")
    if finish not in FINISH_MODES:
        raise ScenarioError(
            src, f"must be one of {', '.join(FINISH_MODES)}, got {finish!r}", field="finish"
        )

    map_path = (path.parent / data["map"]).resolve()
    if not map_path.exists():
        raise ScenarioError(src, f"map file {str(map_path)!r} does not exist", field="map")
    world = load_map(map_path).world  # a bad map raises MapError naming the map and its nodes
    for r in routes:
        for i, area in enumerate(r.areas):
            if area not in world.areas:
                raise ScenarioError(
                    src,
                    f"route[{i}] names unknown area {area!r} (not in {map_path.name})",
                    agent=r.agent,
                    field="route",
                )
            if world.areas[area].keep_out:
                raise ScenarioError(
                    src, f"route[{i}] enters keep-out area {area!r}", agent=r.agent, field="route"
                )
        for i, (a, b) in enumerate(zip(r.areas, r.areas[1:], strict=False)):
            if world.interface_between(a, b) is None:
                raise ScenarioError(
                    src,
                    f"route[{i}] {a!r} and route[{i + 1}] {b!r} share no interface",
                    agent=r.agent,
                    field="route",
                )
        if r.goal is not None:
            _check_goal_on_map(src, r, world)
    return Scenario(
        name=data.get("name", path.stem),
        source=src,
        map_path=str(map_path),
        routes=tuple(routes),
        max_cycles=max_cycles,
        description=data.get("description", ""),
        finish=finish,
    )


def _number(src: str, agent: str, field: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(
            src, f"must be a finite number, got {value!r}", agent=agent, field=field
        )
    return float(value)


def _goal(src: str, agent: str, table: dict[str, Any]) -> GoalPose:
    """A goal table, its types and ranges checked (where it lies is checked on the map)."""
    for key in sorted(table):
        if key not in _GOAL_KEYS:
            raise ScenarioError(
                src,
                f"unknown key (allowed: {', '.join(_GOAL_KEYS)})",
                agent=agent,
                field=f"goal.{key}",
            )
    pos = table.get("position")
    if not isinstance(pos, list) or len(pos) != 2:
        raise ScenarioError(
            src, f"must be [x, y] in metres, got {pos!r}", agent=agent, field="goal.position"
        )
    xy = tuple(_number(src, agent, "goal.position", v) for v in pos)
    kw: dict[str, float] = {}
    for key in _GOAL_KEYS[1:]:
        if key in table:
            kw[key] = _number(src, agent, f"goal.{key}", table[key])
    for key in ("tolerance_m", "heading_tolerance_rad"):
        if key in kw and kw[key] <= 0.0:
            raise ScenarioError(
                src, f"must be > 0, got {kw[key]}", agent=agent, field=f"goal.{key}"
            )
    return GoalPose(position=(xy[0], xy[1]), **kw)


def _check_goal_on_map(src: str, route: Route, world: WorldModel) -> None:
    """A goal lies inside its route's last area, clear of every wall and obstacle by the
    footprint (a robot parked there must fit)."""
    from shapely.geometry import LineString, Point, Polygon

    goal, last = route.goal, route.areas[-1]
    assert goal is not None, "called for routes with a goal"
    where = Point(goal.position)
    if not Polygon(world.areas[last].polygon).covers(where):
        raise ScenarioError(
            src,
            f"goal {list(goal.position)} is not inside the route's last area {last!r}",
            agent=route.agent,
            field="goal.position",
        )
    for b in world.boundaries.values():
        if not b.kind.physical:
            continue
        shape = Polygon(b.vertices) if b.closed and len(b.vertices) >= 3 else LineString(b.vertices)
        gap = shape.distance(where)
        if gap < _GOAL_CLEARANCE_M:
            raise ScenarioError(
                src,
                f"goal {list(goal.position)} is {gap:.3f} m from {b.kind.value} {b.name!r}; "
                f"a robot there needs {_GOAL_CLEARANCE_M} m (its footprint)",
                agent=route.agent,
                field="goal.position",
            )


__all__ = ["builtin_scenarios", "load_scenario", "maps_dir"]
