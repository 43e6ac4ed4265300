"""Raw env throughput: semnav beside MPE2 ``simple_spread_v4`` and VMAS ``navigation``.

All three run the same number of agents (default 4, semnav's scenario 3) with random actions
drawn in advance and no rendering, on the CPU, one process. The figure is **agent-steps/s**:
env-steps/s x agents x batch (VMAS steps ``batch`` worlds in one call; MPE2 and semnav step one).

* semnav: ``parallel_env(scenario, physics_substeps=S)``, 16 rays, contacts at every substep.
* MPE2 ``simple_spread_v4`` (the installed ``mpe2``; ``N`` = the agent count, continuous actions).
* VMAS ``navigation`` (``vmas.make_env``, ``n_agents`` = the agent count, 12 lidar rays,
  collisions on) at ``--vmas-batch`` sizes (default 1 and 64), torch on the CPU with
  ``--torch-threads`` threads (default 1: the one core semnav and MPE2 use).

A requested baseline that is not installed is an error (exit status 2) naming the package to
install; ``--baselines`` chooses which ones run.

Run::

    python benchmarks/bench_env.py                          # scenario3, 3 s per measurement
    python benchmarks/bench_env.py --repeat 3               # a range on a busy machine
    python benchmarks/bench_env.py --substeps 10 5 1 --baselines mpe2

On a shared machine absolute steps/s move with the load; the ratios, measured in the same run
and repeat, are the robust figures.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

BASELINES = ("mpe2", "vmas")
INSTALL = {
    "mpe2": "pip install mpe2  (or pip install -e '.[test]')",
    "vmas": "pip install vmas  (needs torch; install the CPU build first)",
}


class MissingBaseline(RuntimeError):
    """A baseline env the benchmark was asked to compare against is not installed."""


@dataclass(frozen=True)
class Result:
    """One throughput measurement."""

    env: str
    agents: int
    batch: int
    env_steps_per_s: float  # step() calls per second

    @property
    def agent_steps_per_s(self) -> float:
        return self.env_steps_per_s * self.agents * self.batch


def _timed(step: Callable[[int], None], seconds: float, warmup: int = 20) -> float:
    """Calls per second of ``step(k)`` over at least ``seconds`` (after ``warmup`` calls)."""
    for k in range(warmup):
        step(k)
    n, t0 = 0, time.perf_counter()
    while True:
        for _ in range(50):  # check the clock every 50 calls, not every call
            step(n)
            n += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds:
            return n / elapsed


def _pettingzoo(env, seconds: float, seed: int) -> float:
    """Env-steps/s of a PettingZoo ParallelEnv under random actions (reset when all are done)."""
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    space = {a: env.action_space(a) for a in env.possible_agents}
    pool = [
        {
            a: rng.uniform(space[a].low, space[a].high).astype(space[a].dtype)
            for a in env.possible_agents
        }
        for _ in range(256)
    ]

    def step(k: int) -> None:
        if not env.agents:
            env.reset()
        acts = pool[k % 256]
        env.step({a: acts[a] for a in env.agents})

    return _timed(step, seconds)


def bench_semnav(scenario: str, substeps: int, seconds: float, seed: int) -> Result:
    import semnav_env

    env = semnav_env.parallel_env(scenario, physics_substeps=substeps, max_cycles=400)
    sps = _pettingzoo(env, seconds, seed)
    return Result(f"semnav {scenario} ({substeps} substeps)", len(env.possible_agents), 1, sps)


def bench_mpe2(agents: int, seconds: float, seed: int) -> Result:
    try:
        from mpe2 import simple_spread_v4
    except ImportError as err:
        raise MissingBaseline(
            f"baseline mpe2 (simple_spread_v4) is not installed: {INSTALL['mpe2']}"
        ) from err
    env = simple_spread_v4.parallel_env(N=agents, max_cycles=10**9, continuous_actions=True)
    return Result("MPE2 simple_spread_v4", agents, 1, _pettingzoo(env, seconds, seed))


def bench_vmas(agents: int, batch: int, seconds: float, seed: int) -> Result:
    try:
        import torch
        import vmas
    except ImportError as err:
        raise MissingBaseline(
            f"baseline vmas (navigation) is not installed: {INSTALL['vmas']}"
        ) from err
    env = vmas.make_env(
        "navigation",
        num_envs=batch,
        device="cpu",
        continuous_actions=True,
        seed=seed,
        n_agents=agents,
    )
    env.reset()
    gen = torch.Generator().manual_seed(seed)
    pool = [[torch.rand(batch, 2, generator=gen) * 2 - 1 for _ in range(agents)] for _ in range(64)]

    def step(k: int) -> None:
        _obs, _rew, dones, _info = env.step(pool[k % 64])
        if bool(dones.any()):  # worlds whose agents all arrived start over
            for i in torch.nonzero(dones).flatten().tolist():
                env.reset_at(i)

    return Result("VMAS navigation", agents, batch, _timed(step, seconds))


def run(argv: Sequence[str] | None = None) -> list[list[Result]]:
    """Parse ``argv``, run every measurement ``--repeat`` times, print the table of each repeat
    and the ranges; returns the results by repeat.

    Raises:
        MissingBaseline: a baseline of ``--baselines`` is not installed (before any timing).
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="scenario3")
    p.add_argument("--substeps", type=int, nargs="+", default=[10])
    p.add_argument("--baselines", nargs="*", default=list(BASELINES), choices=BASELINES)
    p.add_argument("--vmas-batch", type=int, nargs="+", default=[1, 64])
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument("--seconds", type=float, default=3.0, help="per measurement")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=1, help="runs of every measurement")
    args = p.parse_args(argv)

    import semnav_env

    agents = len(semnav_env.parallel_env(args.scenario).possible_agents)
    # Check every requested baseline up front: a missing one fails before minutes of timing.
    for name in args.baselines:
        try:
            __import__({"mpe2": "mpe2", "vmas": "vmas"}[name])
        except ImportError as err:
            raise MissingBaseline(f"baseline {name} is not installed: {INSTALL[name]}") from err
    if "vmas" in args.baselines:
        import torch

        torch.set_num_threads(args.torch_threads)
    load = "/".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"load {load}, Python {platform.python_version()}, {platform.system()}; {agents} agents; "
        f"{args.seconds:g} s per measurement"
        + (f"; torch threads {args.torch_threads}" if "vmas" in args.baselines else "")
    )
    runs: list[list[Result]] = []
    for rep in range(args.repeat):
        results = [bench_semnav(args.scenario, s, args.seconds, args.seed) for s in args.substeps]
        if "mpe2" in args.baselines:
            results.append(bench_mpe2(agents, args.seconds, args.seed))
        if "vmas" in args.baselines:
            results += [bench_vmas(agents, b, args.seconds, args.seed) for b in args.vmas_batch]
        print(f"\n-- run {rep + 1}/{args.repeat}" if args.repeat > 1 else "")
        print(table(results))
        runs.append(results)
    if args.repeat > 1:
        print("\nranges over the runs (agent-steps/s; semnav ratio = first semnav row / row):")
        for k, r in enumerate(runs[0]):
            values = [run[k].agent_steps_per_s for run in runs]
            ratios = [run[0].agent_steps_per_s / run[k].agent_steps_per_s for run in runs]
            print(
                f"  {_label(r)}: {min(values):,.0f}..{max(values):,.0f}; "
                f"semnav ratio {min(ratios):.2f}..{max(ratios):.2f}"
            )
    return runs


def _label(r: Result) -> str:
    return r.env + (f", batch {r.batch}" if r.env.startswith("VMAS") else "")


def table(results: Sequence[Result]) -> str:
    """Markdown table; the ratio column is the first (semnav) row's agent-steps/s over each."""
    ref = results[0].agent_steps_per_s
    rows = [
        "| env | agents | batch | env-steps/s | agent-steps/s | semnav / this |",
        "|---|---|---|---|---|---|",
    ]
    rows += [
        f"| {r.env} | {r.agents} | {r.batch} | {r.env_steps_per_s:,.0f} | "
        f"{r.agent_steps_per_s:,.0f} | {ref / r.agent_steps_per_s:.2f} |"
        for r in results
    ]
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        run(argv)
    except MissingBaseline as err:
        print(f"bench_env: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
