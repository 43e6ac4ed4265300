"""Semantic MPC: prediction model, geometry, configuration, closed loop, fallback."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from controllers.mpc.formulations import CompiledProblem, ProblemShape, SetInputs
from controllers.mpc.geometry import (
    consistent_hyperplanes,
    element_pieces,
    hard_radius_violation,
    objective_line,
    piece_distances,
    separating_hyperplanes,
)
from controllers.mpc.model import rk4_numpy, rk4_rollout, unicycle_exact
from controllers.mpc.params import Constraints, MPCConfig, Sets, Solver, Traffic
from controllers.mpc.sandbox import (
    SandboxView,
    corner_case,
    corridor_case,
    intersection_case,
    run_closed_loop,
    sandbox_map,
)
from controllers.mpc.semantic_mpc import Plan, SemanticMPC
from controllers.policy import Policy
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams


# --------------------------------------------------------------------------- prediction model
@pytest.mark.parametrize("seed", range(5))
def test_prediction_model_matches_exact_unicycle(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = MPCConfig()
    x = np.array(
        [rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3), rng.uniform(0.2, 0.8)]
    )
    for _ in range(10):
        u = rng.uniform([-0.5, -0.5], [0.5, 0.5])
        # keep v inside [0, 1] over the step (the model has no clipping; bounds do that)
        if not 0.0 <= x[3] + u[0] * cfg.horizon.step_s <= 1.0:
            u[0] = 0.0
        exact = unicycle_exact(x, u, cfg.horizon.step_s)
        pred = rk4_numpy(x[None], u[None], cfg.horizon.step_s, cfg.horizon.rk4_substeps)[0]
        assert np.max(np.abs(exact - pred)) < 1e-4
        x = exact


def test_exact_unicycle_is_consistent_over_half_steps() -> None:
    x = np.array([0.0, 0.0, 0.3, 0.4])
    u = np.array([0.5, -0.4])
    one = unicycle_exact(x, u, 0.5)
    two = unicycle_exact(unicycle_exact(x, u, 0.25), u, 0.25)
    np.testing.assert_allclose(one, two, atol=1e-12)
    # speed saturates at v_max
    assert unicycle_exact(np.array([0, 0, 0, 0.95]), np.array([0.5, 0.0]), 0.5)[3] == 1.0


def test_prediction_model_matches_env_physics_step() -> None:
    import semnav_env

    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=3)
    view = env.world_view
    a = view.agents[0]
    u = np.array([0.4, 0.3], dtype=np.float32)
    for _ in range(4):
        x_prev = view.state(a)
        env.step({b: (u if b == a else np.zeros(2, np.float32)) for b in view.agents})
        pred = unicycle_exact(x_prev, u, view.timing.control_period_s)
        got = view.state(a)
        assert np.linalg.norm(got[:2] - pred[:2]) < 2e-3
        assert abs(got[3] - pred[3]) < 1e-3


# --------------------------------------------------------------------------- geometry
def test_separating_hyperplane_puts_path_and_vertices_on_opposite_sides() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        c = rng.uniform(-1, 1, 2)
        piece = c + rng.uniform(0.1, 0.5) * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1.0]])
        start = c + rng.uniform(1.0, 3.0) * np.array([np.cos(t := rng.uniform(0, 6.3)), np.sin(t)])
        end = start + rng.uniform(-0.5, 0.5, 2)
        if shapely.LineString([start, end]).distance(shapely.Polygon(piece)) < 0.05:
            continue
        n, sup, sep = separating_hyperplanes(start[None], end[None], piece[None])
        n, sup = n[0, 0], sup[0, 0]
        assert np.isclose(np.linalg.norm(n), 1.0)
        assert np.all(piece @ n <= sup + 1e-9)  # vertices on one side
        assert min(start @ n, end @ n) - sup >= 0.05 - 1e-9  # the path on the other
        dist = shapely.LineString([start, end]).distance(shapely.Polygon(piece))
        assert sep[0, 0] == pytest.approx(dist, abs=1e-6)  # the best hyperplane


def test_separating_hyperplane_is_the_best_axis_also_when_the_path_overlaps() -> None:
    # Crossing an edge, lying inside, touching or clear: the separation is the best over all
    # directions of min(n·start, n·end) - max(n·vertices) (a brute force over 3600 of them).
    rng = np.random.default_rng(5)
    dirs = np.stack([np.cos(t := np.linspace(0, 2 * np.pi, 3600, endpoint=False)), np.sin(t)], 1)
    square = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    line = np.array([[-1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]])  # a 2-vertex piece
    cases = [([-2.0, 0.3], [2.0, -0.2]), ([-0.3, -0.2], [0.4, 0.5]), ([1.0, -2.0], [1.0, 2.0])]
    cases += [tuple(rng.uniform(-2.5, 2.5, (2, 2))) for _ in range(40)]
    for piece in (square, line):
        for start, end in cases:
            start, end = np.asarray(start), np.asarray(end)
            n, sup, sep = separating_hyperplanes(start[None], end[None], piece[None])
            brute = np.max(np.minimum(dirs @ start, dirs @ end) - (dirs @ piece.T).max(axis=1))
            assert sep[0, 0] == pytest.approx(brute, abs=2e-3)
            assert sep[0, 0] >= brute - 1e-9
            if np.linalg.norm(n[0, 0]) > 0:  # the hyperplane it reports has that separation
                got = min(start @ n[0, 0], end @ n[0, 0]) - sup[0, 0]
                assert got == pytest.approx(sep[0, 0], abs=1e-9)


def test_hyperplanes_and_violations_follow_a_moving_piece() -> None:
    # A box moving +x at 1 m per position past an agent standing still: each segment's
    # hyperplane keeps the box's poses at both ends of the segment on the far side, and the
    # hard-radius check looks at the box where it is at each position's time.
    box = np.array([[[-2.2, 0.5], [-1.8, 0.5], [-1.8, 0.9], [-2.2, 0.9]]])
    N = 4
    path = np.zeros((N + 1, 2))
    offsets = np.zeros((N + 1, 1, 2))
    offsets[:, 0, 0] = np.arange(N + 1)
    n, sup = consistent_hyperplanes(path, box, r_hard=0.4, offsets=offsets)
    for k in range(N):
        for pose in (box[0] + offsets[k, 0], box[0] + offsets[k + 1, 0]):
            assert np.all(pose @ n[k, 0] <= sup[k, 0] + 1e-9)
        assert path[k + 1] @ n[k, 0] - sup[k, 0] > 0.0  # and the agent on the near side
    static_n, _ = consistent_hyperplanes(path, box, r_hard=0.4)
    assert not np.allclose(n, static_n)
    # Standing at the origin is clear of the box at every pose but one: 2 m to the right, it
    # passes 0.5 m above the agent (inside r_v = 0.6 only there).
    xy = path[None]
    assert hard_radius_violation(xy, box[None], 0.6, midpoints=False) == 0.0
    got = hard_radius_violation(xy, box[None], 0.6, midpoints=False, offsets=offsets[None])
    assert got == pytest.approx(0.1)


def test_piece_distances_match_shapely() -> None:
    rng = np.random.default_rng(3)
    hulls = [shapely.MultiPoint(rng.uniform(-1, 1, (6, 2))).convex_hull for _ in range(3)]
    rings = [np.asarray(h.exterior.coords)[:-1] for h in hulls]
    V = max(len(r) for r in rings)
    pieces = np.full((1, 4, V, 2), np.nan)
    for s, ring in enumerate(rings):
        pieces[0, s, : len(ring)] = ring
        pieces[0, s, len(ring) :] = ring[-1]
    pieces[0, 3, :2] = [[2.0, -1.0], [2.0, 1.0]]  # a line piece (an inactive interface)
    pieces[0, 3, 2:] = [2.0, 1.0]
    pts = rng.uniform(-2, 3, (1, 200, 2))
    got = piece_distances(pts, pieces)[0]
    geoms = [*hulls, shapely.LineString([(2.0, -1.0), (2.0, 1.0)])]
    want = shapely.distance(shapely.points(pts[0])[:, None], np.array(geoms)[None, :])
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_hard_radius_violation_on_samples_midpoints_and_agents() -> None:
    wall = np.array([[[[0.0, 1.0], [4.0, 1.0], [4.0, 1.2], [0.0, 1.2]]]])
    along = np.stack([np.linspace(0, 3, 4), np.full(4, 0.5)], axis=1)[None]  # 0.5 m off
    assert hard_radius_violation(along, wall, 0.4) == 0.0
    assert hard_radius_violation(along, wall, 0.6) == pytest.approx(0.1)
    # two agents passing between samples: only the segment midpoints see them 0.5 m apart
    a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    b = np.array([[4.0, 0.3], [3.0, 0.3], [0.8, 0.3]])
    none = np.full((2, 1, 2, 2), np.nan)
    assert hard_radius_violation(np.stack([a, b]), none, 0.4) == pytest.approx(0.3)


def test_consistent_hyperplanes_do_not_flip_when_guess_crosses() -> None:
    wall = np.array([[[5.0, -5.0], [5.2, -5.0], [5.2, 5.0], [5.0, 5.0]]])
    path = np.stack([np.linspace(0, 10, 11), np.zeros(11)], axis=1)  # straight through
    n, _sup = consistent_hyperplanes(path, wall, r_hard=0.4)
    assert np.all(n[:, 0, 0] < -0.99)  # always "stay on the left of the wall"


def test_batched_hyperplanes_match_per_agent() -> None:
    from controllers.mpc.geometry import consistent_hyperplanes_batch

    rng = np.random.default_rng(1)
    S, V, N, B = 5, 4, 25, 3
    pieces = rng.uniform(-3, 3, (B, S, 1, 2)) + rng.uniform(-0.5, 0.5, (B, S, V, 2))
    pieces[0, 4] = np.nan  # an unused slot
    pos = np.cumsum(rng.uniform(-0.4, 0.6, (B, N + 1, 2)), axis=1) - 2.0
    nb, sb = consistent_hyperplanes_batch(pos, pieces, r_hard=0.35)
    for i in range(B):
        n, sup = consistent_hyperplanes(pos[i], pieces[i], r_hard=0.35)
        np.testing.assert_array_equal(nb[i], n)
        np.testing.assert_array_equal(sb[i], sup)


def test_a_failed_plan_past_a_door_jamb_is_pushed_out_and_lets_the_robot_stand() -> None:
    # Office seed 7: a robot standing 0.45 m from a jamb's corner, turned away from its way;
    # the failed plan it starts from runs west 0.3 m below the jamb, inside r_v of it.
    from controllers.mpc.geometry import consistent_hyperplanes_batch, piece_distances, push_out

    jamb = np.array([[[[9.23, 4.03], [9.43, 4.03], [9.43, 4.23], [9.23, 4.23]]]])
    x0, N, r_v = np.array([9.81, 3.79]), 25, 0.4
    guess = np.stack([np.linspace(9.81, 4.0, N + 1), np.full(N + 1, 3.73)], axis=1)[None]
    guess[0, 0] = x0
    standing = np.repeat(x0[None, None], N + 1, axis=1)

    def margins(n: np.ndarray, sup: np.ndarray, at: np.ndarray) -> np.ndarray:  # (N,)
        return np.einsum("ki,ki->k", n[0, :, 0], at) - sup[0, :, 0]

    held = consistent_hyperplanes_batch(guess, jamb, True, r_v)
    assert (margins(*held, np.repeat(x0[None], N, axis=0)) < r_v).all()  # standing excluded
    pushed = consistent_hyperplanes_batch(
        guess, jamb, True, r_v, push_to=np.array([0.45]), braking=standing
    )
    assert (margins(*pushed, np.repeat(x0[None], N, axis=0)) >= r_v - 1e-9).all()
    # Where one hyperplane keeps both clear, the pushed guess keeps its way too (the first
    # segment); further on no line separates the jamb from both the robot and the guess, and
    # standing comes first.
    out = push_out(guess, jamb, r_v, np.array([0.45]))
    assert piece_distances(out[:, 1:], jamb).min() >= 0.45 - 1e-9
    assert margins(*pushed, out[0, 1:])[0] >= r_v
    # Not asked to (no push): the batch gives the held hyperplanes, bit for bit.
    again = consistent_hyperplanes_batch(guess, jamb, True, r_v, push_to=np.array([0.0]))
    for a, b in zip(again, held, strict=True):
        np.testing.assert_array_equal(a, b)


def test_only_a_failed_iterate_is_a_guess_to_push_out() -> None:
    from controllers.mpc.semantic_mpc import Plan

    view = corridor_case()
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    mpc.predict({}, view)
    state = np.asarray(view.state("robot_0"), dtype=float)
    assert not mpc._guess("robot_0", state).failed  # the applied plan
    plan = mpc._plans["robot_0"]
    mpc._iterates["robot_0"] = Plan(plan.x.copy(), plan.u.copy(), plan.step, "iterate")
    assert mpc._guess("robot_0", state).failed  # the iterate a failed solve left


def test_objective_sign_convention_progress_lowers_cost() -> None:
    world = sandbox_map().world
    itf = world.interface_between("H_0_0", "X_1_0")
    obj = world.objectives[itf.objectives[0]]
    n, c = objective_line(obj, "H_0_0", world)
    d = [c - n @ np.array([x, 1.0]) for x in (3.0, 6.0, 8.9)]
    assert d[0] > d[1] > d[2] > 0  # positive ahead, decreasing with progress
    cost = [1.0 * di**2 + 10.0 * di for di in d]
    assert cost[0] > cost[1] > cost[2]


def test_nonconvex_boundary_is_cut_into_edges() -> None:
    from semnav_env.semantics.model import Boundary, BoundaryKind

    ell = Boundary(
        name="L",
        kind=BoundaryKind.OBSTACLE,
        closed=True,
        vertices=((0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)),
    )
    assert len(element_pieces(ell)) == 6
    line = Boundary(
        name="v", kind=BoundaryKind.VIRTUAL, closed=False, vertices=((0, 0), (1, 0), (1, 1))
    )
    assert [p.shape for p in element_pieces(line)] == [(2, 2), (2, 2)]


# --------------------------------------------------------------------------- configuration
def test_constrained_elements_are_algorithm1s() -> None:
    view = corner_case()
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    mpc.predict({}, view)
    rel = view.relevant_elements("robot_0", horizon=2)
    su = mpc.setup("robot_0")
    expected = {b.name for b in rel.boundaries} | {i.name for i in rel.inactive_interfaces}
    assert set(su.piece_sources) == expected
    # the active interfaces are objectives, not constraints
    assert not {i.name for i in rel.active_interfaces} & set(su.piece_sources)
    assert len(su.obj_offset) == len(rel.objectives)


def test_an_agent_pushed_out_of_its_area_is_configured_where_it_is() -> None:
    """The env's mode only advances. An agent back in the previous area of its route (pushed
    out of a junction by its set's joint problem) plans at that area, with its walls; one
    pushed into an area off its route plans a detour from there back to its current area."""
    view = corner_case()  # H_0_0 -> X_1_0 (x 9..11) -> V_1_0
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    view.modes["robot_0"] = 1  # it had entered X_1_0 ...
    view._states["robot_0"] = np.array([8.5, 1.0, np.pi, 0.3])  # ... and is back in H_0_0
    mpc.predict({}, view)
    su = mpc.setup("robot_0")
    assert su.relevant.horizon_areas[0] == "H_0_0" and su.mode == 0
    walls = set(view.world.areas["H_0_0"].boundaries)
    assert walls and walls <= set(su.piece_sources)
    view._states["robot_0"] = np.array([9.5, 1.0, 0.0, 0.3])  # inside X_1_0 again
    mpc.predict({}, view)
    assert mpc.setup("robot_0").relevant.horizon_areas[0] == "X_1_0"

    # robot_3 of the intersection case (V_1_1 -> X_1_1 -> V_1_0) pushed west out of the
    # junction into H_0_1, facing away from it: it turns back and completes its route.
    from controllers.mpc.sandbox import _view

    route = intersection_case().routes["robot_3"]
    view = _view({"robot_3": route}, {"robot_3": (8.3, 7.6, np.pi, 0.5)})
    view.modes["robot_3"] = 1
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    mpc.predict({}, view)
    su = mpc.setup("robot_3")
    assert su.relevant.horizon_areas[:2] == ("H_0_1", "X_1_1")
    assert set(view.world.areas["H_0_1"].boundaries) <= set(su.piece_sources)
    res = run_closed_loop(mpc, view, max_steps=120)
    assert set(res["done"]) == {"robot_3"}, res["steps"]
    _assert_clean(res)


def test_a_standing_robots_recovery_guess_goes_round_the_robots_of_its_set_that_stand() -> None:
    """A junction's holder turned away from its way out, nose to nose with a robot standing
    where it leaves by (128-robot fleets: the set solved "ok" with both standing for 300 steps).
    Its recovery guess goes round the standing robot instead of into it."""
    from controllers.mpc.sandbox import _view

    routes = {
        "holder": ("V_1_1", "X_1_1", "H_0_1", "X_0_1"),  # X_1_1 is x 9..11, y 7..9
        "waiter": ("H_0_1", "X_1_1", "V_1_1", "X_1_2"),
    }
    view = _view(routes, {"holder": (9.29, 7.43, -0.76, 0.0), "waiter": (8.42, 7.66, 0.05, 0.0)})
    view.modes["holder"] = 1
    mpc = SemanticMPC(coordination="always")
    mpc.reset(view)
    mpc.predict({}, view)
    x0, other = view.state("holder"), view.state("waiter")[:2]
    r_v = mpc.robot.mpc_radius_m

    def gap(guess: tuple[np.ndarray, np.ndarray] | None) -> float:
        assert guess is not None
        return float(np.min(np.linalg.norm(guess[0][:, :2] - other, axis=1)))

    assert gap(mpc._turn_guess("holder", x0)) < 2 * r_v  # blind to it: into the waiter
    assert gap(mpc._turn_guess("holder", x0, [other])) >= 2 * r_v


def test_a_recovery_guess_goes_round_standing_robots_that_do_not_go_its_way() -> None:
    """Of the robots of its set, a recovery guess goes round those that stand and do not go
    its way: not one queued ahead on the same way, which moves on (overtaking it took an
    obstacle's gap from it: obstacles seed 8, 301 failed steps), nor one that moves."""
    from controllers.mpc.sandbox import _view

    east, west = ("H_0_0", "X_1_0", "H_1_0"), ("H_0_0", "X_0_0", "V_0_0")
    routes = {"behind": east, "ahead": east, "facing": west, "passing": west}
    states = {
        "behind": (4.0, 0.6, 0.0, 0.0),
        "ahead": (5.2, 0.6, 0.0, 0.0),
        "facing": (7.5, 1.4, math.pi, 0.0),
        "passing": (3.0, 1.4, math.pi, 0.5),
    }
    view = _view(routes, states)
    mpc = SemanticMPC(coordination="always")
    mpc.reset(view)
    mpc.predict({}, view)
    around = mpc._in_the_way("behind", list(routes), view.states())
    assert len(around) == 1 and np.allclose(around[0], (7.5, 1.4))


def test_of_two_standing_robots_nose_to_nose_the_one_farther_from_its_line_waits() -> None:
    """Two robots of one set standing nose to nose in a corridor after failed solves (128-robot
    fleets: 223 steps), each with a recovery guess round the other where it stands: both
    guesses take the same side. The one farther from its line starts standing; the other goes
    round it."""
    from controllers.mpc.sandbox import _view

    routes = {
        "south": ("X_1_2", "V_1_1", "X_1_1", "H_0_1"),  # V_1_1 is x 9..11, y 9..14
        "north": ("X_1_1", "V_1_1", "X_1_2", "V_1_2"),
    }
    view = _view(routes, {"south": (10.4, 11.96, 0.2, 0.0), "north": (10.46, 11.06, 1.51, 0.0)})
    view.modes.update(south=1, north=1)
    mpc = SemanticMPC(coordination="always")
    mpc.reset(view)
    mpc.predict({}, view)
    names, states = ["north", "south"], view.states()
    guesses = [mpc._turn_guess(a, states[a], [states[b][:2]]) for a, b in (names, names[::-1])]
    assert all(g is not None for g in guesses)
    r_v = mpc.robot.mpc_radius_m

    def gap(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.min(np.linalg.norm(a[1:, :2] - b[1:, :2], axis=1)))

    assert gap(guesses[0][0], guesses[1][0]) < 2 * r_v  # both round the other: a conflict
    paths = [g[0][:, :2] for g in guesses]
    assert mpc._stagger(names, states, guesses, paths)[0] == guesses  # no failed solves yet
    mpc._failed_steps = dict.fromkeys(names, mpc.config.recovery.fresh_start_after_failures)
    staggered, _ = mpc._stagger(names, states, guesses, paths)
    # north is 2.94 m from its line (y = 14), south 2.96 m from its own (y = 9): south waits.
    assert np.allclose(staggered[1][0][:, :2], states["south"][:2]) and not staggered[1][1].any()
    assert staggered[0][0] is guesses[0][0]
    # Round it: 2 r_v less what steering past the detour's corners cuts (the SQP keeps r_v).
    assert gap(staggered[0][0], staggered[1][0]) >= 1.9 * r_v


def test_two_robots_standing_nose_to_nose_after_failed_solves_both_arrive() -> None:
    """The closed loop of the case above, as a 128-robot fleet left it after 223 steps of
    failed solves restored to a stand: each robot holds the junction the other just left, both
    plans stand, the set starts afresh every step. Before, the plans made alone (each through
    the other) kept the set standing for good."""
    from controllers.mpc.sandbox import _view

    routes = {"south": ("V_1_1", "X_1_1", "H_0_1"), "north": ("V_1_1", "X_1_2", "V_1_2")}
    view = _view(routes, {"south": (10.4, 11.96, 0.2, 0.0), "north": (10.46, 11.06, 1.51, 0.0)})
    mpc = SemanticMPC(coordination="always")
    mpc.reset(view)
    mpc._arbiter.queues.update(X_1_1=["south"], X_1_2=["north"])
    mpc.predict({}, view)
    n = mpc.config.horizon.steps
    for a in view.agents:
        stand = np.repeat(np.asarray(view.state(a), dtype=float)[None], n + 1, axis=0)
        mpc._plans[a] = Plan(stand, np.zeros((n, 2)), mpc._step, "ok")
        mpc._iterates.pop(a, None)
        mpc._failed_steps[a] = mpc.config.recovery.fresh_start_after_failures
    mpc._warm.clear()
    while view.agents and view.step_count < 150:
        actions, _ = mpc.predict({}, view)
        view.step(actions)
    assert set(view.done) == {"south", "north"}, view.step_count
    assert not view.collisions


def _first_inputs(nearest: int | None) -> tuple[SemanticMPC, SetInputs]:
    """The intersection's 4 robots, ``always``: the first set inputs of the first step."""
    view = intersection_case()
    mpc = SemanticMPC(
        coordination="always",
        config=MPCConfig.from_dict({"constraints": {"nearest_pieces": nearest}}),
    )
    mpc.reset(view)
    seen: list[SetInputs] = []
    inputs = mpc._inputs
    mpc._inputs = lambda *a, **k: seen.append(inputs(*a, **k)) or seen[-1]  # type: ignore[method-assign]
    mpc.predict({}, view)
    return mpc, seen[0]


def test_each_prediction_segment_keeps_the_pieces_nearest_its_guess() -> None:
    few_mpc, few = _first_inputs(4)
    _, full = _first_inputs(None)
    assert full.wall_offset.shape[2] > 4 == few.wall_offset.shape[2]
    assert max(sh.n_slots for sh in few_mpc.cache._problems) == 4
    n = few.pieces.shape[1]  # the true geometry stays whole (full pads it to its slots)
    np.testing.assert_array_equal(few.pieces, full.pieces[:, :n])
    assert np.isnan(full.pieces[:, n:]).all()
    pos = full.guess_x[:, :, :2]

    def margins(inp: SetInputs) -> np.ndarray:  # (A,N,S): the least over a segment's two ends
        n, c = inp.wall_normal, inp.wall_offset
        end = np.einsum("ank,ansk->ans", pos[:, 1:], n) - c
        start = np.einsum("ank,ansk->ans", pos[:, :-1], n) - c
        end[:, 1:] = np.minimum(end[:, 1:], start[:, 1:])
        return np.where(np.isfinite(c), end, np.inf)

    kept, every = margins(few), margins(full)
    for a in range(kept.shape[0]):
        for k in range(kept.shape[1]):
            assert np.isin(few.wall_offset[a, k], full.wall_offset[a, k]).all()
            dropped = np.sort(every[a, k])[4:]
            assert kept[a, k].max() <= dropped.min(initial=np.inf)


def test_a_set_constrained_by_its_nearest_pieces_only_still_passes_clear() -> None:
    # From standing, plans go far from their guesses: without the pieces a plan went through
    # solved again in its slots (SemanticMPC._missed_pieces), the first step is infeasible.
    view = intersection_case()
    mpc = SemanticMPC(
        coordination="always", config=MPCConfig.from_dict({"constraints": {"nearest_pieces": 4}})
    )
    res = run_closed_loop(mpc, view, max_steps=200)
    assert len(view.done) == 4 and not view.collisions
    assert {sh.n_slots for sh in mpc.cache._problems} == {4}
    failed = [s for t in res["telemetry"] for s in t["status"].values() if s.failed]
    assert not failed


def _intersection_apart(gap_m: float | None) -> tuple[SandboxView, list[dict]]:
    view = intersection_case()
    mpc = SemanticMPC(
        coordination="dynamic", config=MPCConfig.from_dict({"sets": {"solve_apart_m": gap_m}})
    )
    return view, run_closed_loop(mpc, view, max_steps=200)["telemetry"]


def test_robots_of_a_set_whose_ways_stay_apart_are_solved_as_separate_problems() -> None:
    view, tel = _intersection_apart(2.0)
    assert len(view.done) == 4 and not view.collisions
    assert not [s for t in tel for s in t["status"].values() if s.failed]
    split = [t for t in tel if len(t["solve_groups"]) > len(t["sets"])]
    assert split  # a set of 4 is solved as a robot alone and three together
    for t in split:  # each problem within one set, every robot in one problem
        assert sorted(a for g in t["solve_groups"] for a in g) == sorted(
            a for m in t["sets"] for a in m
        )
        assert all(any(g <= m for m in t["sets"]) for g in t["solve_groups"])


def test_problems_of_one_set_whose_new_plans_meet_are_solved_again_as_one() -> None:
    # 1 cm apart: every set falls apart on its last plans; only the check of the new plans
    # (SemanticMPC._rejoin) keeps robots that meet in one problem.
    view, tel = _intersection_apart(0.01)
    assert len(view.done) == 4 and not view.collisions
    rejoined = [k for t in tel for k in t["rejoined"]]
    assert rejoined
    for t in tel:
        assert all(frozenset(k.split("+")) in t["solve_groups"] for k in t["rejoined"])


def test_problem_shapes_are_cached_and_reconfiguration_reuses_them() -> None:
    view = corridor_case()
    mpc = SemanticMPC(coordination="never")
    res = run_closed_loop(mpc, view, max_steps=80)
    confs = [t["config_time_s"] for t in res["telemetry"] if t["config_time_s"] is not None]
    assert len(confs) >= 3  # start + every mode change
    # one shape per padded slot count of the route (precompiled at reset), none per step
    slots = {sh.n_slots for sh in mpc.cache._problems}
    assert len(mpc.cache) == len(slots) <= 4
    assert mpc.cache.builds == len(mpc.cache)


def test_policy_protocol_and_telemetry() -> None:
    view = intersection_case()
    mpc = SemanticMPC(coordination="dynamic")
    assert isinstance(mpc, Policy)
    mpc.reset(view)
    actions, tel = mpc.predict({}, view)
    assert set(actions) == set(view.agents)
    for a in actions.values():
        assert a.dtype == np.float32 and a.shape == (2,)
        assert np.all(a >= -0.5) and np.all(a <= 0.5)
    assert set().union(*tel["sets"]) == set(view.agents)
    assert tel["config_time_s"] is not None
    for a in view.agents:
        assert tel["predicted"][a].shape == (MPCConfig().horizon.steps + 1, 2)
    _, tel2 = mpc.predict({}, view)
    assert tel2["config_time_s"] is None


# --------------------------------------------------------------------------- fallback
def test_forced_infeasible_start_takes_fallback_without_crash() -> None:
    view = corridor_case()
    # start 0.05 m from the south wall of X_0_0, heading into it at full speed
    view._states["robot_0"] = np.array([1.0, 0.05, -np.pi / 2, 1.0])
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    actions, tel = mpc.predict({}, view)
    assert tel["status"]["robot_0"] in ("infeasible", "solver_failed")
    assert tel["fallback"]["robot_0"]
    assert actions["robot_0"][0] == pytest.approx(-0.5)  # braking
    robot = view.robot
    for _ in range(3):
        view.step(actions)
        actions, tel = mpc.predict({}, view)
        # Every later step still gives a usable action and a readable status (no crash, no
        # NaN): within the action bounds, with a status the MPC reports and a fallback flag.
        u = actions["robot_0"]
        assert u.shape == (2,) and np.all(np.isfinite(u))
        assert np.all(u >= np.array(robot.action_low) - 1e-6)
        assert np.all(u <= np.array(robot.action_high) + 1e-6)
        assert tel["status"]["robot_0"] in {s.value for s in SolveStatus}
        assert isinstance(tel["fallback"]["robot_0"], bool | np.bool_)


def test_an_agent_pushed_inside_the_hard_radius_drives_out() -> None:
    # Standing 0.2 m from the south wall (0.2 m inside r_v), parallel to it: no plan can start
    # clear, but one that gets no deeper is applied (braking would keep it there for good).
    view = corridor_case()
    view._states["robot_0"] = np.array([1.0, 0.2, 0.0, 0.0])
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    fell = []
    for _ in range(12):
        actions, tel = mpc.predict({}, view)
        fell.append(tel["fallback"]["robot_0"])
        view.step(actions)
    assert not all(fell)
    assert view.state("robot_0")[1] > 0.4  # out of the hard radius


def test_solver_exception_is_a_status() -> None:
    view = corridor_case()
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    mpc.predict({}, view)

    def boom(*args, **kwargs):
        raise RuntimeError("boom")

    for prob in mpc.cache._problems.values():
        prob.solve = boom
    actions, tel = mpc.predict({}, view)
    assert tel["status"]["robot_0"] is SolveStatus.SOLVER_FAILED
    assert tel["errors"]["robot_0"] == "RuntimeError: boom"
    assert tel["fallback"]["robot_0"]
    assert np.all(np.isfinite(actions["robot_0"]))


# --------------------------------------------------------------------------- closed loop
def _assert_clean(res: dict) -> None:
    assert not res["collisions"], res["collisions"][:3]
    assert res["min_wall_clearance_m"] > 0.0


def test_corridor_reaches_goal() -> None:
    res = run_closed_loop(SemanticMPC(coordination="never"), corridor_case(), max_steps=120)
    assert "robot_0" in res["done"]
    _assert_clean(res)


def test_corner_does_not_stall() -> None:
    """The inner corner at (9, 2) is where a terminal-cost-only MPC with just the active
    interface stalls; the semantic horizon's next objectives carry the agent round."""
    res = run_closed_loop(SemanticMPC(coordination="never"), corner_case(), max_steps=160)
    assert "robot_0" in res["done"], res["steps"]
    _assert_clean(res)


def test_heading_reported_on_the_other_branch_changes_nothing() -> None:
    """The env wraps headings into [-pi, pi) while a plan's heading is continuous, so an agent
    driving west sees its heading jump by 2 pi; the solve must not (it used to start the SQP
    with a dynamics defect of 2 pi and fail)."""
    views, mpcs = [], []
    for _ in range(2):
        views.append(
            SandboxView(
                semantic_map=sandbox_map(),
                routes={"robot_0": ("H_1_0", "X_1_0", "H_0_0", "X_0_0")},
                _states={"robot_0": np.array([14.0, 1.0, np.pi - 0.05, 0.5])},
            )
        )
        mpcs.append(SemanticMPC(coordination="never"))
        mpcs[-1].reset(views[-1])
    for _ in range(4):
        for mpc, view in zip(mpcs, views, strict=True):
            view.step(mpc.predict({}, view)[0])
    views[1]._states["robot_0"][2] -= 2.0 * np.pi  # the same pose, as the env may report it
    (act_a, tel_a), (act_b, tel_b) = (m.predict({}, v) for m, v in zip(mpcs, views, strict=True))
    assert tel_b["status"] == tel_a["status"] == {"robot_0": "ok"}
    np.testing.assert_allclose(act_b["robot_0"], act_a["robot_0"], atol=1e-4)


def test_prediction_respects_hard_radius_on_chords() -> None:
    view = corner_case()
    mpc = SemanticMPC(coordination="never")
    mpc.reset(view)
    world = view.world
    r_v = RobotParams().mpc_radius_m
    for _ in range(40):
        actions, tel = mpc.predict({}, view)
        su = mpc.setup("robot_0")
        names = set(su.piece_sources)
        geoms = [
            shapely.Polygon(world.boundaries[n].vertices) for n in names if n in world.boundaries
        ]
        path = shapely.LineString(tel["predicted"]["robot_0"])
        if tel["status"]["robot_0"] == "ok":
            assert min(path.distance(g) for g in geoms) >= r_v - 0.02
        view.step(actions)


@pytest.mark.slow
@pytest.mark.parametrize("coordination", ["always", "dynamic"])
def test_intersection_four_agents_no_collision(coordination: str) -> None:
    res = run_closed_loop(
        SemanticMPC(coordination=coordination), intersection_case(), max_steps=200
    )
    _assert_clean(res)
    assert res["min_agent_separation_m"] > 0.0


@pytest.mark.slow
def test_paper_formulation_corridor() -> None:
    res = run_closed_loop(
        SemanticMPC(coordination="never", formulation="paper"), corridor_case(), max_steps=100
    )
    assert "robot_0" in res["done"]
    _assert_clean(res)


def test_paper_problem_solves_once() -> None:
    cfg = MPCConfig()
    view = corridor_case()
    mpc = SemanticMPC(coordination="never", formulation="paper", config=cfg)
    mpc.reset(view)
    actions, tel = mpc.predict({}, view)
    assert tel["status"]["robot_0"] in ("ok", "inexact")
    assert actions["robot_0"][0] > 0  # accelerates towards the objective
    prob = next(iter(mpc.cache._problems.values()))
    assert isinstance(prob, CompiledProblem) and prob.shape.formulation == "paper"
    assert prob.shape == ProblemShape("paper", 1, prob.shape.n_slots, 4, 4)


# --------------------------------------------------------------------------- junctions
def test_junction_arbiter_grants_one_side_and_releases() -> None:
    from controllers.mpc.traffic import JunctionArbiter

    view = intersection_case()
    arb = JunctionArbiter(min_interfaces=3, a_brake=0.5, margin=0.3)
    sets = (frozenset(view.agents),)
    r_soft = {a: 0.45 for a in view.agents}
    lines = arb.stop_lines(view.world, view, view.states(), sets, r_soft)
    assert set(lines) == {"robot_1", "robot_2", "robot_3"}  # nearest first, the rest wait
    assert arb.queues["X_1_1"] == ["robot_0"]
    # Grants bind the fleet across sets; blind agents (never shares nothing) do not yield.
    singles = tuple(frozenset({a}) for a in view.agents)
    shared = JunctionArbiter(3, 0.5, 0.3).stop_lines(
        view.world, view, view.states(), singles, r_soft
    )
    assert set(shared) == {"robot_1", "robot_2", "robot_3"}
    blind = JunctionArbiter(3, 0.5, 0.3, shared=False)
    assert blind.stop_lines(view.world, view, view.states(), singles, r_soft) == {}


def _fast_arrivals_case(d_m: float = 1.6, v_mps: float = 1.0):
    """robot_0 (from the west) and robot_2 (from the south) reach the 4-way junction X_1_1
    together at full speed: both are committed by the arbiter's rule (closer than braking
    distance + r_soft + margin)."""
    from controllers.mpc.sandbox import _view

    c = np.array([10.0, 8.0])
    d = 1.0 + d_m  # the junction's edges are 1 m from its centre
    routes = {
        "robot_0": ("H_0_1", "X_1_1", "H_1_1", "X_2_1"),
        "robot_2": ("V_1_0", "X_1_1", "V_1_1", "X_1_2"),
    }
    states = {
        "robot_0": (c[0] - d, c[1] - 0.1, 0.0, v_mps),
        "robot_2": (c[0] + 0.1, c[1] - d, np.pi / 2, v_mps),
    }
    return _view(routes, states)


def test_junction_committed_agent_does_not_jump_the_queue() -> None:
    """Strict first come, first served: of two simultaneous fast (committed) arrivals from
    different sides only the first (tie: by name) gets the junction; the other gets its stop
    line although it can no longer stop before it."""
    from controllers.mpc.traffic import JunctionArbiter

    view = _fast_arrivals_case()
    arb = JunctionArbiter(min_interfaces=3, a_brake=0.5, margin=0.3)
    sets = (frozenset(view.agents),)
    r_soft = {a: 0.45 for a in view.agents}
    lines = arb.stop_lines(view.world, view, view.states(), sets, r_soft)
    assert set(lines) == {"robot_2"}
    assert arb.queues["X_1_1"] == ["robot_0"]
    # the grant is not revised on the next step either
    lines = arb.stop_lines(view.world, view, view.states(), sets, r_soft)
    assert set(lines) == {"robot_2"} and arb.queues["X_1_1"] == ["robot_0"]


def test_agents_waiting_at_one_entry_queue_one_behind_the_other() -> None:
    """robot_0 holds the junction X_1_1 (from the west); robot_3 and robot_4 wait at its north
    entry (y = 9). robot_3, in front, gets the entry line; robot_4's line is 2 r_soft behind
    it, so robot_4 stops r_soft + r_soft behind robot_3 instead of drawing up beside it (two
    abreast block the holder's way out), and not nearer than robot_4 can still stop."""
    from controllers.mpc.sandbox import _view
    from controllers.mpc.traffic import JunctionArbiter

    north = ("V_1_1", "X_1_1", "V_1_0", "X_1_0")
    view = _view(
        {"robot_0": ("H_0_1", "X_1_1", "H_1_1", "X_2_1"), "robot_3": north, "robot_4": north},
        {
            "robot_0": (9.5, 7.9, 0.0, 0.5),
            "robot_3": (9.55, 9.5, -np.pi / 2, 0.0),
            "robot_4": (9.55, 11.5, -np.pi / 2, 0.0),
        },
    )
    r_soft = {a: 0.45 for a in view.agents}
    arb = JunctionArbiter(min_interfaces=3, a_brake=0.5, margin=0.3)
    lines = arb.stop_lines(view.world, view, view.states(), (frozenset(view.agents),), r_soft)
    assert set(lines) == {"robot_3", "robot_4"}
    entry = np.asarray(view.world.interfaces[arb.entry[("robot_3", "X_1_1")]].line)
    np.testing.assert_allclose(lines["robot_3"], entry)
    np.testing.assert_allclose(lines["robot_4"][:, 1], 9.0 + 2 * 0.45)  # behind where robot_3 stops
    np.testing.assert_allclose(lines["robot_4"][:, 0], entry[:, 0])
    # robot_4 at speed 1 m/s needs 1 m to stop: the line stays that far (and r_soft) ahead
    states = dict(view.states(), robot_4=np.array([9.55, 11.0, -np.pi / 2, 1.0]))
    lines = JunctionArbiter(3, 0.5, 0.3).stop_lines(
        view.world, view, states, (frozenset(view.agents),), r_soft
    )
    np.testing.assert_allclose(lines["robot_4"][:, 1], 11.0 - 1.0 - 0.45)


def test_two_fast_arrivals_pass_the_junction_without_collision() -> None:
    res = run_closed_loop(SemanticMPC(coordination="always"), _fast_arrivals_case(), max_steps=120)
    assert set(res["done"]) == {"robot_0", "robot_2"}, res["steps"]
    _assert_clean(res)
    assert res["min_agent_separation_m"] > 0.0


def test_precompile_covers_the_shapes_of_an_episode() -> None:
    view = intersection_case()
    mpc = SemanticMPC(coordination="always")
    mpc.reset(view)
    built = mpc.cache.builds
    assert built >= 4  # set sizes 1..4
    for _ in range(5):
        actions, _tel = mpc.predict({}, view)
        view.step(actions)
    assert mpc.cache.builds == built  # nothing compiled mid-episode


def test_four_way_intersection_does_not_deadlock() -> None:
    """Four agents enter the 4-way junction from four sides together (scenario 4's symmetric
    deadlock): the junction grant lets them through one side at a time."""
    res = run_closed_loop(SemanticMPC(coordination="always"), intersection_case(), max_steps=150)
    assert set(res["done"]) == {"robot_0", "robot_1", "robot_2", "robot_3"}, res["steps"]
    _assert_clean(res)
    assert res["min_agent_separation_m"] > 0.0


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_env_scenario4_always_completes_without_collision(seed: int) -> None:
    semnav_env = pytest.importorskip("semnav_env")
    from semnav_bench.rollout import run_episode

    env = semnav_env.parallel_env("scenario4")
    rec = run_episode(
        env,
        SemanticMPC(coordination="always"),
        seed=seed,
        scenario="scenario4",
        configuration="always",
    )
    assert rec.completed, rec.completion_step
    assert not rec.collisions, rec.collisions[:3]


@pytest.mark.parametrize("seed", [0, 1])
def test_robots_keep_right_in_corridors(tmp_path, seed: int) -> None:
    # Eastbound through corridor H_0_0 (y from 0 to 2): the lane is 0.45 m right of the centre
    # line, y = 0.55 (without the lane cost seed 1 drives at y = 0.88).
    import semnav_env
    from semnav_env.semantics import maps_dir

    path = tmp_path / "lane.toml"
    path.write_text(
        f'name = "lane"\nmap = "{(maps_dir() / "warehouse.ttl").as_posix()}"\nmax_cycles = 120\n'
        '[[agents]]\nname = "robot_0"\nroute = ["X_0_0", "H_0_0", "X_1_0"]\n',
        encoding="utf-8",
    )
    env = semnav_env.parallel_env(str(path))
    obs, _ = env.reset(seed=seed)
    mpc = SemanticMPC(coordination="never")
    mpc.reset(env.world_view)
    ys = []
    while env.agents:
        actions, _ = mpc.predict(obs, env.world_view)
        obs, *_ = env.step(actions)
        if env.agents and 6.0 <= env.world_view.state("robot_0")[0] <= 9.0:
            ys.append(env.world_view.state("robot_0")[1])
    assert ys and np.allclose(ys, 0.55, atol=0.05)


def _one_qp_towards_a_line(pieces: np.ndarray):
    """One QP from a straight guess at 0.8 m/s towards the line y = 3 (the walls' rows are
    inert: only the true-geometry check sees ``pieces``); the problem and its solution."""
    N = 25
    prob = CompiledProblem(
        ProblemShape("fast", 1, 2, 4),
        MPCConfig(solver=Solver(sqp_iter_per_call=1, continuations=0)),
        RobotParams(),
    )
    x0 = np.array([[0.0, 0.0, 0.0, 0.8]])
    gu = np.zeros((1, N, 2))
    gx = np.zeros((1, N + 1, 4))
    gx[:, 0] = x0
    for k in range(N):
        gx[:, k + 1] = rk4_numpy(gx[:, k], gu[:, k], 0.5, 2)
    objectives = np.zeros((1, 4, 4))
    objectives[0, 0] = (0.0, 1.0, 3.0, 1.0)  # the line y = 3
    inp = SetInputs(
        x0=x0,
        guess_x=gx,
        guess_u=gu,
        pieces=pieces,
        objectives=objectives,
        v_max=np.ones((1, N)),
        r_soft=np.array([0.45]),
        wall_normal=np.zeros((1, N, 2, 2)),
        wall_offset=np.full((1, N, 2), -np.inf),
        pair_normal=np.zeros((0, N, 2)),
    )
    return prob, prob.solve(inp)


def test_an_unconverged_iterate_is_applied_as_its_rolled_out_inputs() -> None:
    # The iterate still has a large dynamics defect; its inputs rolled out through the model
    # are a consistent plan, clear of everything (free space), so the solve is usable
    # ("inexact") and returns that plan.
    prob, sol = _one_qp_towards_a_line(np.full((1, 2, 2, 2), np.nan))
    assert sol.constraint_violation > MPCConfig().solver.inexact_tol  # the iterate itself: unusable
    assert sol.status == "inexact" and "rolled out" in sol.solver_status
    assert prob.dynamics_defect(sol) < 1e-9
    assert sol.x[0, -1, 1] > 1.0  # and it turns towards the line


def test_an_iterate_whose_rollout_is_not_clear_returns_the_rollout_to_relinearise_at() -> None:
    # A box that the iterate passes clear of but its rolled-out inputs (a tighter turn) run
    # into: the solve is not usable; it still returns that consistent plan, which the repair
    # round re-linearises at.
    box = np.array([[[2.3, 2.8], [3.0, 2.8], [3.0, 3.8], [2.3, 3.8]]])
    pieces = np.full((1, 2, 4, 2), np.nan)
    pieces[0, 0] = box[0]
    prob, sol = _one_qp_towards_a_line(pieces)
    assert sol.status == "solver_failed" and "not clear" in sol.solver_status
    assert sol.hard_violation_m > 0.1
    assert prob.dynamics_defect(sol) < 1e-9


def test_a_plan_through_a_new_stop_line_is_replaced_by_braking_before_it() -> None:
    """An agent that has to yield (here: told so after planning alone) does not start its SQP
    from the old plan through the junction but from braking to stand r_soft before the line."""
    from controllers.mpc.geometry import piece_distances
    from controllers.mpc.sandbox import _view

    view = _view({"robot_0": ("H_0_1", "X_1_1", "H_1_1")}, {"robot_0": (6.0, 7.9, 0.0, 1.0)})
    mpc = SemanticMPC(coordination="never", config=MPCConfig(traffic=Traffic(right_of_way=False)))
    mpc.reset(view)
    mpc.predict({}, view)
    state = np.asarray(view.state("robot_0"), dtype=float)
    line = np.asarray(view.world.interface_between("H_0_1", "X_1_1").line, dtype=float)
    old = mpc._guess("robot_0", state).x
    assert old[-1, 0] > line[0, 0] + 1.0  # the plan made alone drives through the junction
    mpc._stop_lines = {"robot_0": line}
    guess = mpc._guess("robot_0", state)
    xs, u, cold = guess.x, guess.u, guess.cold
    gap = piece_distances(xs[None, :, :2], line[None, None])[0, :, 0]
    r_soft = mpc.setup("robot_0").r_soft
    assert not cold and gap.min() > r_soft - 0.02 and xs[-1, 0] < line[0, 0]
    assert xs[-1, 3] < 1e-6 and u[:, 0].min() >= RobotParams().a_min_mps2 - 1e-12  # stops


def test_a_set_larger_than_max_set_size_is_solved_as_groups_that_avoid_earlier_ones() -> None:
    view = intersection_case()  # four agents, one set under "dynamic"
    mpc = SemanticMPC(coordination="always", config=MPCConfig(sets=Sets(max_size=2)))
    mpc.reset(view)
    _, tel = mpc.predict({}, view)
    assert tel["solve_groups"] == tel["sets"]  # "always" is one MPC by definition
    mpc = SemanticMPC(coordination="dynamic", config=MPCConfig(sets=Sets(max_size=2)))
    mpc.reset(view)
    _, tel = mpc.predict({}, view)
    assert len(tel["sets"]) == 1 and len(tel["sets"][0]) == 4
    groups = tel["solve_groups"]
    assert sorted(len(g) for g in groups) == [2, 2]
    assert set().union(*groups) == set(view.agents)
    first, second = groups
    assert all(mpc._peers[a] == [] for a in first)  # the first group sees no peers
    assert all(1 <= len(mpc._peers[a]) <= 2 for a in second)  # the second avoids the first
    assert set(tel["solve_time_s"]) == {"+".join(sorted(g)) for g in groups}
    res = run_closed_loop(mpc, view, max_steps=30)
    assert all(t["status"] for t in res["telemetry"])


def test_a_lone_robot_that_stood_for_long_is_warm_started_turning_to_its_way() -> None:
    """A plan that puts off its start every step (it stands now, creeps away later) keeps a
    robot standing for good; after recovery.turn_after_still_steps standing steps alone, the
    guess turns it towards its way instead."""
    view = corridor_case()  # the way is +x
    policy = SemanticMPC(coordination="never")
    state = np.array([1.0, 1.0, np.pi, 0.0])  # standing, facing away from its way
    view._states["robot_0"] = state
    policy.predict({"robot_0": state}, view)
    assert policy._still_steps["robot_0"] == 1  # it stood, alone, at no stop line
    cfg = policy.config
    N = cfg.horizon.steps
    u = np.zeros((N, 2))
    u[N // 2 :, 0] = 0.2  # stand first, then creep on westwards
    plan_x = rk4_rollout(state[None], u[None], cfg.horizon.step_s, 1)[0]
    policy._plans["robot_0"] = Plan(plan_x, u, policy._step, "ok")

    policy._still_steps["robot_0"] = cfg.recovery.turn_after_still_steps - 1
    gx = policy._guess("robot_0", state).x
    assert abs(abs(gx[-1, 2]) - np.pi) < 0.3  # the shifted plan: still facing away

    policy._still_steps["robot_0"] = cfg.recovery.turn_after_still_steps
    gx = policy._guess("robot_0", state).x
    assert abs(np.cos(gx[-1, 2]) - 1.0) < 0.1  # turned towards +x
    assert gx[-1, 0] > state[0]  # and creeping that way


def _straight_plan(policy: SemanticMPC, start: tuple[float, float, float, float]) -> Plan:
    cfg = policy.config
    u = np.zeros((cfg.horizon.steps, 2))
    x = rk4_rollout(np.array(start)[None], u[None], cfg.horizon.step_s, 1)[0]
    return Plan(x, u, policy._step - 2, "ok")  # two control steps old


@pytest.mark.parametrize("gap_m, brakes", [(2.0, True), (9.0, False)])
def test_fallback_plans_that_meet_another_robots_plan_are_replaced_by_braking(
    gap_m: float, brakes: bool
) -> None:
    """Two robots on a head-on line, both falling back on plans made apart: followed, they
    would close 2 m/s. Within recovery.fallback_clear_s of contact they brake instead; far
    apart they follow their plans."""
    view = intersection_case()
    policy = SemanticMPC(coordination="dynamic")
    policy.reset(view)
    policy._step = 10
    a = (5.0, 8.0, 0.0, 1.0)
    b = (5.0 + gap_m + 1.0, 8.0, np.pi, 1.0)  # 1 m closer by the plans' age
    policy._plans = {"robot_0": _straight_plan(policy, a), "robot_1": _straight_plan(policy, b)}
    states = {
        "robot_0": policy._plans["robot_0"].x[1],  # where the plans have them now
        "robot_1": policy._plans["robot_1"].x[1],
    }
    actions = {n: np.zeros(2, dtype=np.float32) for n in states}
    tel = {"fallback": {n: True for n in states}, "predicted": {}}
    braked = policy._guard_fallbacks(states, actions, tel)
    assert braked == (["robot_0", "robot_1"] if brakes else [])
    for n in states:
        assert bool(actions[n][0] == policy.robot.a_min_mps2) is brakes


def test_a_set_starting_afresh_lets_the_robot_behind_stand_where_guesses_meet() -> None:
    """Each recovery guess ignores the other robots: two robots creeping towards each other's
    way. After failed solves, the one farther from its objective line starts from standing;
    before, the guesses are left alone."""
    view = intersection_case()  # robot_0 2.0 m west of the junction, robot_1 2.5 m east
    policy = SemanticMPC(coordination="always")
    policy.reset(view)
    policy._maybe_reconfigure(view, tuple(view.agents))  # the agents' objective lines
    names = ["robot_0", "robot_1"]
    states = {a: np.asarray(view.state(a), dtype=float) for a in names}
    cfg = policy.config
    u = np.zeros((cfg.horizon.steps, 2))
    u[:4, 0] = 0.5  # both speed up towards the junction, head-on along y = 8
    guesses = [
        (rk4_rollout(states[a][None], u[None], cfg.horizon.step_s, 1)[0], u.copy()) for a in names
    ]
    paths = [g[0][:, :2] for g in guesses]

    same, _ = policy._stagger(names, states, guesses, paths)
    assert all(s[0] is g[0] for s, g in zip(same, guesses, strict=True))  # no failed solves yet

    policy._failed_steps = dict.fromkeys(names, cfg.recovery.fresh_start_after_failures)
    staggered, staggered_paths = policy._stagger(names, states, guesses, paths)
    assert staggered[0][0] is guesses[0][0]  # nearer its line: keeps its guess
    assert np.allclose(staggered[1][0][:, :2], states["robot_1"][:2])  # stands where it is
    assert not staggered[1][1].any() and np.allclose(staggered_paths[1], states["robot_1"][:2])


def test_the_robot_behind_one_that_brakes_brakes_too() -> None:
    """robot_0's fallback meets robot_2 head-on, so it brakes; robot_1 follows 1 m behind on a
    plan that kept clear of robot_0's plan but not of its braking."""
    view = intersection_case()
    policy = SemanticMPC(coordination="dynamic")
    policy.reset(view)
    policy._step = 10
    starts = {
        "robot_0": (4.0, 8.0, 0.0, 1.0),
        "robot_1": (3.0, 8.0, 0.0, 1.0),
        "robot_2": (11.3, 8.0, np.pi, 1.0),  # meets robot_0 within 3 s, not robot_1
    }
    policy._plans = {a: _straight_plan(policy, s) for a, s in starts.items()}
    states = {a: policy._plans[a].x[1] for a in starts}
    actions = {a: np.zeros(2, dtype=np.float32) for a in starts}
    tel = {"fallback": dict.fromkeys(starts, True), "predicted": {}}
    # robot_2 then keeps clear of robot_0's braking and follows its plan.
    assert policy._guard_fallbacks(states, actions, tel) == ["robot_0", "robot_1"]


@pytest.mark.parametrize(
    "coordination, gap_m, merged",
    [
        ("dynamic", 5.0, True),
        ("dynamic", 12.0, False),
        ("distance", 5.0, True),
        ("never", 5.0, False),
    ],
)
def test_sets_whose_plans_meet_are_merged(coordination: str, gap_m: float, merged: bool) -> None:
    """Two robots head-on at 1 m/s in separate sets: plans that meet within
    sets.plan_merge_s (4 s: 5 m apart) put them in one set, whatever the strategy says; plans
    that stay apart (12 m) and a blind strategy (never) leave the sets alone."""
    view = intersection_case()
    policy = SemanticMPC(coordination=coordination)
    policy.reset(view)
    policy._step = 10
    a = (5.0, 8.0, 0.0, 1.0)
    b = (5.0 + gap_m + 1.0, 8.0, np.pi, 1.0)
    policy._plans = {"robot_0": _straight_plan(policy, a), "robot_1": _straight_plan(policy, b)}
    states = {n: policy._plans[n].x[1] for n in policy._plans}
    apart = (frozenset({"robot_0"}), frozenset({"robot_1"}))
    sets = policy._merge_meeting(apart, states) if policy._merges_plans() else apart
    assert sets == ((frozenset({"robot_0", "robot_1"}),) if merged else apart)


def test_the_paper_formulation_keeps_algorithm_2s_sets() -> None:
    """The paper's sets are Algorithm 2's; merging where plans meet is an addition by name."""
    assert SemanticMPC(formulation="paper").config.sets.plan_merge_s is None
    assert SemanticMPC(formulation="paper+merge").config.sets.plan_merge_s == 4.0
    assert SemanticMPC().config.sets.plan_merge_s == 4.0


@pytest.mark.parametrize("relief_s", [8.0, 0.0])
def test_a_robot_that_starts_inside_r_v_of_a_wall_may_stay_as_deep_then_must_come_out(
    relief_s: float,
) -> None:
    """Standing 2 cm inside r_v of a corridor's wall, heading along it: no plan is clear at
    position 1 (a unicycle does not move sideways). Relieved (constraints.start_relief_s), the
    solve succeeds with a plan never deeper than the start and clear by the relief's end; with
    the paper's constraint from position 1 on, the same start is infeasible."""
    from controllers.mpc.sandbox import _view

    view = _view({"robot_0": ("H_0_1", "X_1_1", "H_1_1")}, {"robot_0": (4.0, 7.38, 0.0, 0.0)})
    cfg = MPCConfig(
        constraints=Constraints(start_relief_s=relief_s), traffic=Traffic(right_of_way=False)
    )
    mpc = SemanticMPC(coordination="never", config=cfg)
    mpc.reset(view)
    _, tel = mpc.predict({}, view)
    status = SolveStatus.parse(tel["status"]["robot_0"])
    if relief_s == 0.0:
        assert status is SolveStatus.INFEASIBLE
        assert tel["started_inside"]["robot_0"] == pytest.approx(0.02, abs=1e-6)
        return
    assert not status.failed
    assert tel["started_inside"]["robot_0"] == pytest.approx(0.02, abs=1e-6)
    walls = shapely.MultiLineString(
        [
            [*b.vertices, b.vertices[0]] if b.closed else list(b.vertices)
            for b in view.world.boundaries.values()
        ]
    )
    plan = np.asarray(tel["predicted"]["robot_0"])
    gap = np.array([walls.distance(shapely.Point(p)) for p in plan[1:]])
    r_v, dt = RobotParams().mpc_radius_m, cfg.horizon.step_s
    t = dt * np.arange(1, len(plan))
    assert gap.min() >= r_v - 0.02 - 1e-3  # never deeper than it starts
    assert gap[t >= relief_s].min() >= r_v - 1e-3  # and out by the relief's end
