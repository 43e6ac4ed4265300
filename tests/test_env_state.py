"""PettingZoo's global state (``state()``, ``state_space``), reset options and copies (issue 17)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from pettingzoo.test import state_test

import semnav_env
from semnav_env.env import STATE_FIELDS

SCENARIOS = ("scenario1", "scenario2", "scenario3", "scenario4")


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_pettingzoo_state_test(scenario):
    # AEC (with its wrappers) and parallel envs, PettingZoo's own checks.
    state_test(
        semnav_env.env(scenario, max_cycles=60), semnav_env.parallel_env(scenario), num_cycles=60
    )


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_state_space_shape_bounds_and_padding(scenario):
    env = semnav_env.parallel_env(scenario, max_cycles=400)
    n, k = len(env.possible_agents), len(STATE_FIELDS)
    assert env.state_space.shape == (n * k + 1,)
    assert env.state_space.dtype == np.float32
    assert np.isfinite(env.state_space.low).all() and np.isfinite(env.state_space.high).all()
    assert (env.state_space.low < env.state_space.high).all()
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    finished_seen = False
    while env.agents:
        s = env.state()
        assert s.shape == env.state_space.shape and env.state_space.contains(s)
        rows = s[:-1].reshape(n, k)
        for i, a in enumerate(env.possible_agents):
            if a in env.agents:
                x, y, th, v = env.world_view.state(a)
                assert rows[i, 0] == 1.0
                assert rows[i, 1:6] == pytest.approx([x, y, np.cos(th), np.sin(th), v], abs=1e-5)
                assert rows[i, 6] == pytest.approx(
                    env.world_view.mode(a) / (len(env.world_view.route(a)) - 1)
                )
            else:
                finished_seen = True
                assert not rows[i].any()  # a finished robot's row is padding
        assert s[-1] == pytest.approx(env.step_count / env.max_cycles)
        env.step({a: np.array([0.5, rng.uniform(-0.2, 0.2)], np.float32) for a in env.agents})
    assert finished_seen or env.step_count == env.max_cycles
    assert not env.state()[:-1].any()  # everyone finished: all rows padding


def test_state_through_aec_wrappers_is_the_parallel_one():
    aec = semnav_env.env("scenario3")
    aec.reset(seed=1)
    par = semnav_env.parallel_env("scenario3")
    par.reset(seed=1)
    assert aec.state_space == par.state_space
    assert np.array_equal(aec.state(), par.state())


def test_state_before_reset_is_an_error():
    with pytest.raises(RuntimeError, match="reset"):
        semnav_env.parallel_env("scenario1").state()


def test_world_view_keeps_the_per_agent_state():
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    assert env.world_view.state("robot_0").shape == (4,)
    assert np.array_equal(env.world_view.global_state(), env.state())


def test_reset_start_poses_option():
    env = semnav_env.parallel_env("scenario3")
    first = env.world_view.world.areas[env.world_view.route("robot_1")[0]].polygon
    cx, cy = np.mean(np.array(first), axis=0).tolist()  # inside: the areas are convex
    env.reset(seed=0, options={"start_poses": {"robot_1": (cx, cy, 0.5)}})
    assert env.world_view.state("robot_1").tolist() == [cx, cy, 0.5, 0.0]
    # The others are sampled clear of it (two footprint radii apart at least).
    for a in env.possible_agents:
        if a != "robot_1":
            assert np.hypot(*(env.world_view.state(a)[:2] - (cx, cy))) >= 0.6


def test_reset_options_are_validated():
    env = semnav_env.parallel_env("scenario1")
    with pytest.warns(UserWarning, match=r"unknown reset option\(s\) \['start_pose'\]"):
        env.reset(seed=0, options={"start_pose": {}})  # misspelt: said, not silently dropped
    with pytest.raises(KeyError, match="robot_9"):
        env.reset(seed=0, options={"start_poses": {"robot_9": (1.0, 1.0, 0.0)}})
    with pytest.raises(ValueError, match="3 finite floats"):
        env.reset(seed=0, options={"start_poses": {"robot_0": (1.0, float("nan"), 0.0)}})
    with pytest.raises(ValueError, match="first area"):
        env.reset(seed=0, options={"start_poses": {"robot_0": (-50.0, -50.0, 0.0)}})
    env.reset(seed=0, options={})  # empty options are fine
    env.reset(seed=0, options=None)


def test_deepcopy_fresh_env_or_clear_error():
    env = semnav_env.parallel_env("scenario2", max_cycles=40)
    twin = copy.deepcopy(env)
    assert twin is not env and twin.config == env.config
    a, _ = env.reset(seed=5)
    b, _ = twin.reset(seed=5)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    with pytest.raises(TypeError, match="deepcopy"):
        copy.deepcopy(env)
