"""Moving obstacles: kinematic bodies on their paths, poses as world-view state, avoided."""

from __future__ import annotations

import numpy as np
import pytest

import semnav_env
from semnav_env.moving import MovingObstacle
from semnav_env.semantics import maps_dir

BOX = [(-0.25, -0.25), (0.25, -0.25), (0.25, 0.25), (-0.25, 0.25)]


def _one_agent_scenario(tmp_path, route=("H_0_0", "X_1_0", "V_1_0", "X_1_1"), max_cycles=120):
    path = tmp_path / "one.toml"
    path.write_text(
        f'name = "one"\nmap = "{(maps_dir() / "warehouse.ttl").as_posix()}"\n'
        f"max_cycles = {max_cycles}\n"
        f'[[agents]]\nname = "robot_0"\nroute = {list(route)!r}\n'.replace("'", '"'),
        encoding="utf-8",
    )
    return path


def test_motion_is_a_pure_function_of_time():
    ob = MovingObstacle("c", BOX, [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0)], 1.0, ("A",))
    assert ob.position(0.0) == (0.0, 0.0)
    assert ob.position(2.5) == pytest.approx((2.0, 0.5))
    assert ob.position(3.0) == pytest.approx((2.0, 1.0))
    assert ob.position(4.0) == pytest.approx((2.0, 0.0))  # ping-pong: on its way back
    loop = MovingObstacle(
        "c", BOX, [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)], 1.0, ("A",), motion="loop"
    )
    assert loop.position(loop.length_m) == pytest.approx((0.0, 0.0))
    with pytest.raises(ValueError, match="waypoints"):
        MovingObstacle("c", BOX, [(0.0, 0.0)], 1.0, ("A",))


def test_the_body_follows_its_path_and_the_view_carries_its_pose():
    env = semnav_env.parallel_env("scenario1", max_cycles=20)
    env.add_moving_obstacle("cart", BOX, [(4.0, 1.0), (8.0, 1.0)], 0.5, areas=["H_0_0"])
    env.reset(seed=0)
    view = env.world_view
    v0 = view.graph_version
    home = env.semantic_map.world.boundaries["cart"]
    assert view.world.boundaries["cart"].vertices[0] == pytest.approx((3.75, 0.75))
    assert "cart" in view.world.areas["H_0_0"].boundaries
    versions = {view.world.version}
    for k in range(1, 5):
        _, _, _, _, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        expected = (4.0 + 0.5 * 0.25 * k, 1.0)
        assert env.physics.kinematic_position("cart") == pytest.approx(expected, abs=1e-9)
        verts = np.asarray(view.world.boundaries["cart"].vertices)
        assert verts.mean(axis=0) == pytest.approx(expected, abs=1e-9)
        # The pose is state: the graph keeps the obstacle at its first waypoint, unedited.
        assert view.graph_version == v0
        assert env.semantic_map.world.boundaries["cart"] == home
        assert not any(i["graph_changed"] for i in infos.values())
        versions.add(view.world.version)  # a new snapshot (version) per pose
    assert len(versions) == 5
    # The static geometry is untouched: the cart is a kinematic body, not a static shape.
    assert "cart" not in env.physics._static
    # A reset puts it back at the first waypoint.
    env.reset(seed=0)
    assert env.physics.kinematic_position("cart") == pytest.approx((4.0, 1.0))


def test_ray_readings_see_the_moving_obstacle():
    env = semnav_env.parallel_env("scenario1")
    obs0, _ = env.reset(seed=0)
    x, y = env.world_view.state("robot_0")[:2]
    env.add_moving_obstacle("cart", BOX, [(x + 1.0, y), (x + 1.5, y)], 0.0, areas=["H_0_0"])
    obs1, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    layout = env.observation_layout
    before = layout.split(obs0["robot_0"])["ranges"]
    after = layout.split(obs1["robot_0"])["ranges"]
    # The robot stands still: readings only shrink, and the ray towards the cart sees it.
    assert (after <= before + 1e-6).all()
    assert (after < before - 1.0).any()


def test_an_obstacle_driving_into_a_robot_is_a_collision():
    env = semnav_env.parallel_env("scenario1", max_cycles=40)
    env.reset(seed=0)
    x, y = env.world_view.state("robot_0")[:2]
    env.add_moving_obstacle("ram", BOX, [(x + 1.5, y), (x - 1.5, y)], 1.0, areas=["H_0_0"])
    kinds = []
    for _ in range(12):
        *_, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
        kinds += [(c["with"], c["kind"]) for c in infos["robot_0"]["collisions"]]
    assert ("ram", "obstacle") in kinds


def test_a_moving_obstacle_is_avoided_in_closed_loop(tmp_path):
    """Head-on: a cart comes down corridor V_1_0 along its west side while the robot goes up."""
    from controllers import SemanticMPC

    env = semnav_env.parallel_env(str(_one_agent_scenario(tmp_path)))
    env.add_moving_obstacle("cart", BOX, [(9.4, 6.5), (9.4, 2.5)], 0.3, areas=["X_1_0", "V_1_0"])
    obs, _ = env.reset(seed=0)
    mpc = SemanticMPC(coordination="never")
    mpc.reset(env.world_view)
    contacts, closest, seen, setups = [], np.inf, [], set()
    while env.agents:
        actions, _ = mpc.predict(obs, env.world_view)
        setup = mpc.setup("robot_0")
        if "cart" in setup.piece_sources:
            # The set-up holds the graph's cart (its reference pose); the constrained piece is
            # where the cart is now.
            piece = mpc._pieces_of("robot_0")[setup.piece_sources.index("cart")]
            seen.append(tuple(np.round(piece.mean(axis=0), 6)))
            setups.add(id(setup))
        obs, _, _, _, infos = env.step(actions)
        contacts += infos.get("robot_0", {}).get("collisions", [])
        if env.agents:
            p = env.world_view.state("robot_0")[:2]
            c = np.mean(env.world_view.world.boundaries["cart"].vertices, axis=0)
            closest = min(closest, float(np.hypot(*(p - c))))
    assert infos["robot_0"]["reached_goal"]
    assert contacts == []
    assert closest < 1.5  # they really met in the corridor
    assert len(set(seen)) > 5  # the MPC got the cart at a new pose step after step
    assert len(setups) < len(seen) / 5  # without re-configuring at every step for it


def test_the_mpc_predicts_a_crossing_cart(tmp_path):
    """A cart crossing the robot's lane at 1.2 m/s, faster than the robot: planned against
    where the cart will be at each prediction step, the robot lets it pass. (Planned against
    its current pose only, renewed at 4 Hz, the robot was hit in this run.)"""
    from controllers import SemanticMPC

    scenario = _one_agent_scenario(tmp_path, route=("H_0_0", "X_1_0", "H_1_0"))
    env = semnav_env.parallel_env(str(scenario))
    env.add_moving_obstacle(
        "cart", BOX, [(10.0, 6.5), (10.0, 0.6)], 1.2, areas=["X_1_0", "V_1_0", "H_1_0"]
    )
    obs, _ = env.reset(seed=0)
    mpc = SemanticMPC(coordination="never")
    mpc.reset(env.world_view)
    contacts = []
    while env.agents:
        actions, _ = mpc.predict(obs, env.world_view)
        obs, _, _, _, infos = env.step(actions)
        contacts += infos.get("robot_0", {}).get("collisions", [])
    assert infos["robot_0"]["reached_goal"]
    assert contacts == []


def test_pettingzoo_api_and_seeding_hold_with_a_moving_obstacle():
    from pettingzoo.test import parallel_api_test

    def make():
        env = semnav_env.parallel_env("scenario1", max_cycles=30)
        env.add_moving_obstacle(
            "cart", BOX, [(4.0, 1.0), (8.0, 1.0)], 0.8, areas=["H_0_0"], motion="loop"
        )
        return env

    parallel_api_test(make(), num_cycles=30)
    runs = []
    for _ in range(2):
        env = make()
        obs, _ = env.reset(seed=3)
        trace = [obs["robot_0"].copy()]
        for _ in range(15):
            obs, *_ = env.step({a: np.array([0.5, 0.1], np.float32) for a in env.agents})
            trace.append(obs["robot_0"].copy())
        runs.append(np.stack(trace))
    assert np.array_equal(runs[0], runs[1])
