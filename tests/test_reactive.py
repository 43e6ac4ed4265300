"""The reactive baselines (navground's ORCA and HRVO) as semnav policies."""

from __future__ import annotations

import sys

import numpy as np
import pytest

import semnav_env
from controllers.policy import Policy
from controllers.reactive import (
    REACTIVE_CONFIGURATIONS,
    ReactivePolicy,
    interface_waypoint,
    lane_waypoint,
    make_reactive_policy,
)
from semnav_bench.rollout import run_episode


class _Recording:
    """Wraps a policy and keeps every action it returns (the env clips silently)."""

    def __init__(self, policy: ReactivePolicy) -> None:
        self.policy = policy
        self.actions: list[np.ndarray] = []
        self.telemetry: list[dict] = []

    def reset(self, view) -> None:
        self.policy.reset(view)

    def predict(self, observations, view):
        actions, telemetry = self.policy.predict(observations, view)
        assert set(actions) == set(observations)
        self.actions.extend(actions.values())
        self.telemetry.append(telemetry)
        return actions, telemetry


def _run(name: str, scenario: str, seed: int, policy=None):
    env = semnav_env.parallel_env(scenario)
    policy = policy if policy is not None else make_reactive_policy(name)
    return run_episode(env, policy, seed=seed, scenario=scenario, configuration=name)


def test_policy_protocol_and_factory():
    for name, behavior in REACTIVE_CONFIGURATIONS.items():
        policy = make_reactive_policy(name)
        assert isinstance(policy, Policy)
        assert policy.behavior == behavior
    assert make_reactive_policy("ORCA").behavior == "ORCA"
    with pytest.raises(ValueError, match="unknown reactive configuration"):
        make_reactive_policy("rvo")
    with pytest.raises(ValueError, match="behavior must be one of"):
        ReactivePolicy("SocialForce")


def test_waypoints_stay_clear_of_the_interface_ends():
    p0, p1 = np.array([9.0, 7.0]), np.array([9.0, 9.0])
    # Beside the opening (level with the wall): the clipped point, not the wall's corner.
    assert interface_waypoint(np.array([5.0, 3.0]), p0, p1, 0.4).tolist() == [9.0, 7.4]
    assert interface_waypoint(np.array([5.0, 8.2]), p0, p1, 0.4).tolist() == [9.0, 8.2]
    # Too short to clip: the midpoint.
    short = np.array([9.0, 7.6])
    assert interface_waypoint(np.array([0.0, 0.0]), p0, short, 0.4).tolist() == [9.0, 7.3]
    # Crossing eastwards, the right-hand end is the southern one.
    assert lane_waypoint(p0, p1, np.array([1.0, 0.0]), 0.6).tolist() == pytest.approx([9, 7.6])
    assert lane_waypoint(p0, p1, np.array([-1.0, 0.0]), 0.6).tolist() == pytest.approx([9, 8.4])


def test_missing_navground_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "navground.core", None)
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    with pytest.raises(ImportError, match=r"semnav\[baselines\]"):
        ReactivePolicy("ORCA").reset(env.world_view)


@pytest.mark.parametrize("name", ["orca", "hrvo"])
def test_scenario1_completes_within_bounds(name):
    pytest.importorskip("navground.core")
    recording = _Recording(make_reactive_policy(name))
    record = _run(name, "scenario1", 0, recording)
    assert record.completed, record.completion_step
    assert record.collisions == []
    actions = np.stack(recording.actions)
    assert actions.dtype == np.float32
    assert np.all(np.isfinite(actions))
    assert np.all(actions >= np.array([-0.5, -0.5], np.float32))
    assert np.all(actions <= np.array([0.5, 0.5], np.float32))
    # The benchmark reads the per-step compute time from "solve_time_s".
    assert len(record.solve_time_max_s) == record.steps
    first = recording.telemetry[0]
    assert set(first["solve_time_s"]) == set(first["status"]) == {"robot_0", "robot_1"}


@pytest.mark.parametrize("name", ["orca", "hrvo"])
def test_seeded_runs_are_identical(name):
    pytest.importorskip("navground.core")
    a, b = _run(name, "scenario1", 3), _run(name, "scenario1", 3)
    assert a.trajectories == b.trajectories
    assert a.completion_step == b.completion_step
    assert a.steps == b.steps


@pytest.mark.slow
@pytest.mark.parametrize("name", ["orca", "hrvo"])
def test_scenario3_completes_without_contact(name):
    pytest.importorskip("navground.core")
    for seed in range(5):
        record = _run(name, "scenario3", seed)
        assert record.completed, (seed, record.completion_step)
        assert record.collisions == [], (seed, record.collisions[:3])
