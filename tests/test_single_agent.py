"""The Gymnasium single-agent view: API checks, the others' policy, seeding, PPO."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import semnav_env
from semnav_env.single_agent import Brake, SingleAgentEnv


def _rollout(env: SingleAgentEnv, seed: int, steps: int) -> list:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(7)
    out = [obs]
    for _ in range(steps):
        act = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        obs, rew, term, trunc, info = env.step(act)
        out.append((obs, rew, term, trunc, info["collisions"], info["mode"]))
        if term or trunc:
            break
    return out


def test_passes_gymnasium_env_checker():
    env = semnav_env.single_agent_env("scenario3", agent="robot_2", max_cycles=40)
    check_env(env, skip_render_check=True)
    assert env.observation_space is env.parallel.observation_space("robot_2")
    assert env.action_space is env.parallel.action_space("robot_2")


def test_default_agent_and_unknown_agent():
    assert semnav_env.single_agent_env("scenario1").agent == "robot_0"
    with pytest.raises(KeyError, match="robot_9"):
        semnav_env.single_agent_env("scenario1", agent="robot_9")
    with pytest.raises(TypeError):
        semnav_env.single_agent_env("scenario1", others=3)


def test_seeded_reset_reproduces_bit_for_bit():
    a = semnav_env.single_agent_env("scenario3", agent="robot_1", max_cycles=60)
    b = semnav_env.single_agent_env("scenario3", agent="robot_1", max_cycles=60)
    first = _rollout(a, 3, 60)
    _rollout(a, 5, 20)  # a used env: nothing of this episode may leak into the next
    again = _rollout(a, 3, 60)
    fresh = _rollout(b, 3, 60)
    for run in (again, fresh):
        assert len(run) == len(first)
        assert first[0].tobytes() == run[0].tobytes()
        for x, y in zip(first[1:], run[1:], strict=True):
            assert x[0].tobytes() == y[0].tobytes()
            assert x[1:] == y[1:]


def test_braking_others_stay_put_and_learning_agent_moves():
    env = semnav_env.single_agent_env("scenario3", agent="robot_0", max_cycles=20)
    env.reset(seed=0)
    view = env.world_view
    start = view.states()
    for _ in range(8):
        env.step(np.array([0.5, 0.0], np.float32))
    now = view.states()
    assert np.linalg.norm(now["robot_0"][:2] - start["robot_0"][:2]) > 0.5
    for a in ("robot_1", "robot_2", "robot_3"):
        assert np.array_equal(now[a][:2], start[a][:2])  # v = 0 and a = a_min: at rest


def test_others_follow_a_policy_or_a_callable():
    class Forward:
        def __init__(self) -> None:
            self.resets = 0
            self.seen: set[str] = set()

        def reset(self, view) -> None:
            self.resets += 1

        def predict(self, observations, view):
            self.seen |= set(observations)
            return {a: np.array([0.5, 0.0], np.float32) for a in observations}, {}

    pol = Forward()
    env = semnav_env.single_agent_env("scenario3", agent="robot_3", others=pol, max_cycles=10)
    env.reset(seed=1)
    start = env.world_view.state("robot_0")
    for _ in range(4):
        env.step(Brake().predict({"robot_3": None}, env.world_view)[0]["robot_3"])
    assert pol.resets == 1 and pol.seen == {"robot_0", "robot_1", "robot_2"}
    assert env.world_view.state("robot_0")[3] > 0.0  # driven forward
    assert np.linalg.norm(env.world_view.state("robot_0")[:2] - start[:2]) > 0.1

    calls = []

    def spin(observations):
        calls.append(sorted(observations))
        return {a: [0.0, 0.5] for a in observations}

    env = semnav_env.single_agent_env("scenario1", others=spin, max_cycles=10)
    env.reset(seed=0)
    theta0 = env.world_view.state("robot_1")[2]
    env.step(np.zeros(2, np.float32))
    assert calls == [["robot_1"]]
    assert env.world_view.state("robot_1")[2] == pytest.approx(theta0 + 0.125)


def test_reward_termination_and_truncation_are_the_agents():
    env = semnav_env.single_agent_env("scenario1", agent="robot_1", max_cycles=3)
    obs, info = env.reset(seed=2)
    assert env.observation_space.contains(obs) and info["mode"] == 0
    for k in range(3):
        obs, rew, term, trunc, info = env.step(np.array([0.2, 0.1], np.float32))
        assert isinstance(rew, float) and not term
        expected = env.parallel.config.reward_weights.combine(info["reward_terms"])
        assert rew == pytest.approx(expected)
        assert trunc == (k == 2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))


def test_ppo_learns_a_few_hundred_steps():
    sb3 = pytest.importorskip("stable_baselines3")
    env = semnav_env.single_agent_env("scenario1", max_cycles=64)
    model = sb3.PPO(
        "MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0
    )
    model.learn(total_timesteps=384)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.isfinite(action).all()
    env.close()
