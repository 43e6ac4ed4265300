"""The RL navigation baseline: shipped PPO model, determinism, features, bench, smoke training."""

from __future__ import annotations

import numpy as np
import pytest

import semnav_env

pytest.importorskip("stable_baselines3")
pytest.importorskip("supersuit")

from controllers.policy import Policy
from controllers.rl_navigation import (
    DEFAULT_MODEL,
    feature_size,
    make_rl_policy,
    nav_features,
)


def test_features_have_the_trained_size_and_are_finite():
    env = semnav_env.parallel_env("scenario3")
    obs, _ = env.reset(seed=0)
    batch = np.stack(list(obs.values()))
    f = nav_features(batch)
    assert f.shape == (4, feature_size()) and np.isfinite(f).all()
    assert np.isfinite(nav_features(np.zeros_like(batch[0]))).all()  # black_death rows


def test_shipped_model_is_small_loads_and_acts_deterministically():
    assert DEFAULT_MODEL.exists() and DEFAULT_MODEL.stat().st_size < 1_000_000

    def rollout() -> np.ndarray:
        env = semnav_env.parallel_env("scenario1", max_cycles=30)
        obs, _ = env.reset(seed=5)
        policy = make_rl_policy()
        assert isinstance(policy, Policy)
        policy.reset(env.world_view)
        acts = []
        while env.agents:
            actions, _ = policy.predict(obs, env.world_view)
            assert set(actions) == set(env.agents)
            acts.append(np.concatenate([actions[a] for a in sorted(actions)]))
            obs, *_ = env.step(actions)
        return np.array(acts)

    a, b = rollout(), rollout()
    assert a.shape[0] > 0 and np.array_equal(a, b)
    assert (np.abs(a) <= 0.5 + 1e-6).all()


def test_bench_accepts_rl_configuration():
    from semnav_bench import sweep
    from semnav_bench.rollout import run_episode

    policy = sweep.make_policy("rl")
    env = semnav_env.parallel_env("scenario1", max_cycles=5)
    rec = run_episode(env, policy, seed=0, scenario="scenario1", configuration="rl")
    assert rec.steps == 5


def test_rl_policy_runs_through_the_bench_loop():
    from semnav_bench.rollout import run_episode

    env = semnav_env.parallel_env("scenario2", max_cycles=10)
    rec = run_episode(env, make_rl_policy(), seed=1, scenario="scenario2", configuration="rl")
    assert rec.steps == 10 and rec.solve_time_max_s == []


def test_smoke_training_of_a_few_hundred_steps(tmp_path):
    from training.navigation import train

    out = train(
        steps=256,
        seed=0,
        output=tmp_path / "nav.zip",
        results=tmp_path,
        eval_every=256,
        eval_runs=1,
        smoke=True,
    )
    # SB3's own tools ran alongside: logger CSV, checkpoints, EvalCallback's evaluations.
    progress = (tmp_path / "sb3" / "rl_navigation" / "progress.csv").read_text()
    assert "eval/completion" in progress and "eval/mean_reward" in progress
    assert list((tmp_path / "checkpoints").glob("rl_navigation_*_steps.zip"))
    assert (tmp_path / "eval" / "rl_navigation" / "evaluations.npz").is_file()
    policy = make_rl_policy(out)
    env = semnav_env.parallel_env("scenario1", max_cycles=3)
    obs, _ = env.reset(seed=0)
    policy.reset(env.world_view)
    actions, _ = policy.predict(obs, env.world_view)
    assert set(actions) == set(env.agents)
