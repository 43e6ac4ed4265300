"""SuperSuit wraps the env into a vector env and stable-baselines3 PPO trains on it."""

from __future__ import annotations

import numpy as np
import pytest

import semnav_env


def test_supersuit_vec_env_and_ppo_learn_a_few_hundred_steps():
    # Imported here, not at module level: pytest's doctest collection probes every module
    # global for ``__wrapped__``, and supersuit's module ``__getattr__`` raises ImportError.
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3")
    env = semnav_env.parallel_env("scenario1", max_cycles=64)
    # Finished agents leave env.agents; SuperSuit's vector env needs a fixed agent set.
    env = ss.black_death_v3(env)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, 2, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == 4  # 2 copies x 2 agents
    # No seed= here: SB3 would call ConcatVecEnv.seed, which SuperSuit 3.11 does not have.
    model = sb3.PPO(
        "MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, device="cpu", verbose=0
    )
    model.learn(total_timesteps=512)
    obs = venv.reset()
    actions, _ = model.predict(obs, deterministic=True)
    assert actions.shape == (4, 2) and np.isfinite(actions).all()
    venv.close()
