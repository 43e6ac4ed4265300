"""Raw env throughput: semnav (4 agents, random actions, no rendering) beside MPE2 simple_spread.

Prints steps/s of each (one ``step()`` call of the parallel env = one env-step; agent-steps/s =
env-steps/s x agents) and the ratio, for several physics substep counts so the cost of
collision detection between control samples is visible.

Run:
    python benchmarks/bench_env.py                 # default: scenario3, 3000 steps, substeps 10
    python benchmarks/bench_env.py --substeps 10 5 2 --steps 5000
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np


def _run(env, steps: int, seed: int) -> tuple[float, int]:
    """Env-steps/s over ``steps`` random-action steps (resets when all agents are done)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    # Pre-draw actions so the timing is the env's, not the sampler's.
    pool = [
        {a: rng.uniform(spaces[a].low, spaces[a].high).astype(spaces[a].dtype)
         if hasattr(spaces[a], "low") else spaces[a].sample() for a in env.possible_agents}
        for _ in range(256)
    ]
    collisions = 0
    t0 = time.perf_counter()
    for k in range(steps):
        if not env.agents:
            env.reset()
        acts = pool[k % 256]
        *_, infos = env.step({a: acts[a] for a in env.agents})
        collisions += sum(bool(i.get("collisions")) for i in infos.values())
    return steps / (time.perf_counter() - t0), collisions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="scenario3")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--substeps", type=int, nargs="+", default=[10])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    import semnav_env

    print(f"machine: {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}, {platform.system()}")
    try:
        from mpe2 import simple_spread_v3

        mpe = simple_spread_v3.parallel_env(N=3, max_cycles=10**9, continuous_actions=True)
        mpe_sps, _ = _run(mpe, args.steps, args.seed)
        print(f"MPE2 simple_spread_v3 (3 agents):   {mpe_sps:8.0f} env-steps/s "
              f"({3 * mpe_sps:8.0f} agent-steps/s)")
    except ImportError:
        mpe_sps = float("nan")
        print("MPE2 not installed: no baseline")
    for sub in args.substeps:
        env = semnav_env.parallel_env(args.scenario, physics_substeps=sub, max_cycles=400)
        n = len(env.possible_agents)
        sps, coll = _run(env, args.steps, args.seed)
        print(f"semnav {args.scenario} ({n} agents, {sub:2d} substeps): {sps:8.0f} env-steps/s "
              f"({n * sps:8.0f} agent-steps/s), ratio to MPE2 {sps / mpe_sps:5.2f}; "
              f"agent-steps with a contact: {coll / (args.steps * n):.0%}")


if __name__ == "__main__":
    main()
