"""Plug in a stable-baselines3 model: train PPO briefly with parameter sharing, then evaluate it
through the same loop as the MPC.

    python examples/sb3_policy.py --timesteps 2000
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import semnav_env
from controllers import SB3Policy
from semnav_bench.metrics import summarise_episode
from semnav_bench.rollout import run_episode


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="scenario1")
    parser.add_argument("--timesteps", type=int, default=2000, help="PPO training steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=100)
    args = parser.parse_args(argv)

    import supersuit as ss
    import torch
    from stable_baselines3 import PPO

    from training.navigation import sb3_vec_env

    torch.set_num_threads(1)
    train_env = semnav_env.parallel_env(args.scenario, max_cycles=args.max_cycles)
    # Agents leave the env when done; black_death keeps the vector env's width fixed.
    vec = ss.pettingzoo_env_to_vec_env_v1(ss.black_death_v3(train_env))
    # sb3_vec_env: SuperSuit's vector env as an SB3 VecEnv that takes PPO(seed=...).
    vec = sb3_vec_env(ss.concat_vec_envs_v1(vec, 1, num_cpus=0))
    model = PPO("MlpPolicy", vec, n_steps=256, batch_size=64, verbose=0, seed=args.seed)
    model.learn(total_timesteps=args.timesteps)
    vec.close()

    env = semnav_env.parallel_env(args.scenario, max_cycles=args.max_cycles)
    record = run_episode(
        env, SB3Policy(model), seed=args.seed, scenario=args.scenario, configuration="ppo"
    )
    summary = summarise_episode(record)
    for key, value in summary.items():
        print(f"{key:>28}: {value}")
    return summary


if __name__ == "__main__":
    main()
