"""PettingZoo's own test battery and the factories, registry and bad-input errors."""

from __future__ import annotations

import functools
import os
import types

import numpy as np
import pytest
from pettingzoo.test import max_cycles_test, parallel_api_test, parallel_seed_test, render_test

import semnav_env
from semnav_env import EnvConfig, ObservationConfig, RewardWeights

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

SCENARIOS = ("scenario1", "scenario2", "scenario3", "scenario4")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_api(scenario):
    parallel_api_test(semnav_env.parallel_env(scenario), num_cycles=200)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_parallel_seed(scenario):
    parallel_seed_test(functools.partial(semnav_env.parallel_env, scenario), num_cycles=60)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_max_cycles(scenario):
    mod = types.SimpleNamespace(
        parallel_env=functools.partial(semnav_env.parallel_env, scenario),
        env=functools.partial(semnav_env.env, scenario),
    )
    max_cycles_test(mod)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_render(scenario):
    render_test(functools.partial(semnav_env.env, scenario))


def test_aec_api_test():
    from pettingzoo.test import api_test

    api_test(semnav_env.env("scenario3", max_cycles=30), num_cycles=30)


def test_spaces_are_equal_but_one_object_per_agent():
    env = semnav_env.parallel_env("scenario3")
    agents = env.possible_agents
    assert len({id(env.observation_space(a)) for a in agents}) == len(agents)
    assert len({id(env.action_space(a)) for a in agents}) == len(agents)
    assert all(env.observation_space(a) == env.observation_space("robot_0") for a in agents)
    assert env.action_space("robot_0") == env.action_space("robot_3")
    assert env.action_space("robot_0") is env.action_space("robot_0")  # stable per agent
    # Seeding or sampling one agent's space leaves the others' samples alone: robot_1's
    # sequence after seed(1) is the same whatever robot_0's space does in between.
    env.action_space("robot_1").seed(1)
    alone = [env.action_space("robot_1").sample() for _ in range(3)]
    env.action_space("robot_1").seed(1)
    first = env.action_space("robot_1").sample()
    env.action_space("robot_0").seed(2)
    _ = [env.action_space("robot_0").sample() for _ in range(5)]
    rest = [env.action_space("robot_1").sample() for _ in range(2)]
    assert all(np.array_equal(a, b) for a, b in zip(alone, [first, *rest], strict=True))
    assert not np.array_equal(alone[0], alone[1])  # a real sequence, not a constant
    assert env.observation_space("robot_0").shape == (env.observation_layout.size,)
    lo, hi = env.action_space("robot_0").low, env.action_space("robot_0").high
    assert lo.tolist() == [-0.5, -0.5] and hi.tolist() == [0.5, 0.5]


def test_metadata_is_a_class_constant():
    assert semnav_env.SemnavParallelEnv.metadata["name"] == "semnav_v0"
    assert semnav_env.SemnavParallelEnv.metadata["render_fps"] == 4


def test_registered_in_pettingzoo_registry():
    from pettingzoo import make

    env = make("parallel", "semnav_v0", scenario="scenario2", max_cycles=7)
    assert isinstance(env, semnav_env.SemnavParallelEnv) and env.max_cycles == 7


def test_scenario_from_path():
    from semnav_env.semantics import maps_dir

    env = semnav_env.parallel_env(maps_dir() / "scenario1.toml")
    assert env.possible_agents == ["robot_0", "robot_1"]


def test_options_validated():
    with pytest.raises(ValueError, match="collision_mode"):
        semnav_env.parallel_env("scenario1", collision_mode="explode")
    with pytest.raises(ValueError, match="max_cycles"):
        semnav_env.parallel_env("scenario1", max_cycles=0)
    with pytest.raises(ValueError, match="render_mode"):
        semnav_env.parallel_env("scenario1", render_mode="ascii")
    with pytest.raises(ValueError, match="physics_substeps"):
        semnav_env.parallel_env("scenario1", physics_substeps=0)
    with pytest.raises(ValueError, match="n_rays"):
        ObservationConfig(n_rays=-1)
    with pytest.raises(ValueError, match="goal"):
        RewardWeights(goal=float("nan"))
    with pytest.raises(TypeError):
        semnav_env.parallel_env("scenario1", colision_mode="record")  # misspelled option
    with pytest.raises(TypeError):
        EnvConfig("human")  # keyword-only


# -- bad input ----------------------------------------------------------------------------------


def test_unknown_scenario_name():
    with pytest.raises(ValueError, match="scenario_nope"):
        semnav_env.parallel_env("scenario_nope")


def test_step_before_reset():
    env = semnav_env.parallel_env("scenario1")
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.zeros(2) for a in env.possible_agents})


@pytest.fixture
def env():
    e = semnav_env.parallel_env("scenario1")
    e.reset(seed=0)
    return e


def test_wrong_shape(env):
    with pytest.raises(ValueError, match=r"robot_1.*shape"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(3)})
    with pytest.raises(ValueError, match=r"robot_0.*shape"):
        env.step({"robot_0": 0.5, "robot_1": np.zeros(2)})


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite(env, bad):
    with pytest.raises(ValueError, match=r"robot_0.*not finite"):
        env.step({"robot_0": np.array([0.1, bad]), "robot_1": np.zeros(2)})


def test_non_numeric(env):
    with pytest.raises(ValueError, match="robot_0"):
        env.step({"robot_0": ["fast", "left"], "robot_1": np.zeros(2)})


def test_unknown_agent(env):
    with pytest.raises(KeyError, match="robot_9"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2), "robot_9": np.zeros(2)})
    with pytest.raises(KeyError, match="robot_9"):
        env.observation_space("robot_9")


def test_missing_action(env):
    with pytest.raises(KeyError, match="robot_1"):
        env.step({"robot_0": np.zeros(2)})


def test_out_of_bound_actions_are_clipped(env):
    s0 = env.world_view.state("robot_0")
    _, _, _, _, infos = env.step({"robot_0": np.array([5.0, -9.0]), "robot_1": np.zeros(2)})
    assert infos["robot_0"]["action_clipped"] and not infos["robot_1"]["action_clipped"]
    s1 = env.world_view.state("robot_0")
    assert s1[3] == pytest.approx(min(1.0, s0[3] + 0.5 * 0.25))
    turn = np.angle(np.exp(1j * (s1[2] - s0[2])))
    assert turn == pytest.approx(-0.5 * 0.25)


def test_action_for_finished_agent():
    env = semnav_env.parallel_env("scenario1", collision_mode="terminate")
    env.reset(seed=0)
    # Drive robot_0 into the wall beside it until it terminates on the collision.
    for _ in range(200):
        _, _, term, _, _ = env.step({"robot_0": np.array([0.5, 0.5]), "robot_1": np.zeros(2)})
        if term.get("robot_0"):
            break
    assert "robot_0" not in env.agents
    with pytest.raises(KeyError, match=r"robot_0.*finished"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2)})
