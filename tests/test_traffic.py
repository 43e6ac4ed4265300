"""The right-of-way rules of :mod:`controllers.mpc.traffic` on a door between two rooms and on
a junction between a corridor and a room: what is a narrow passage, where a robot waits for one
or for a junction, and whose grants bind whom."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc.traffic import JunctionArbiter, free_width
from semnav_env.semantics import load_map_from_string
from semnav_env.semantics.builder import AreaSpec, FloorPlan, build_turtle

R_SOFT = 0.45

# Two 6 x 6 m rooms, a 1.2 m door area between them (x 6.0 .. 6.4).
DOOR = FloorPlan(
    name="door",
    areas=[
        AreaSpec(name="R0", polygon=[(0, 0), (6, 0), (6, 6), (0, 6)]),
        AreaSpec(name="D", polygon=[(6.0, 4.0), (6.4, 4.0), (6.4, 5.2), (6.0, 5.2)]),
        AreaSpec(name="R1", polygon=[(6.4, 0), (12.4, 0), (12.4, 6), (6.4, 6)]),
    ],
)
ROUTES = {"robot_0": ("R0", "D", "R1"), "robot_1": ("R1", "D", "R0")}


class _View:
    """The two things the arbiter reads of a view: routes and modes."""

    def __init__(self, modes: dict[str, int], routes: dict[str, tuple[str, ...]] = ROUTES) -> None:
        self.modes = modes
        self.routes = routes

    def route(self, agent: str) -> tuple[str, ...]:
        return self.routes[agent]

    def mode(self, agent: str) -> int:
        return self.modes[agent]


@pytest.fixture(scope="module")
def world():
    return load_map_from_string(build_turtle(DOOR), "door.ttl").world


def _arbiter(shared: bool = True) -> JunctionArbiter:
    return JunctionArbiter(3, -0.5, 0.3, passing_width_m=4 * R_SOFT, shared=shared)


def _state(x: float, y: float, v: float = 0.0) -> np.ndarray:
    return np.array([x, y, np.pi, v, 0.0])


def test_a_room_behind_a_narrow_door_is_no_narrow_passage(world) -> None:
    assert free_width(world, "D") == pytest.approx(1.2)
    assert free_width(world, "R0") == pytest.approx(6.0)  # not the 1.2 m of its door
    arb = _arbiter()
    assert arb.kind(world, "D") == "passage"
    assert arb.kind(world, "R0") is None and arb.kind(world, "R1") is None


@pytest.mark.parametrize("width_m, passage", [(1.7, True), (2.2, False)])
def test_a_corner_is_as_wide_as_the_corridors_it_joins(width_m: float, passage: bool) -> None:
    """A square corner joining two corridors at right angles: one lane when they are (its
    diagonal, 1.4 times as wide, is no way across)."""
    w = width_m
    plan = FloorPlan(
        name="corner",
        areas=[
            AreaSpec(name="A", polygon=[(-6, 0), (0, 0), (0, w), (-6, w)]),
            AreaSpec(name="K", polygon=[(0, 0), (w, 0), (w, w), (0, w)]),
            AreaSpec(name="B", polygon=[(0, w), (w, w), (w, w + 6), (0, w + 6)]),
        ],
    )
    corner = load_map_from_string(build_turtle(plan), "corner.ttl").world
    assert free_width(corner, "K") == pytest.approx(w)
    assert (_arbiter().kind(corner, "K") == "passage") is passage


def _lines(world, x1: float, *, sets, shared: bool = True, v: float = 0.0):
    """robot_0 inside the door going east; robot_1 in R1 at ``x1`` coming west."""
    states = {"robot_0": _state(6.2, 4.6), "robot_1": _state(x1, 4.6, v)}
    view = _View({"robot_0": 1, "robot_1": 0})
    r = dict.fromkeys(states, R_SOFT)
    return _arbiter(shared).stop_lines(world, view, states, sets, r)


def test_a_robot_waits_for_a_door_one_robot_diameter_behind_its_mouth(world) -> None:
    lines = _lines(world, 9.0, sets=(frozenset(ROUTES),))
    assert list(lines) == ["robot_1"]
    # The door's east interface is x = 6.4; the robot waits behind x = 6.4 + 2 r_soft, so that
    # the robot leaving the door has the room in front of the mouth to turn away.
    assert lines["robot_1"][:, 0] == pytest.approx([6.4 + 2 * R_SOFT] * 2)


def test_the_set_back_never_puts_the_line_behind_where_the_robot_can_stop(world) -> None:
    near = _lines(world, 7.0, sets=(frozenset(ROUTES),))["robot_1"]
    # 0.6 m from the interface and standing: its line is where it can still stop (0.6 - r_soft).
    assert near[:, 0] == pytest.approx([7.0 - R_SOFT] * 2)
    moving = _lines(world, 8.0, sets=(frozenset(ROUTES),), v=1.0)["robot_1"]
    braking = 1.0**2 / (2 * 0.5)
    assert near[0, 0] <= moving[0, 0] <= 8.0 - braking - R_SOFT + 1e-9


def test_grants_bind_robots_of_other_sets_unless_the_strategy_is_blind(world) -> None:
    apart = (frozenset({"robot_0"}), frozenset({"robot_1"}))
    assert "robot_1" in _lines(world, 9.0, sets=apart, shared=True)
    assert _lines(world, 9.0, sets=apart, shared=False) == {}


# A 2 x 2 m junction J: a dead-end corridor W to its west, a bay N above it, a 6 x 6 m room R
# to its east (its 2 m opening narrower than the room: no lanes there).
JUNCTION = FloorPlan(
    name="junction",
    areas=[
        AreaSpec(name="W", polygon=[(0, 0), (6, 0), (6, 2), (0, 2)]),
        AreaSpec(name="J", polygon=[(6, 0), (8, 0), (8, 2), (6, 2)]),
        AreaSpec(name="N", polygon=[(6, 2), (8, 2), (8, 5), (6, 5)]),
        AreaSpec(name="R", polygon=[(8, -4), (14, -4), (14, 2), (8, 2)]),
    ],
)


def test_a_robot_waits_for_a_junction_one_diameter_back_only_where_nothing_keeps_it_aside() -> None:
    """From the room (no lanes) the robot waiting for J stands one robot diameter behind J's
    mouth, as at a door: standing right in it, it blocked the robots leaving J (an office
    corridor opening into a hall). From the corridor, whose lanes keep a waiting robot on its
    side, it waits at the entry itself."""
    world = load_map_from_string(build_turtle(JUNCTION), "junction.ttl").world
    arb = _arbiter()
    assert arb.kind(world, "J") == "junction"
    assert arb.has_lanes(world, "W") and arb.has_lanes(world, "N")  # dead ends as wide as J
    assert not arb.has_lanes(world, "R") and not arb.has_lanes(world, "J")
    r = {"robot_0": R_SOFT, "robot_1": R_SOFT}
    everyone = (frozenset(r),)
    # robot_0 holds J, come from the corridor; robot_1 waits in the room.
    view = _View(
        {"robot_0": 1, "robot_1": 0}, {"robot_0": ("W", "J", "R"), "robot_1": ("R", "J", "W")}
    )
    states = {"robot_0": _state(7.0, 1.0), "robot_1": _state(11.0, 1.0)}
    lines = arb.stop_lines(world, view, states, everyone, r)
    assert list(lines) == ["robot_1"]
    assert lines["robot_1"][:, 0] == pytest.approx([8.0 + 2 * R_SOFT] * 2)
    # robot_0 holds J, come from the room; robot_1 waits in the corridor.
    arb = _arbiter()
    view = _View(
        {"robot_0": 1, "robot_1": 0}, {"robot_0": ("R", "J", "W"), "robot_1": ("W", "J", "R")}
    )
    states = {"robot_0": _state(7.0, 1.0), "robot_1": _state(3.0, 1.0)}
    lines = arb.stop_lines(world, view, states, everyone, r)
    assert list(lines) == ["robot_1"]
    assert lines["robot_1"][:, 0] == pytest.approx([6.0, 6.0])


# A corridor H, a spoke S only 1.2 m deep, then a 2 x 2 m junction J (a bay N above it, a
# corridor E beyond it): braking from 1 m/s takes 1 m, more than S is deep.
SPOKE = FloorPlan(
    name="spoke",
    areas=[
        AreaSpec(name="H", polygon=[(0, 0), (4.8, 0), (4.8, 2), (0, 2)]),
        AreaSpec(name="S", polygon=[(4.8, 0), (6, 0), (6, 2), (4.8, 2)]),
        AreaSpec(name="J", polygon=[(6, 0), (8, 0), (8, 2), (6, 2)]),
        AreaSpec(name="N", polygon=[(6, 2), (8, 2), (8, 5), (6, 5)]),
        AreaSpec(name="E", polygon=[(8, 0), (14, 0), (14, 2), (8, 2)]),
    ],
)


@pytest.mark.parametrize(
    "look_ahead_m, x, waits", [(1.55, 4.1, True), (1.55, 3.0, False), (0.0, 4.1, False)]
)
def test_a_stop_line_comes_while_the_robot_can_still_stop_before_it(
    look_ahead_m: float, x: float, waits: bool
) -> None:
    """robot_1 runs east at 1 m/s in H towards J, which robot_0 (come from N) holds. Its stop
    line at J's entry comes as soon as that entry is within the look-ahead (+ r_soft), through
    the spoke between, while robot_1 can still stop r_v before it; counted from the next area
    only (``look_ahead_m`` 0) it would come in S, 1.2 m from the line, too late."""
    world = load_map_from_string(build_turtle(SPOKE), "spoke.ttl").world
    arb = JunctionArbiter(3, -0.5, 0.3, passing_width_m=4 * R_SOFT, look_ahead_m=look_ahead_m)
    assert arb.kind(world, "J") == "junction" and arb.kind(world, "S") is None
    view = _View(
        {"robot_0": 1, "robot_1": 0},
        {"robot_0": ("N", "J", "E"), "robot_1": ("H", "S", "J", "E")},
    )
    states = {"robot_0": _state(7.0, 1.0), "robot_1": _state(x, 1.0, v=1.0)}
    lines = arb.stop_lines(world, view, states, (frozenset(states),), dict.fromkeys(states, R_SOFT))
    assert ("robot_1" in lines) is waits
    if waits:
        assert lines["robot_1"][:, 0] == pytest.approx([6.0, 6.0])  # J's entry; S has lanes
        braking = 1.0**2 / (2 * 0.5)
        assert 6.0 - x >= braking + 0.4  # it can stop its hard radius r_v short of the line
