"""Run one scenario with each coordination configuration of the semantic MPC and compare.

python examples/run_configurations.py --scenario scenario2 --seed 0
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import semnav_env
from controllers import SemanticMPC
from semnav_bench.metrics import summarise_episode
from semnav_bench.rollout import run_episode

CONFIGURATIONS = ("never", "always", "dynamic", "distance")


def main(argv: Sequence[str] | None = None) -> dict[str, dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="scenario2")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=None, help="shorter episodes")
    parser.add_argument("--configurations", nargs="+", default=list(CONFIGURATIONS))
    args = parser.parse_args(argv)

    summaries = {}
    for coordination in args.configurations:
        env = semnav_env.parallel_env(args.scenario, max_cycles=args.max_cycles)
        record = run_episode(
            env,
            SemanticMPC(coordination=coordination),
            seed=args.seed,
            scenario=args.scenario,
            configuration=coordination,
        )
        env.close()
        summaries[coordination] = summarise_episode(record)
    keys = (
        "completed agents",
        "task time [steps]",
        "collisions (contacts)",
        "T_mpc median [ms]",
        "sets (avg count / size)",
    )
    print(f"{'configuration':>14} | " + " | ".join(keys))
    for coordination, s in summaries.items():
        print(f"{coordination:>14} | " + " | ".join(str(s[k]) for k in keys))
    return summaries


if __name__ == "__main__":
    main()
