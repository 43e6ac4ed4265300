"""Run-time semantics (issue 7): each graph edit changes what the MPC receives at its next step."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import semnav_env
from controllers import MPCConfig, SemanticMPC
from controllers.mpc.params import Shapes
from semnav_env.semantics import BoundaryKind, load_map, maps_dir
from semnav_env.semantics.loader import derive_world

AGENT = "robot_0"  # scenario 1: H_0_0 -> X_1_0 -> V_1_0 -> ...; N_h = 2 covers V_1_0 at start
CRATE = [(9.0, 3.6), (9.7, 3.6), (9.7, 4.2), (9.0, 4.2)]


@pytest.fixture
def running():
    """Scenario 1 after reset, and a dynamic-coordination MPC that has made its first step."""
    env = semnav_env.parallel_env("scenario1", max_cycles=50)
    obs, _ = env.reset(seed=0)
    mpc = SemanticMPC(coordination="dynamic", config=MPCConfig(shapes=Shapes(precompile=False)))
    mpc.reset(env.world_view)
    actions, tel = mpc.predict(obs, env.world_view)
    assert tel["config_time_s"] is not None  # the first step configures
    obs, *_ = env.step(actions)
    actions, tel = mpc.predict(obs, env.world_view)
    assert tel["config_time_s"] is None  # nothing changed: no reconfiguration
    obs, *_ = env.step(actions)
    return env, mpc, obs


def _next(env, mpc, obs):
    actions, tel = mpc.predict(obs, env.world_view)
    obs, _, _, _, infos = env.step(actions)
    return tel, obs, infos


def test_speed_limit_caps_the_env_and_reaches_the_mpc_set_up(running):
    env, mpc, obs = running
    area = env.world_view.area(AGENT)
    assert mpc.setup(AGENT).horizon_speed[0] == pytest.approx(1.0)
    env.set_area_label(area, speed_limit_mps=0.2)
    tel, obs, infos = _next(env, mpc, obs)
    assert tel["config_time_s"] is not None  # reconfigured at the next control step
    assert mpc.setup(AGENT).horizon_speed[0] == pytest.approx(0.2)
    assert infos[AGENT]["graph_changed"]
    # The env caps v in that area whatever the controller asks for.
    for _ in range(6):
        *_, infos = env.step({a: np.array([0.5, 0.0], np.float32) for a in env.agents})
    assert env.world_view.state(AGENT)[3] <= 0.2 + 1e-9


def test_keep_out_boundary_joins_algorithm_1_and_the_mpc_constraints(running):
    env, mpc, obs = running
    view = env.world_view
    assert "V_1_0" in view.relevant_elements(AGENT, horizon=2).horizon_areas
    assert "zone" not in mpc.setup(AGENT).piece_sources
    env.add_boundary("zone", BoundaryKind.VIRTUAL, CRATE, areas=["V_1_0"], closed=True)
    assert "zone" in [b.name for b in view.relevant_elements(AGENT, horizon=2).boundaries]
    assert "zone" not in env.physics._static  # a rule, not a wall
    tel, obs, _ = _next(env, mpc, obs)
    assert tel["config_time_s"] is not None
    assert "zone" in mpc.setup(AGENT).piece_sources


def test_obstacle_add_move_remove_change_physics_and_mpc_constraints(running):
    env, mpc, obs = running

    def crate_piece():
        su = mpc.setup(AGENT)
        return su.pieces[su.piece_sources.index("crate")] if "crate" in su.piece_sources else None

    n_pieces = len(mpc.setup(AGENT).pieces)
    env.add_boundary("crate", BoundaryKind.OBSTACLE, CRATE, areas=["V_1_0"], closed=True)
    assert "crate" in env.physics._static
    tel, obs, _ = _next(env, mpc, obs)
    assert tel["config_time_s"] is not None
    assert len(mpc.setup(AGENT).pieces) == n_pieces + 1
    before = crate_piece().mean(axis=0)

    moved = [(x + 1.3, y + 1.0) for x, y in CRATE]
    env.move_boundary("crate", moved)
    seg = env.physics.static_segments
    assert np.isclose(seg[:, 0], 10.3).any() and np.isclose(seg[:, 1], 4.6).any()
    tel, obs, _ = _next(env, mpc, obs)
    assert tel["config_time_s"] is not None
    assert crate_piece().mean(axis=0) == pytest.approx(before + np.array([1.3, 1.0]))

    env.remove_boundary("crate")
    assert "crate" not in env.physics._static
    tel, obs, _ = _next(env, mpc, obs)
    assert tel["config_time_s"] is not None
    assert crate_piece() is None and len(mpc.setup(AGENT).pieces) == n_pieces


def test_batched_move_is_one_version_and_equals_a_full_rederivation():
    m = load_map(maps_dir() / "warehouse.ttl")
    calls = []
    m.subscribe(calls.append)
    names = ["W_H_0_0_n", "W_H_0_0_s"]
    moves = {n: [(x, y + 0.05) for x, y in m.world.boundaries[n].vertices] for n in names}
    world = m.move_boundaries(moves)
    assert world.version == 1 and len(calls) == 1
    full, problems = derive_world(m.graph, m.source, world.version)
    assert problems == [] and full == world
    assert m.move_boundaries({}) is world  # nothing to do: no new version
    with pytest.raises(Exception, match="unknown boundary"):
        m.move_boundaries({"nope": [(0, 0), (1, 0), (1, 1)]})
    assert m.version == 1


def _example(name: str):
    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("name", ["runtime_speed_limit", "runtime_keep_out", "runtime_obstacle"])
def test_runtime_examples_run(tmp_path, name):
    data = _example(name).main(["--max-cycles", "40", "--out", str(tmp_path)])
    assert (tmp_path / f"{name}_before.png").exists() and (tmp_path / f"{name}_after.png").exists()
    assert set(data) == {"before", "after"}
