"""Physics against closed-form unicycle motion, contacts, walls and run-time geometry edits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semnav_env.physics import PhysicsWorld, ray_cast, unicycle_rollout, unicycle_step
from semnav_env.physics.unicycle import _ab_scalar, _substep_velocities
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import Boundary, BoundaryKind

ROBOT = RobotParams()


def _wall(
    name: str, x0: float, y0: float, x1: float, y1: float, kind: BoundaryKind = BoundaryKind.WALL
) -> Boundary:
    return Boundary(
        name=name, kind=kind, vertices=((x0, y0), (x1, y0), (x1, y1), (x0, y1)), closed=True
    )


def _fine_euler(state, action, T, v_cap=1.0, n=20000):
    """Midpoint quadrature of the unicycle with v clipped (independent of the closed form)."""
    x, y, th, v0 = state
    a, om = action
    ts = (np.arange(n) + 0.5) * (T / n)
    vs = np.clip(np.clip(v0, 0.0, v_cap) + a * ts, 0.0, v_cap)
    ths = th + om * ts
    return np.array([x + np.sum(vs * np.cos(ths)) * T / n, y + np.sum(vs * np.sin(ths)) * T / n])


@settings(max_examples=40, deadline=None)
@given(
    v0=st.floats(0.0, 1.0),
    a=st.floats(-0.5, 0.5),
    om=st.floats(-0.5, 0.5),
    th=st.floats(-math.pi, math.pi),
)
def test_closed_form_matches_quadrature(v0, a, om, th):
    p, theta, v = unicycle_rollout(
        np.array([[1.0, -2.0, th, v0]]),
        np.array([[a, om]]),
        np.array([2.0]),
        0.0,
        np.array([1.0]),
    )
    ref = _fine_euler((1.0, -2.0, th, v0), (a, om), 2.0)
    assert np.allclose(p[0, 0], ref, atol=1e-6)
    assert theta[0, 0] == pytest.approx(th + 2.0 * om)
    assert v[0, 0] == pytest.approx(min(1.0, max(0.0, v0 + 2.0 * a)))


@pytest.mark.parametrize("substeps", [1, 4, 10])
def test_physics_control_step_equals_closed_form_in_free_space(substeps, world_of):
    timing = Timing(physics_substeps=substeps)
    phys = PhysicsWorld(world_of(), ["a", "b", "c"], ROBOT, timing)
    start = np.array([[0.0, 0.0, 0.3, 0.2], [10.0, 0.0, -2.0, 0.95], [-10.0, 5.0, 1.0, 1.0]])
    acts = np.array([[0.5, 0.3], [0.5, -0.5], [-0.5, 1e-7]])
    phys.reset(start)
    state = start.copy()
    for _ in range(12):  # 3 s: saturations at v_max and v_min happen inside the run
        phys.step(acts, np.ones(3))
        state = np.array(
            [
                unicycle_step(s, u, timing.control_period_s, ROBOT)
                for s, u in zip(state, acts, strict=True)
            ]
        )
        assert np.allclose(phys.states[:, :2], state[:, :2], atol=1e-9)
        wrapped = np.angle(np.exp(1j * (phys.states[:, 2] - state[:, 2])))
        assert np.allclose(wrapped, 0.0, atol=1e-12)
        assert np.allclose(phys.states[:, 3], state[:, 3], atol=1e-12)


def test_euler_prediction_model_is_close_to_a_physics_step(world_of):
    # The MPC predicts with x+ = x + v cos(theta) dt; over one control step it agrees to O(dt^2).
    phys = PhysicsWorld(world_of(), ["a"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.4, 0.8]]))
    phys.step(np.array([[0.2, 0.3]]), np.ones(1))
    dt = 0.25
    euler = np.array([0.8 * math.cos(0.4) * dt, 0.8 * math.sin(0.4) * dt])
    assert np.allclose(phys.states[0, :2], euler, atol=0.02)


def test_speed_cap_limits_v(world_of):
    phys = PhysicsWorld(world_of(), ["a"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.0, 1.0]]))
    phys.step(np.array([[0.5, 0.0]]), np.array([0.3]))
    assert phys.states[0, 3] == pytest.approx(0.3)
    assert phys.states[0, 0] == pytest.approx(0.3 * 0.25)


def test_head_on_agents_collide_and_are_recorded(world_of):
    phys = PhysicsWorld(world_of(), ["a", "b"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.0, 1.0], [2.0, 0.0, math.pi, 1.0]]))
    seen = []
    for _ in range(8):
        seen += phys.step(np.array([[0.5, 0.0], [0.5, 0.0]]), np.ones(2))
    pairs = {(c.agent, c.other, c.kind) for c in seen}
    assert (0, "b", "agent") in pairs and (1, "a", "agent") in pairs
    assert all(c.depth_m >= 0.0 for c in seen)
    assert max(c.depth_m for c in seen) > 0.0
    # They do not pass through each other.
    assert phys.states[0, 0] < phys.states[1, 0]
    assert phys.states[1, 0] - phys.states[0, 0] > 2 * ROBOT.footprint_radius_m - 0.06


def test_collision_between_control_samples_is_counted(world_of):
    # A fast grazing pass: touching only in the middle of a control step, apart at both ends.
    phys = PhysicsWorld(world_of(), ["a", "b"], ROBOT, Timing())
    phys.reset(np.array([[-0.125, 0.0, 0.0, 1.0], [0.125, 0.59, math.pi, 1.0]]))
    contacts = phys.step(np.zeros((2, 2)), np.ones(2))
    assert abs(phys.states[0, 0] - phys.states[1, 0]) > 0.1  # passed each other
    assert any(c.kind == "agent" for c in contacts)


def test_agent_driven_into_wall_collides_and_stays_out(world_of):
    phys = PhysicsWorld(world_of(_wall("W", 3.0, -5.0, 3.2, 5.0)), ["a"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.0, 1.0]]))
    seen = []
    for _ in range(25):
        seen += phys.step(np.array([[0.5, 0.0]]), np.ones(1))
    assert any(c.other == "W" and c.kind == "wall" for c in seen)
    # The footprint never sinks more than one substep's travel into the wall.
    assert phys.states[0, 0] + ROBOT.footprint_radius_m <= 3.0 + 0.03
    assert max(c.depth_m for c in seen) <= 0.03


def test_obstacle_edits_change_the_physics(world_of):
    w0 = world_of()
    phys = PhysicsWorld(w0, ["a"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.0, 1.0]]))
    for _ in range(8):
        assert phys.step(np.array([[0.0, 0.0]]), np.ones(1)) == []
    w1 = world_of(_wall("box", 3.0, -1.0, 4.0, 1.0, BoundaryKind.OBSTACLE))
    phys.set_world(w1)
    hits = [c for _ in range(8) for c in phys.step(np.array([[0.0, 0.0]]), np.ones(1))]
    assert hits and hits[0].kind == "obstacle" and hits[0].other == "box"
    phys.set_world(w0)
    assert phys.static_segments.shape == (0, 4)
    assert phys.ranges(np.array([[0.0, 0.0]]), np.zeros((1, 1)), 4.0)[0, 0] == 4.0


def test_virtual_boundaries_are_not_physical(world_of):
    vb = Boundary(
        name="V", kind=BoundaryKind.VIRTUAL, vertices=((1.0, -1.0), (1.0, 1.0)), closed=False
    )
    phys = PhysicsWorld(world_of(vb), ["a"], ROBOT, Timing())
    phys.reset(np.array([[0.0, 0.0, 0.0, 1.0]]))
    assert all(phys.step(np.zeros((1, 2)), np.ones(1)) == [] for _ in range(12))
    assert phys.states[0, 0] > 2.0


def test_numpy_rays_match_pymunk_segment_queries(world_of):
    world = world_of(
        _wall("A", 2.0, -3.0, 2.2, 3.0),
        _wall("B", -3.0, 1.0, 1.0, 1.2),
        _wall("C", -1.5, -2.5, -1.0, -1.0, BoundaryKind.OBSTACLE),
    )
    phys = PhysicsWorld(world, ["a"], ROBOT, Timing())
    rng = np.random.default_rng(3)
    for _ in range(10):
        o = rng.uniform(-0.8, 0.8, size=2)
        angles = np.sort(rng.uniform(-math.pi, math.pi, size=12))
        fast = ray_cast(o[None], angles[None], phys.static_segments, 4.0)[0]
        ref = phys.ranges_pymunk(o, angles, 4.0)
        assert np.allclose(fast, ref, atol=1e-9)


def test_grid_ranges_equal_full_ray_cast_on_the_warehouse_and_follow_edits():
    # PhysicsWorld.ranges casts against each cell's candidate segments only; the numbers must
    # be those of casting against every segment, inside, at the edges and outside the map.
    import semnav_env

    env = semnav_env.parallel_env("scenario3")
    phys = env.physics
    rng = np.random.default_rng(11)
    for _ in range(200):
        o = rng.uniform(-6.0, 27.0, size=(4, 2))
        angles = rng.uniform(-math.pi, math.pi, size=(4, 16))
        assert np.array_equal(
            phys.ranges(o, angles, 4.0), ray_cast(o, angles, phys.static_segments, 4.0)
        )
    o, angles = np.array([[10.0, 11.5]]), np.linspace(-math.pi, math.pi, 32)[None]
    before = phys.ranges(o, angles, 4.0)
    env.add_boundary(
        "crate",
        BoundaryKind.OBSTACLE,
        ((10.5, 11.0), (11.0, 11.0), (11.0, 12.0), (10.5, 12.0)),
        areas=tuple(env.semantic_map.world.areas)[:1],
    )
    after = phys.ranges(o, angles, 4.0)
    assert np.array_equal(after, ray_cast(o, angles, phys.static_segments, 4.0))
    assert after.min() < before.min()


# The compiled kernel's own source, run by CPython (cmath): the plain-Python reference.
_ab_scalar_reference = _ab_scalar.py_func


def _substep_velocities_reference(v0, th0, a, om, dt, k, v_min, cap):
    """The plain per-substep loop in plain Python (saturation tested every substep), which
    the compiled :func:`_substep_velocities` shortcuts when v cannot saturate or stays
    constant."""
    import cmath

    v = min(max(v0, v_min), cap)
    a_dt, b_dt = _ab_scalar_reference(om, dt)
    z = cmath.exp(1j * th0)
    rot = cmath.exp(1j * om * dt)
    out = []
    for _ in range(k):
        if (a > 0.0 and v >= cap) or (a < 0.0 and v <= v_min):
            a = 0.0
        v1 = v + a * dt
        if v_min <= v1 <= cap:
            d = z * (v * a_dt + a * b_dt)
            v = v1
        else:
            bound = cap if a > 0.0 else v_min
            ts = (bound - v) / a
            a_s, b_s = _ab_scalar_reference(om, ts)
            a_r, _ = _ab_scalar_reference(om, dt - ts)
            d = z * (v * a_s + a * b_s + bound * cmath.exp(1j * om * ts) * a_r)
            v = bound
        out.append([d.real / dt, d.imag / dt])
        z *= rot
    return out, v


@settings(max_examples=300, deadline=None)
@given(
    # + 0.0: the env's speeds are never -0.0 (they start at 0.0, and 0.0 + -0.0 is 0.0), where
    # the shortcut and the plain loop differ only in the sign of a zero.
    v0=(st.sampled_from([0.0, 1.0, 0.875, 0.125, 0.875 + 1e-10, 0.5]) | st.floats(-0.2, 1.2)).map(
        lambda v: v + 0.0
    ),
    th0=st.floats(-4.0, 4.0),
    a=st.sampled_from([0.0, -0.0, 0.5, -0.5, 1e-12, -1e-12]) | st.floats(-0.5, 0.5),
    om=st.sampled_from([0.0, 1e-5]) | st.floats(-0.5, 0.5),
    k=st.sampled_from([1, 3, 10, 20]),
    cap=st.sampled_from([1.0, 0.3]),
)
def test_substep_velocities_equal_the_plain_loop_bit_for_bit(v0, th0, a, om, k, cap):
    dt = 0.25 / k
    out = np.empty((k, 2))
    v = _substep_velocities(v0, th0, a, om, dt, k, 0.0, cap, out)
    # repr shows every bit, including the sign of zeros.
    assert repr((out.tolist(), v)) == repr(
        _substep_velocities_reference(v0, th0, a, om, dt, k, 0.0, cap)
    )
