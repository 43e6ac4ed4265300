"""Behaviour of the env: events and modes, goal, collisions, edits, seeding, view, rendering."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

import semnav_env
from semnav_env.env import point_in_polygon
from semnav_env.render import Overlay, save_video
from semnav_env.semantics.model import BoundaryKind

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


def pursuit(env) -> dict[str, np.ndarray]:
    """Steer each agent at the midpoint of its active interface, slowing down for turns."""
    acts = {}
    view = env.world_view
    for a in env.agents:
        x, y, th, v = view.state(a)
        iface = view.relevant_elements(a, horizon=0).active_interfaces[0]
        (x0, y0), (x1, y1) = iface.line
        err = math.atan2((y0 + y1) / 2 - y, (x0 + x1) / 2 - x) - th
        err = math.atan2(math.sin(err), math.cos(err))
        v_ref = 0.8 if abs(err) < 0.2 else 0.15
        acts[a] = np.array(
            [np.clip(2.0 * (v_ref - v), -0.5, 0.5), np.clip(2.0 * err, -0.5, 0.5)], dtype=np.float32
        )
    return acts


def test_driving_through_interfaces_increments_mode_and_reaches_goal():
    env = semnav_env.parallel_env("scenario1", max_cycles=400)
    env.reset(seed=0)
    route = env.world_view.route("robot_0")
    modes, events = [0], []
    done_info = None
    for _ in range(400):
        if "robot_0" not in env.agents:
            break
        _, _, term, _, infos = env.step(pursuit(env))
        info = infos["robot_0"]
        modes.append(info["mode"])
        events += info["events"]
        assert info["area"] == route[info["mode"]]
        if term["robot_0"]:
            done_info = info
    assert modes == sorted(modes), "modes only increase"
    assert [e["area"] for e in events] == list(route[1:])
    assert all(e["type"] == "entered_area" for e in events)
    assert done_info is not None and done_info["reached_goal"]
    assert done_info["reward_terms"]["goal"] == 1.0
    assert "robot_0" not in env.agents
    assert "robot_0" not in env.world_view.agents


def test_progress_reward_is_positive_when_approaching():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    total = 0.0
    for _ in range(20):
        _, rew, _, _, infos = env.step(pursuit(env))
        total += infos["robot_0"]["reward_terms"]["progress"]
        w = env.config.reward_weights
        t = infos["robot_0"]["reward_terms"]
        assert rew["robot_0"] == pytest.approx(sum(getattr(w, k) * v for k, v in t.items()))
    assert total > 1.0


def _drive_straight(env, agent, steps, a=0.5):
    out = []
    for _ in range(steps):
        acts = {x: np.zeros(2, np.float32) for x in env.agents}
        if agent in env.agents:
            acts[agent] = np.array([a, 0.0], np.float32)
        out.append(env.step(acts))
    return out


def _place(env, agent, x, y, th, v=0.0):
    """Test helper: put an agent at a pose (through the physics, as a reset would)."""
    states = env.physics.states.copy()
    states[env.possible_agents.index(agent)] = (x, y, th, v)
    env.physics.reset(states)


def test_agent_into_wall_collides_record_mode():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    _place(env, "robot_0", 5.0, 1.0, math.pi / 2)  # H_0_0 spans y in [0, 2]; face the north wall
    hits = [
        c
        for *_, infos in _drive_straight(env, "robot_0", 12)
        for c in infos["robot_0"]["collisions"]
    ]
    assert hits and hits[0]["kind"] == "wall" and hits[0]["with"] == "W_H_0_0_n"
    assert "robot_0" in env.agents  # record only
    assert env.world_view.state("robot_0")[1] + 0.3 <= 2.0 + 0.03


def test_collision_terminates_in_terminate_mode():
    env = semnav_env.parallel_env("scenario1", collision_mode="terminate")
    env.reset(seed=0)
    _place(env, "robot_0", 5.0, 1.0, math.pi / 2)
    for _, _, term, _, infos in _drive_straight(env, "robot_0", 12):
        if infos.get("robot_0", {}).get("collisions"):
            assert term["robot_0"] and infos["robot_0"]["reward_terms"]["collision"] == -1.0
            break
    assert "robot_0" not in env.agents and "robot_1" in env.agents


def test_two_agents_head_on_collide():
    env = semnav_env.parallel_env("scenario2")
    env.reset(seed=0)
    _place(env, "robot_0", 4.0, 1.0, 0.0)
    _place(env, "robot_1", 7.0, 1.0, math.pi)
    seen = []
    for _ in range(12):
        *_, infos = env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
        seen += [(a, c["with"], c["kind"]) for a, i in infos.items() for c in i["collisions"]]
    assert ("robot_0", "robot_1", "agent") in seen and ("robot_1", "robot_0", "agent") in seen


def test_runtime_obstacle_edit_changes_physics_and_view():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    _place(env, "robot_0", 3.0, 1.0, 0.0)
    v0 = env.world_view.graph_version
    *_, infos = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert not infos["robot_0"]["graph_changed"]
    env.add_boundary(
        "box",
        BoundaryKind.OBSTACLE,
        [(4.5, 0.5), (5.0, 0.5), (5.0, 1.5), (4.5, 1.5)],
        areas=["H_0_0"],
        closed=True,
    )
    assert env.world_view.graph_version == v0 + 1
    assert "box" in env.world_view.world.boundaries
    assert any(b.name == "box" for b in env.world_view.relevant_elements("robot_0").boundaries)
    results = _drive_straight(env, "robot_0", 16)
    assert results[0][4]["robot_0"]["graph_changed"]
    assert not results[1][4]["robot_0"]["graph_changed"]
    hits = [c for *_, infos in results for c in infos["robot_0"]["collisions"]]
    assert hits and set(hits[0]) == {"with", "kind", "depth_m"}
    assert (hits[0]["with"], hits[0]["kind"]) == ("box", "obstacle")
    # Touching counts (depth >= 0); the contact solver keeps the footprint out of the box to
    # within a few cm (the robot's centre stops short of its face by the footprint radius).
    depths = [c["depth_m"] for c in hits]
    assert all(isinstance(d, float) and 0.0 <= d < 0.03 for d in depths)
    assert env.world_view.state("robot_0")[0] < 4.5 - 0.3 + 0.03
    # Move it away, then remove it: the agent drives on.
    env.move_boundary("box", [(4.5, 5.0), (5.0, 5.0), (5.0, 5.5), (4.5, 5.5)])
    results = _drive_straight(env, "robot_0", 6)
    assert not [c for *_, i in results for c in i["robot_0"]["collisions"]]
    env.remove_boundary("box")
    assert "box" not in env.world_view.world.boundaries


def test_speed_limit_label_caps_v():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    area = env.world_view.area("robot_0")
    env.set_area_label(area, speed_limit_mps=0.2)
    _place(env, "robot_0", 3.0, 1.0, 0.0, v=0.6)
    obs, *_ = env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    assert env.world_view.state("robot_0")[3] == pytest.approx(0.2)
    own = env.observation_layout.split(obs["robot_0"])["own_state"]
    assert own[5] == pytest.approx(0.2)
    env.set_area_label(area, speed_limit_mps=None)
    env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    assert env.world_view.state("robot_0")[3] == pytest.approx(0.2 + 0.125)


def test_reset_is_reproducible_bit_for_bit():
    def run(seed):
        env = semnav_env.parallel_env("scenario4")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(1)
        trace = [np.concatenate([obs[a] for a in env.agents])]
        for _ in range(30):
            acts = {a: rng.uniform(-0.5, 0.5, 2).astype(np.float32) for a in env.agents}
            obs, rew, *_ = env.step(acts)
            trace.append(
                np.concatenate(
                    [obs[a] for a in sorted(obs)] + [np.array([rew[a] for a in sorted(rew)])]
                )
            )
        return np.concatenate(trace)

    a, b, c = run(7), run(7), run(8)
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()


def test_start_poses_valid():
    env = semnav_env.parallel_env("scenario4")
    world = env.semantic_map.world
    for seed in range(10):
        env.reset(seed=seed)
        states = env.world_view.states()
        for a, (x, y, th, v) in states.items():
            area = world.areas[env.world_view.route(a)[0]]
            assert point_in_polygon((x, y), area.polygon)
            assert v == 0.0
            leg = env.world_view.legs(a)[0]
            bearing = math.atan2((leg.p0[1] + leg.p1[1]) / 2 - y, (leg.p0[0] + leg.p1[0]) / 2 - x)
            assert abs(math.remainder(th - bearing, 2 * math.pi)) <= 0.1 + 1e-9
        pts = np.array([s[:2] for s in states.values()])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 9
        assert d.min() >= 0.6


def test_start_sampling_gives_up_with_clear_error():
    env = semnav_env.parallel_env("scenario1", start_clearance_m=5.0, start_max_tries=50)
    with pytest.raises(RuntimeError, match=r"robot_0.*H_0_0"):
        env.reset(seed=0)


def test_world_view_is_read_only_copies():
    env = semnav_env.parallel_env("scenario3")
    env.reset(seed=0)
    view = env.world_view
    s = view.state("robot_0")
    s[:] = 99.0
    assert view.state("robot_0")[0] != 99.0
    assert view.agents == tuple(env.agents) and view.possible_agents == tuple(env.possible_agents)
    assert view.robot.footprint_radius_m == 0.3 and view.timing.control_period_s == 0.25
    assert view.step_count == 0 and view.mode("robot_2") == 0
    assert isinstance(view.route("robot_1"), tuple)
    with pytest.raises(AttributeError):
        view.foo = 1  # type: ignore[attr-defined]
    re = view.relevant_elements("robot_0")
    assert re.horizon_areas == view.route("robot_0")[:3]


def test_observation_slices():
    env = semnav_env.parallel_env("scenario3")
    obs, _ = env.reset(seed=0)
    lay = env.observation_layout
    for a, o in obs.items():
        assert env.observation_space(a).contains(o)
        parts = lay.split(o)
        x, y, th, _ = env.world_view.state(a)
        assert parts["own_state"][:2] == pytest.approx([x, y], abs=1e-4)
        assert parts["own_state"][2] == pytest.approx(math.cos(th), abs=1e-6)
        # The active interface is ahead of the agent (start heading faces it).
        ax, _, bx, _ = parts["active_interface"]
        assert (ax + bx) / 2 > 0
        assert np.all(parts["ranges"] > 0.0) and np.all(parts["ranges"] <= 4.0)
        assert parts["route_progress"][0] == 0.0


def _observation_rows_reference(st, v_cap, progress, interfaces, ranges, k, max_range, low, high):
    """The observation rows in plain Python and numpy, as the env assembled them before the
    compiled kernel (``observations._assemble``)."""
    n = len(st)
    m = min(k, n - 1)
    c, s = np.cos(st[:, 2]).tolist(), np.sin(st[:, 2]).tolist()
    rows = []
    for i, (x, y, _, v) in enumerate(st.tolist()):
        ci, si = c[i], s[i]
        g = interfaces[i].tolist()
        ax0, ay0, ax1, ay1 = g[0] - x, g[1] - y, g[2] - x, g[3] - y
        nx0, ny0, nx1, ny1 = g[4] - x, g[5] - y, g[6] - x, g[7] - y
        flag = g[8]
        near = []
        for j, (xj, yj, _, _) in enumerate(st.tolist()):
            if j != i:
                near.append((math.sqrt((xj - x) ** 2 + (yj - y) ** 2), j, xj - x, yj - y))
        near.sort()
        nb = []
        for d, j, dx, dy in near[:m]:
            dvx = st[j, 3] * c[j] - v * ci
            dvy = st[j, 3] * s[j] - v * si
            vals = [
                ci * dx + si * dy,
                -si * dx + ci * dy,
                ci * dvx + si * dvy,
                -si * dvx + ci * dvy,
                1.0,
            ]
            nb += vals if d <= max_range else [u * 0.0 for u in vals]
        rows.append(
            [
                x,
                y,
                ci,
                si,
                v,
                v_cap[i],
                *progress[i].tolist(),
                ci * ax0 + si * ay0,
                -si * ax0 + ci * ay0,
                ci * ax1 + si * ay1,
                -si * ax1 + ci * ay1,
                (ci * nx0 + si * ny0) * flag,
                (-si * nx0 + ci * ny0) * flag,
                (ci * nx1 + si * ny1) * flag,
                (-si * nx1 + ci * ny1) * flag,
                flag,
                *ranges[i].tolist(),
                *nb,
                *[0.0] * (5 * (k - m)),
            ]
        )
    out = np.empty((n, len(low)), dtype=np.float32)
    return np.minimum(np.maximum(np.array(rows), low), high, out=out)


@pytest.mark.parametrize(
    ("n", "k", "n_rays"), [(1, 3, 16), (2, 3, 0), (4, 3, 16), (6, 2, 8), (3, 5, 4)]
)
def test_compiled_observation_rows_equal_the_plain_assembly_bit_for_bit(n, k, n_rays):
    from semnav_env.observations import _assemble

    rng = np.random.default_rng(n * 100 + k)
    size = 18 + n_rays + 5 * k
    low, high = np.full(size, -12.0), np.full(size, 12.0)
    low[4:9] = 0.0  # some bounds bind (v, caps and progress are >= 0; coordinates beyond 12 m)
    for _ in range(50):
        st = np.column_stack(
            (rng.uniform(-15, 15, (n, 2)), rng.uniform(-4, 4, n), rng.uniform(-0.2, 1.0, n))
        )
        st[rng.random(n) < 0.2, 3] = 0.0
        args = (
            st,
            rng.uniform(0.3, 1.0, n),
            rng.uniform(-1, 5, (n, 3)),
            np.column_stack((rng.uniform(-15, 15, (n, 8)), rng.integers(0, 2, n))),
            rng.uniform(0, 4, (n, n_rays)),
            k,
            6.0,
            low,
            high,
        )
        got = _assemble(*args)
        ref = _observation_rows_reference(*args)
        assert got.dtype == ref.dtype and got.tobytes() == ref.tobytes()


def test_rgb_render_with_overlay_and_video(tmp_path):
    env = semnav_env.parallel_env("scenario3", render_mode="rgb_array", render_size_px=320)
    env.reset(seed=0)
    plain = env.render()
    pred = {
        a: np.array([env.world_view.state(a)[:2] + np.array([0.2 * k, 0.0]) for k in range(10)])
        for a in env.agents
    }
    env.set_overlay(Overlay(predicted=pred, sets=(frozenset({"robot_0", "robot_1"}),)))
    drawn = env.render()
    assert drawn.shape == plain.shape and drawn.dtype == np.uint8
    assert (drawn != plain).any()
    with pytest.raises(TypeError):
        env.set_overlay({"robot_0": 1})
    with pytest.raises(ValueError):
        Overlay(predicted={"robot_0": np.zeros(3)})
    pytest.importorskip("imageio", reason="the video extra (pip install -e '.[video]')")
    path = save_video([plain, drawn], tmp_path / "ep.gif")
    assert path.stat().st_size > 0
    env.set_overlay(None)
    env.close()
