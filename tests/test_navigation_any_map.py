"""Closed-loop navigation on small maps of the kinds users bring (issue 14), one per failure
class: doors, an obstacle in the keep-right lane, the inner corner of an L-shaped room, a route
into a dead-end bay and back, goal poses and parked robots.

Each map is drawn as polygons and built with :mod:`semnav_env.semantics.builder`; each test
runs the default semantic MPC over several seeds and checks that every robot arrives without
a contact. Before the mechanisms they test (turned hyperplanes, the objective funnel, narrow
passages granted one side at a time, horizon legs, goal costs) these maps stalled or
gridlocked (see the issue).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

import semnav_env
from controllers import MPCConfig, SemanticMPC
from controllers.mpc.semantic_mpc import Plan
from controllers.mpc.traffic import free_width
from semnav_bench.rollout import run_episode
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams
from semnav_env.semantics import ScenarioError, load_map, load_scenario
from semnav_env.semantics.builder import AreaSpec, FloorPlan, ObstacleSpec, build_turtle
from semnav_env.semantics.generate import GridWarehouse

pytestmark = pytest.mark.slow


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


# Two 6 x 6 m rooms behind a 0.4 m wall, joined by a 1.2 m door off their centre line, so
# that many start poses lie beside the wall next to the opening.
DOOR = FloorPlan(
    name="door",
    areas=[
        AreaSpec(name="R0", polygon=_rect(0.0, 0.0, 6.0, 6.0)),
        AreaSpec(name="D", polygon=_rect(6.0, 4.0, 6.4, 5.2)),
        AreaSpec(name="R1", polygon=_rect(6.4, 0.0, 12.4, 6.0)),
    ],
)
# A 2 m corridor with a box against its right-hand wall (travelling +x), 1.1 m left free.
OBSTACLE = FloorPlan(
    name="obstacle",
    areas=[
        AreaSpec(name="C0", polygon=_rect(0.0, 0.0, 6.0, 2.0)),
        AreaSpec(name="C1", polygon=_rect(6.0, 0.0, 12.0, 2.0)),
        AreaSpec(name="C2", polygon=_rect(12.0, 0.0, 18.0, 2.0)),
    ],
    obstacles=[ObstacleSpec(name="box", polygon=_rect(8.5, 0.0, 9.5, 0.9))],
)
# One L-shaped room: in from the west, out at the top of the vertical leg.
L_ROOM = FloorPlan(
    name="lroom",
    areas=[
        AreaSpec(name="S", polygon=_rect(-2.0, 0.0, 0.0, 2.0)),
        AreaSpec(name="L", polygon=[(0, 0), (6, 0), (6, 8), (4, 8), (4, 2), (0, 2)]),
        AreaSpec(name="E", polygon=_rect(4.0, 8.0, 6.0, 10.0)),
    ],
)


def _write(folder: Path, plan: FloorPlan, agents: str, **top: object) -> Path:
    (folder / f"{plan.name}.ttl").write_text(build_turtle(plan), encoding="utf-8")
    head = "".join(f"{k} = {v!r}\n".replace("'", '"') for k, v in top.items())
    toml = folder / f"{plan.name}.toml"
    toml.write_text(f'map = "{plan.name}.ttl"\nmax_cycles = 300\n{head}{agents}', "utf-8")
    return toml


def _agent(name: str, route: list[str], goal: str = "") -> str:
    line = f"goal = {goal}\n" if goal else ""
    areas = ", ".join(f'"{a}"' for a in route)
    return f'[[agents]]\nname = "{name}"\nroute = [{areas}]\n{line}'


def _run(scenario: Path, seed: int, coordination: str = "dynamic"):
    env = semnav_env.parallel_env(str(scenario))
    try:
        record = run_episode(
            env,
            SemanticMPC(coordination=coordination),
            seed=seed,
            scenario=scenario.stem,
            configuration=coordination,
        )
    finally:
        env.close()
    return env, record


def _assert_arrived(record, n_agents: int) -> None:
    assert len(record.completion_step) == n_agents, f"finished: {record.completion_step}"
    assert not record.collisions, record.collisions[:3]


@pytest.mark.parametrize("seed", range(6))
def test_a_robot_alone_passes_a_door_narrower_than_its_room(tmp_path: Path, seed: int) -> None:
    scenario = _write(tmp_path, DOOR, _agent("robot_0", ["R0", "D", "R1"]))
    _, record = _run(scenario, seed)
    _assert_arrived(record, 1)


@pytest.mark.parametrize("seed", range(4))
def test_two_robots_swap_rooms_through_one_door(tmp_path: Path, seed: int) -> None:
    agents = _agent("robot_0", ["R0", "D", "R1"]) + _agent("robot_1", ["R1", "D", "R0"])
    _, record = _run(_write(tmp_path, DOOR, agents), seed)
    _assert_arrived(record, 2)


@pytest.mark.parametrize(
    ("min_depth_m", "horizon"), [(None, ("R0", "D", "R1")), (0.0, ("R0", "D"))]
)
def test_a_semantic_horizon_does_not_end_in_a_door(
    tmp_path: Path, min_depth_m: float | None, horizon: tuple[str, ...]
) -> None:
    """N_h = 1 from a room counted in areas ends in the 0.4 m door: the walls of the room behind
    are not in the problem, and the plan runs on past the door blind to them. The door does not
    count (2 r_soft), so they are; 0 keeps the paper's count."""
    env = semnav_env.parallel_env(str(_write(tmp_path, DOOR, _agent("robot_0", ["R0", "D", "R1"]))))
    observations, _ = env.reset(seed=0)
    view = env.world_view
    changes = {"horizon": {"semantic": 1, "semantic_min_depth_m": min_depth_m}}
    mpc = SemanticMPC(coordination="never", config=MPCConfig().with_changes(changes))
    mpc.reset(view)
    mpc.predict(observations, view)
    su = mpc.setup("robot_0")
    assert su.relevant.horizon_areas == horizon
    behind = set(view.world.areas["R1"].boundaries) - set(view.world.areas["D"].boundaries)
    assert behind and (behind <= set(su.piece_sources)) == ("R1" in horizon)


def test_a_door_and_a_narrowed_corridor_are_narrow_passages(tmp_path: Path) -> None:
    door = load_map(_write(tmp_path, DOOR, "").with_suffix(".ttl")).world
    assert free_width(door, "D") == pytest.approx(1.2)
    obstacle = load_map(_write(tmp_path, OBSTACLE, "").with_suffix(".ttl")).world
    assert free_width(obstacle, "C1") == pytest.approx(1.1)
    assert free_width(obstacle, "C0") == pytest.approx(2.0)


def test_a_dead_end_corridor_has_a_keep_right_lane_and_a_room_behind_a_door_none(
    tmp_path: Path,
) -> None:
    """Robots queued in a corridor's last segment for the area ahead stood across the way of
    the robot coming out of it (obstacles family): a dead end whose one interface spans its
    width is a corridor and gets a lane; a room behind a narrower door does not."""
    world = load_map(_write(tmp_path, OBSTACLE, "").with_suffix(".ttl")).world
    policy = SemanticMPC(
        coordination="never", config=MPCConfig.from_dict({"shapes": {"precompile": False}})
    )
    policy.reset(SimpleNamespace())  # the default robot; the arbiter says what has lanes
    east = np.array([1.0, 0.0])
    r_soft = RobotParams().soft_radius_m
    lane = policy._lane(world, "C0", east, r_soft)  # C0 has one interface, 2 m wide as C0
    assert lane is not None
    assert lane[:2] == pytest.approx((0.0, -1.0))  # right of east is south
    assert -lane[2] == pytest.approx(1.0 - policy.config.traffic.lane_offset_m)
    room = load_map(_write(tmp_path, DOOR, "").with_suffix(".ttl")).world
    assert policy._lane(room, "R0", east, r_soft) is None  # a 1.2 m door into a 6 m room


@pytest.mark.parametrize("seed", range(4))
def test_a_robot_passes_an_obstacle_in_its_keep_right_lane(tmp_path: Path, seed: int) -> None:
    scenario = _write(tmp_path, OBSTACLE, _agent("robot_0", ["C0", "C1", "C2"]))
    _, record = _run(scenario, seed)
    _assert_arrived(record, 1)
    xy = np.asarray(record.trajectories["robot_0"])
    beside = xy[(xy[:, 0] > 8.5) & (xy[:, 0] < 9.5)]
    assert len(beside) and np.all(beside[:, 1] > 0.9 + 0.3)  # it went round the box's left


def _standing_before_the_box(tmp_path: Path):
    """robot_0 standing in front of the box, turned into the wall beside it, robot_1 coming the
    other way: the env after reset, its observations and a reset `dynamic` MPC."""
    agents = _agent("robot_0", ["C1", "C2"]) + _agent("robot_1", ["C2", "C1", "C0"])
    env = semnav_env.parallel_env(str(_write(tmp_path, OBSTACLE, agents)))
    poses = {"robot_0": (8.0, 0.45, -0.8), "robot_1": (16.0, 1.5, math.pi)}
    obs, _ = env.reset(seed=0, options={"start_poses": poses})
    policy = SemanticMPC(coordination="dynamic")
    policy.reset(env.world_view)
    return env, obs, policy


def test_a_robot_standing_turned_into_an_obstacle_goes_round_it(tmp_path: Path) -> None:
    """Standing in front of the box, turned into the wall beside it, with a robot coming the
    other way: every plan towards the objective line came inside r_v of the box and the two
    stood for good (199 failed set-solves in 200 steps). The recovery guess follows the
    shortest free path round the box instead."""
    env, obs, policy = _standing_before_the_box(tmp_path)
    failed, arrived = 0, set()
    for _ in range(150):
        if not env.agents:
            break
        actions, tel = policy.predict(obs, env.world_view)
        ok = (SolveStatus.OK, SolveStatus.INEXACT)
        failed += sum(s not in ok for s in tel["status"].values())
        obs, _, _, _, infos = env.step(actions)
        arrived |= {a for a, i in infos.items() if i.get("reached_goal")}
    env.close()
    assert arrived == {"robot_0", "robot_1"}
    assert failed <= 2


def test_a_recovery_guess_goes_round_standing_robots_or_else_round_the_obstacle(
    tmp_path: Path,
) -> None:
    """Standing in front of the box, a robot's recovery guess goes round the robots of its set
    that stand where they bend its way (one standing past the box). One standing beside the
    box leaves only a straight stub up to it: the guess is then the way round the box alone
    (dropping that too, a crowded Y-junction stood for good: junctions seed 3, 7 -> 0 of 7)."""
    env, obs, policy = _standing_before_the_box(tmp_path)
    policy.predict(obs, env.world_view)
    x0 = np.asarray(env.world_view.state("robot_0"), dtype=float)
    env.close()
    alone = policy._turn_guess("robot_0", x0)
    assert alone is not None and not alone[2]
    beside = alone[0][(alone[0][:, 0] > 8.5) & (alone[0][:, 0] < 9.5)]
    assert len(beside) and np.all(beside[:, 1] > 0.9)  # round the box's left
    past = np.array([9.9, 1.25])
    round_it = policy._turn_guess("robot_0", x0, [past])
    assert round_it is not None and round_it[2]
    r_v = policy.robot.mpc_radius_m
    assert np.min(np.linalg.norm(alone[0][:, :2] - past, axis=1)) < r_v
    assert np.min(np.linalg.norm(round_it[0][:, :2] - past, axis=1)) > 1.5 * r_v
    stub = policy._turn_guess("robot_0", x0, [np.array([8.0, 1.45])])
    assert stub is not None and not stub[2] and np.array_equal(stub[0], alone[0])


@pytest.mark.parametrize("seed", range(3))
def test_robots_meet_head_on_at_a_one_lane_obstacle(tmp_path: Path, seed: int) -> None:
    agents = (
        _agent("robot_0", ["C0", "C1", "C2"])
        + _agent("robot_1", ["C0", "C1", "C2"])
        + _agent("robot_2", ["C2", "C1", "C0"])
    )
    _, record = _run(_write(tmp_path, OBSTACLE, agents), seed)
    _assert_arrived(record, 3)


@pytest.mark.parametrize("seed", range(6))
def test_a_robot_goes_round_the_inner_corner_of_an_l_shaped_room(tmp_path: Path, seed: int) -> None:
    _, record = _run(_write(tmp_path, L_ROOM, _agent("robot_0", ["S", "L", "E"])), seed)
    _assert_arrived(record, 1)


def _bay_map(folder: Path) -> Path:
    """A T: corridor H_0_0 - X_1_0 - H_1_0 with a dead-end bay V_1_0 - X_1_1 above X_1_0."""
    grid = GridWarehouse(
        columns_x_m=(1.0, 10.0, 19.0),
        rows_y_m=(1.0, 8.0),
        removed_edges=frozenset(
            {((0, 1), (1, 1)), ((1, 1), (2, 1)), ((0, 0), (0, 1)), ((2, 0), (2, 1))}
        ),
        name="bay",
    )
    (folder / "bay.ttl").write_text(grid.to_turtle(), encoding="utf-8")
    return folder / "bay.ttl"


def test_a_route_into_a_dead_end_bay_and_back_out(tmp_path: Path) -> None:
    _bay_map(tmp_path)
    route = ["H_0_0", "X_1_0", "V_1_0", "X_1_1", "V_1_0", "X_1_0", "H_1_0"]
    scenario = tmp_path / "bay.toml"
    scenario.write_text('map = "bay.ttl"\nmax_cycles = 300\n' + _agent("robot_0", route))
    _, record = _run(scenario, 0)
    _assert_arrived(record, 1)
    xy = np.asarray(record.trajectories["robot_0"])
    assert xy[:, 1].max() > 7.0  # it did go into the bay's end


def test_a_robot_parks_at_its_goal_pose_and_another_avoids_it(tmp_path: Path) -> None:
    _bay_map(tmp_path)
    goal = "{position = [10.55, 4.0], heading_rad = 1.5708, tolerance_m = 0.2}"
    agents = _agent("robot_0", ["H_0_0", "X_1_0", "V_1_0"], goal) + _agent(
        "robot_1", ["H_1_0", "X_1_0", "V_1_0", "X_1_1"]
    )
    scenario = tmp_path / "park.toml"
    scenario.write_text('map = "bay.ttl"\nmax_cycles = 300\nfinish = "park"\n' + agents)
    env, record = _run(scenario, 0)
    _assert_arrived(record, 2)
    parked = env.world_view.world.boundaries["parked_robot_0"]
    centre = np.mean(np.asarray(parked.vertices), axis=0)
    assert math.dist(centre, (10.55, 4.0)) <= 0.2  # it stopped within the goal's tolerance
    # The parked robot narrows V_1_0 to one lane: robot_1 passes it (no contact above).
    assert free_width(env.world_view.world, "V_1_0") < 2.0 - 0.6
    env.reset(seed=0)  # parked robots are cleared with the episode
    assert "parked_robot_0" not in env.world_view.world.boundaries


@pytest.mark.parametrize(
    ("goal", "message"),
    [
        ("{position = [30.0, 4.0]}", "not inside the route's last area"),
        ("{position = [10.9, 4.0]}", "from Wall"),
        ("{position = [10.0]}", "must be [x, y]"),
        ("{position = [10.0, 4.0], tolerance_m = 0}", "must be > 0"),
        ("{position = [10.0, 4.0], spin = 1}", "unknown key"),
    ],
)
def test_bad_goals_are_scenario_errors_naming_the_agent(
    tmp_path: Path, goal: str, message: str
) -> None:
    _bay_map(tmp_path)
    scenario = tmp_path / "goal.toml"
    scenario.write_text('map = "bay.ttl"\n' + _agent("robot_7", ["H_0_0", "X_1_0", "V_1_0"], goal))
    with pytest.raises(ScenarioError, match="robot_7") as err:
        load_scenario(scenario)
    assert message in str(err.value)


def test_finish_must_be_leave_or_park(tmp_path: Path) -> None:
    _bay_map(tmp_path)
    scenario = tmp_path / "finish.toml"
    scenario.write_text('map = "bay.ttl"\nfinish = "stay"\n' + _agent("a", ["H_0_0", "X_1_0"]))
    with pytest.raises(ScenarioError, match="finish"):
        load_scenario(scenario)


@pytest.mark.parametrize("y", [3.55, 5.65])
def test_a_robot_facing_the_wall_beside_a_door_goes_round_its_jamb(
    tmp_path: Path, y: float
) -> None:
    # Where a robot ends up after waiting for a door: r_soft from the wall, just beside the
    # opening (the door spans y 4.0 .. 5.2 of the wall x = 6), facing the wall.
    scenario = _write(tmp_path, DOOR, _agent("robot_0", ["R0", "D", "R1"]))
    env = semnav_env.parallel_env(str(scenario))
    try:
        observations, _ = env.reset(seed=0, options={"start_poses": {"robot_0": (5.55, y, 0.0)}})
        policy = SemanticMPC(coordination="dynamic")
        policy.reset(env.world_view)
        arrived = False
        for _ in range(120):
            actions, _ = policy.predict(observations, env.world_view)
            observations, _, _, _, infos = env.step(actions)
            assert not infos["robot_0"].get("collisions"), infos["robot_0"]["collisions"]
            if infos["robot_0"].get("reached_goal"):
                arrived = True
                break
    finally:
        env.close()
    assert arrived


# An 8 x 4 m hall with a 1 m pillar in the middle, and the hall beyond it.
PILLAR = FloorPlan(
    name="pillar",
    areas=[
        AreaSpec(name="H0", polygon=_rect(0.0, 0.0, 8.0, 4.0)),
        AreaSpec(name="H1", polygon=_rect(8.0, 0.0, 12.0, 4.0)),
    ],
    obstacles=[ObstacleSpec(name="pillar", polygon=_rect(4.0, 1.5, 5.0, 2.5))],
)


@pytest.mark.parametrize("patience", [None, 4])
def test_a_plan_through_an_obstacle_is_solved_again_from_braking(
    tmp_path: Path, patience: int | None
) -> None:
    """The previous plan runs straight through the pillar: the SQP started from it stays inside
    (infeasible, and the fallback replays it); solved again from braking, the plan is clear."""
    scenario = _write(tmp_path, PILLAR, _agent("robot_0", ["H0", "H1"]))
    env = semnav_env.parallel_env(str(scenario))
    try:
        obs, _ = env.reset(seed=0, options={"start_poses": {"robot_0": (3.0, 2.0, 0.0)}})
        config = MPCConfig.from_dict({"recovery": {"restore_patience": patience}})
        policy = SemanticMPC(coordination="dynamic", config=config)
        policy.reset(env.world_view)
        n, dt = config.horizon.steps, config.horizon.step_s
        through = np.zeros((n + 1, 4))
        through[:, 0] = 3.0 + np.arange(n + 1) * dt  # 1 m/s along y = 2, the pillar's centre
        through[:, 1:] = (2.0, 0.0, 1.0)
        policy._plans["robot_0"] = Plan(x=through, u=np.zeros((n, 2)), step=-1, status="ok")
        _, tel = policy.predict(obs, env.world_view)
    finally:
        env.close()
    plan = tel["predicted"]["robot_0"]
    clearance = shapely.box(4.0, 1.5, 5.0, 2.5).distance(shapely.LineString(plan))
    if patience is None:
        assert tel["status"]["robot_0"] is SolveStatus.INFEASIBLE and tel["restored"] == []
        assert clearance < RobotParams().footprint_radius_m
    else:
        assert tel["status"]["robot_0"] in (SolveStatus.OK, SolveStatus.INEXACT)
        assert tel["restored"] == ["robot_0"]
        assert clearance >= RobotParams().mpc_radius_m - 1e-3


def test_a_plan_inside_the_margin_is_solved_again_for_patience_steps_only() -> None:
    config = MPCConfig.from_dict(
        {"shapes": {"precompile": False}, "recovery": {"restore_patience": 4}}
    )
    policy = SemanticMPC(coordination="dynamic", config=config)
    env = semnav_env.parallel_env("scenario1")
    try:
        env.reset(seed=0)
        policy.reset(env.world_view)
    finally:
        env.close()
    patience = policy.config.recovery.restore_patience
    assert patience is not None

    def solution(status: SolveStatus, inside_m: float) -> SimpleNamespace:
        return SimpleNamespace(
            status=status,
            hard_violation_m=inside_m,
            start_violation_m=0.0,
            depth_m=None,
            constraint_violation=0.0,
        )

    margin = RobotParams().mpc_radius_m - RobotParams().footprint_radius_m
    relaxed, deep = (solution(SolveStatus.INFEASIBLE, f * margin) for f in (0.5, 2.0))
    assert not policy._restores(["a"], solution(SolveStatus.OK, 0.0))
    assert policy._restores(["a"], None) and policy._restores(["a"], deep)
    assert policy._restores(["a"], relaxed)
    policy._restore_streak = {"a": patience}
    assert not policy._restores(["a"], relaxed)  # it takes its plan, inside the margin
    assert policy._restores(["a"], deep)  # never the fallback where a clear guess exists
    brake_x, brake_u = policy._brake_guess(np.array([0.0, 0.0, 0.0, 1.0]))
    assert brake_x[-1, 3] == pytest.approx(0.0) and np.all(np.diff(brake_x[:, 3]) <= 1e-12)
    assert np.all(brake_u[:, 0] >= RobotParams().a_min_mps2 - 1e-12)
