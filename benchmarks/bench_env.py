"""Raw env throughput: semnav (4 agents, random actions, no rendering) beside MPE2 simple_spread.

Prints steps/s of each (one ``step()`` call of the parallel env = one env-step; agent-steps/s =
env-steps/s x agents) and the ratio, for several physics substep counts so the cost of
collision detection between control samples is visible.

Run:
    python benchmarks/bench_env.py                 # default: scenario3, 3000 steps, substeps 10
    python benchmarks/bench_env.py --substeps 10 5 2 --steps 5000
    python benchmarks/bench_env.py --substeps 10 5 1 --repeat 3   # a range on a busy machine

On a shared machine absolute steps/s move with the load; the ratio to MPE2, measured in the same
run and repeat, is the robust figure.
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
    parser.add_argument("--repeat", type=int, default=1, help="runs of every configuration")
    args = parser.parse_args()

    import semnav_env

    print(f"machine: {platform.processor() or platform.machine()}, python "
          f"{platform.python_version()}, {platform.system()}")
    ratios: dict[int, list[tuple[float, float]]] = {sub: [] for sub in args.substeps}
    for rep in range(args.repeat):
        if args.repeat > 1:
            print(f"-- run {rep + 1}/{args.repeat}")
        mpe_sps = _run_mpe(args)
        for sub in args.substeps:
            env = semnav_env.parallel_env(args.scenario, physics_substeps=sub, max_cycles=400)
            n = len(env.possible_agents)
            sps, coll = _run(env, args.steps, args.seed)
            ratios[sub].append((sps, sps / mpe_sps))
            print(f"semnav {args.scenario} ({n} agents, {sub:2d} substeps): {sps:8.0f} "
                  f"env-steps/s ({n * sps:8.0f} agent-steps/s), ratio to MPE2 "
                  f"{sps / mpe_sps:5.2f}; agent-steps with a contact: "
                  f"{coll / (args.steps * n):.0%}")
    if args.repeat > 1:
        for sub, rs in ratios.items():
            sps, ratio = zip(*rs, strict=True)
            print(f"substeps {sub:2d}: env-steps/s {min(sps):.0f}..{max(sps):.0f}, "
                  f"ratio to MPE2 {min(ratio):.2f}..{max(ratio):.2f}")


def _run_mpe(args: argparse.Namespace) -> float:
    """MPE2 simple_spread (3 agents, continuous actions) env-steps/s, NaN if not installed."""
    try:
        from mpe2 import simple_spread_v3
    except ImportError:
        print("MPE2 not installed: no baseline")
        return float("nan")
    mpe = simple_spread_v3.parallel_env(N=3, max_cycles=10**9, continuous_actions=True)
    mpe_sps, _ = _run(mpe, args.steps, args.seed)
    print(f"MPE2 simple_spread_v3 (3 agents):   {mpe_sps:8.0f} env-steps/s "
          f"({3 * mpe_sps:8.0f} agent-steps/s)")
    return mpe_sps


if __name__ == "__main__":
    main()
