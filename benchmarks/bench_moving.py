"""Per-step cost with moving obstacles, old tree against new, interleaved (issue 18, item 4).

``python benchmarks/bench_moving.py --trees OLD NEW [--rounds 3] [--loops env plain mpc]``
runs, in alternating subprocesses with ``PYTHONPATH=<tree>``, these loops and prints each
tree's median per-step time, and the median and range of the per-round ratios new/old (the two
runs of a round are back to back, so they share the machine's load):

* ``env``: scenario 1 with a cart looping through its first hall, zero actions (the env alone);
* ``plain``: scenario 3 (four robots, no moving obstacle), seeded random actions: the env's
  throughput;
* ``mpc``: one robot up a warehouse corridor with a cart coming head-on, the semantic MPC in
  closed loop (``predict`` plus ``step``) -- what a controller pays per step.

Timings are wall clock on whatever machine runs it; compare the ratio, not the figures.
``plain`` times ``--repeat`` blocks of ``--steps`` steps in each run and keeps the fastest
(the block least disturbed by other processes), by wall clock and by the process's CPU time
(``plain_cpu_step_s``: on a shared machine it leaves out the time the process was not running).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BOX = ((-0.25, -0.25), (0.25, -0.25), (0.25, 0.25), (-0.25, 0.25))


LOOPS = ("env", "plain", "mpc")


def _child(steps: int, loops: tuple[str, ...] = LOOPS, repeat: int = 1) -> dict[str, float]:
    out: dict[str, float] = {}
    if "env" in loops:
        out["env_step_s"] = _env_loop(steps)
    if "plain" in loops:
        out["plain_step_s"], out["plain_cpu_step_s"] = _plain_loop(steps, repeat)
    if "mpc" in loops:
        out.update(_mpc_loop())
    return out


def _env_loop(steps: int) -> float:
    import numpy as np

    import semnav_env

    env = semnav_env.parallel_env("scenario1", max_cycles=10_000)
    env.add_moving_obstacle("cart", BOX, [(4.0, 1.0), (8.0, 1.0)], 0.8, areas=["H_0_0"])
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    for _ in range(20):  # warm-up (numba, caches)
        env.step(zero)
    t0 = time.perf_counter()
    for _ in range(steps):
        env.step(zero)
    return (time.perf_counter() - t0) / steps


def _plain_loop(steps: int, repeat: int) -> tuple[float, float]:
    import numpy as np

    import semnav_env

    env = semnav_env.parallel_env("scenario3", max_cycles=10_000)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = [
        {a: rng.uniform(-0.5, 0.5, 2).astype(np.float32) for a in env.agents}
        for _ in range(20 + repeat * steps)
    ]

    def plain(k: int) -> None:
        if not env.agents:  # everyone finished: a new episode, as a training loop would
            env.reset(seed=k)
        live = env.agents
        env.step({a: u for a, u in acts[k].items() if a in live})

    for k in range(20):
        plain(k)
    best, best_cpu = math.inf, math.inf
    for r in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(steps):
            plain(20 + r * steps + k)
        best = min(best, (time.perf_counter() - t0) / steps)
        best_cpu = min(best_cpu, (time.process_time() - c0) / steps)
    return best, best_cpu


def _mpc_loop() -> dict[str, float]:
    import semnav_env
    from controllers import SemanticMPC
    from semnav_env.semantics import maps_dir

    with tempfile.TemporaryDirectory() as tmp:
        toml = Path(tmp) / "one.toml"
        toml.write_text(
            f'name = "one"\nmap = "{(maps_dir() / "warehouse.ttl").as_posix()}"\n'
            'max_cycles = 120\n[[agents]]\nname = "robot_0"\n'
            'route = ["H_0_0", "X_1_0", "V_1_0", "X_1_1"]\n',
            encoding="utf-8",
        )
        env = semnav_env.parallel_env(str(toml))
        env.add_moving_obstacle(
            "cart", BOX, [(9.4, 6.5), (9.4, 2.5)], 0.3, areas=["X_1_0", "V_1_0"]
        )
        obs, _ = env.reset(seed=0)
        mpc = SemanticMPC(coordination="never")
        mpc.reset(env.world_view)
        times = []
        while env.agents:
            t0 = time.perf_counter()
            actions, _ = mpc.predict(obs, env.world_view)
            obs, *_ = env.step(actions)
            times.append(time.perf_counter() - t0)
    # The first steps compile the solvers: left out.
    return {"mpc_step_s": statistics.median(times[5:]), "mpc_steps": len(times)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trees", nargs=2, metavar=("OLD", "NEW"), type=Path)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--loops", nargs="+", choices=LOOPS, default=list(LOOPS))
    parser.add_argument("--repeat", type=int, default=1, help="plain: blocks per run (fastest)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.steps, tuple(args.loops), args.repeat)))
        return 0
    if args.trees is None:
        parser.error("--trees OLD NEW is required")
    results: dict[str, list[dict[str, float]]] = {str(t): [] for t in args.trees}
    for r in range(args.rounds):
        # Alternate which tree goes first, so neither always runs after the other.
        for tree in args.trees if r % 2 == 0 else args.trees[::-1]:
            env = {**os.environ, "PYTHONPATH": str(tree.resolve())}
            cmd = [sys.executable, __file__, "--child", "--steps", str(args.steps)]
            cmd += ["--repeat", str(args.repeat), "--loops", *args.loops]
            run = subprocess.run(
                cmd,
                env=env,
                check=False,
                capture_output=True,
                text=True,
            )
            if run.returncode != 0:
                raise SystemExit(f"{tree}: the timing run failed:\n{run.stderr}")
            out = run.stdout
            results[str(tree)].append(json.loads(out.strip().splitlines()[-1]))
    old, new = (results[str(t)] for t in args.trees)
    keys = [f"{loop}_step_s" for loop in args.loops]
    if "plain" in args.loops:
        keys.append("plain_cpu_step_s")  # this process's CPU time: less of the others' load
    for key in keys:
        o = statistics.median(r[key] for r in old)
        n = statistics.median(r[key] for r in new)
        ratios = [b[key] / a[key] for a, b in zip(old, new, strict=True)]
        print(
            f"{key}: old {o * 1e3:.3f} ms, new {n * 1e3:.3f} ms, new/old {n / o:.3f}; "
            f"per round new/old median {statistics.median(ratios):.3f}, "
            f"range {min(ratios):.3f}..{max(ratios):.3f} ({len(ratios)} rounds)"
        )
    print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
