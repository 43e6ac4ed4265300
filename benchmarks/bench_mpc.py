"""Benchmark of the semantic MPC: reconfiguration and solve times, fast vs paper formulation.

Run ``python benchmarks/bench_mpc.py`` (``--quick`` for a short run, ``--env`` to add closed-loop
episodes on the real scenarios when ``semnav_env.parallel_env`` is available).

It prints, in one process:

* reconfiguration time (Algorithm 1 queries + coordination + problem set-up) with a warm problem
  cache, next to a rebuild from scratch (compiling the NLP), and their ratio;
* solve time per control step (max over sets and sum) for ``always`` with four agents at an
  intersection, for the fast and the paper formulation, and their ratio;
* the issue's figures: solve time median/max for ``always`` in scenario 4 and ``dynamic`` in
  scenario 3 on the env (one seed with ``--quick``, ``--seeds`` otherwise);
* optional env episodes: completion steps, collisions, solve times.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from controllers.mpc.formulations import CompiledProblem, ProblemCache
from controllers.mpc.params import MPCConfig
from controllers.mpc.sandbox import intersection_case, run_closed_loop
from controllers.mpc.semantic_mpc import SemanticMPC


def _fmt(xs: list[float], scale: float = 1e3) -> str:
    if not xs:
        return "n/a"
    a = np.asarray(xs) * scale
    return f"median {np.median(a):7.1f}  mean {a.mean():7.1f}  max {a.max():7.1f}  (n={len(a)})"


def bench_reconfiguration(view_factory, repeats: int = 20) -> dict:
    """Warm-cache reconfiguration vs rebuild from scratch, for ``always`` and ``dynamic``."""
    out = {}
    for coord in ("always", "dynamic"):
        view = view_factory()
        mpc = SemanticMPC(coordination=coord)
        mpc.reset(view)
        mpc.predict({}, view)  # compiles the shapes once
        warm = []
        for _ in range(repeats):
            mpc._key = None  # force a reconfiguration
            mpc._setup_cache.clear()  # include Algorithm 1's query for every agent
            t0 = time.perf_counter()
            mpc._maybe_reconfigure(view, tuple(sorted(view.agents)))
            warm.append(time.perf_counter() - t0)
        cold = []
        for _ in range(3):
            shapes = [mpc._shape(sorted(s)) for s in mpc.sets]
            t0 = time.perf_counter()
            mpc._setup_cache.clear()
            mpc._key = None
            mpc._maybe_reconfigure(view, tuple(sorted(view.agents)))
            for sh in shapes:
                CompiledProblem(sh, mpc.config, mpc.cache.robot)  # rebuild the NLP + solver
            cold.append(time.perf_counter() - t0)
        out[coord] = (warm, cold)
        ratio = np.median(cold) / np.median(warm)
        print(f"reconfiguration {coord:8s} warm cache: {_fmt(warm)} ms")
        print(f"reconfiguration {coord:8s} rebuild   : {_fmt(cold)} ms   ratio {ratio:7.0f}x")
    return out


def bench_solve(view_factory, formulation: str, coordination: str, steps: int) -> dict:
    view = view_factory()
    mpc = SemanticMPC(coordination=coordination, formulation=formulation)
    res = run_closed_loop(mpc, view, max_steps=steps)
    tel = res["telemetry"][1:]  # step 0 includes the cold start
    mx = [t["solve_time_max_s"] for t in tel]
    sm = [t["solve_time_sum_s"] for t in tel]
    status = Counter(s for t in tel for s in t["status"].values())
    print(
        f"solve {formulation:5s} {coordination:8s} max-over-sets: {_fmt(mx)} ms | sum: "
        f"{_fmt(sm)} ms | status {dict(status)} | collisions {len(res['collisions'])}"
    )
    return {"max": mx, "sum": sm, "result": res}


def run_env(scenario: str, coordination: str, seed: int, formulation: str = "fast") -> dict:
    import semnav_env

    env = semnav_env.parallel_env(scenario)
    obs, infos = env.reset(seed=seed)
    view = env.world_view
    mpc = SemanticMPC(coordination=coordination, formulation=formulation)
    mpc.reset(view)
    done_at: dict[str, int] = {}
    collisions = []
    solve, conf, nsets, setsize = [], [], [], []
    statuses: Counter = Counter()
    step = 0
    while env.agents:
        actions, tel = mpc.predict(obs, view)
        obs, _rew, term, _trunc, infos = env.step(actions)
        step += 1
        solve.append(tel["solve_time_max_s"])
        if tel["config_time_s"] is not None and step > 1:
            conf.append(tel["config_time_s"])
        nsets.append(len(tel["sets"]))
        setsize.append(np.mean([len(s) for s in tel["sets"]]))
        statuses.update(tel["status"].values())
        for a, info in infos.items():
            collisions += [c for c in info.get("collisions", [])]
            if term.get(a) and info.get("reached_goal", False):
                done_at.setdefault(a, step)
    env.close()
    return {
        "scenario": scenario,
        "coordination": coordination,
        "seed": seed,
        "steps": step,
        "done": done_at,
        "n_agents": len(view.possible_agents),
        "collisions": collisions,
        "solve": solve,
        "conf": conf,
        "status": statuses,
        "sets": (np.mean(nsets), np.mean(setsize)),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps")
    ap.add_argument("--env", action="store_true", help="closed-loop episodes on the scenarios")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--no-paper", action="store_true", help="skip the paper formulation")
    ap.add_argument("--no-targets", action="store_true", help="skip the issue's env figures")
    args = ap.parse_args(argv)
    steps = 40 if args.quick else 80
    import platform

    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}"
    )
    print(f"config: {MPCConfig()}")
    bench_reconfiguration(intersection_case)
    fast = bench_solve(intersection_case, "fast", "always", steps)
    bench_solve(intersection_case, "fast", "never", steps)
    if not args.no_paper:
        paper = bench_solve(intersection_case, "paper", "always", min(steps, 30))
        r = np.median(paper["max"]) / np.median(fast["max"])
        print(f"paper/fast median solve-time ratio (always, 4 agents): {r:.1f}x")
    if not args.no_targets:
        # The issue's figures: solve time per step (max over sets) on the real scenarios,
        # against the targets (always/scenario4 median <= 30 ms, max <= 150 ms; dynamic/scenario3
        # median <= 10 ms; every step <= 250 ms). Step 0 (cold start) is included.
        for scen, coord, med_t, max_t in (
            ("scenario4", "always", 30.0, 150.0),
            ("scenario3", "dynamic", 10.0, 250.0),
        ):
            sv: list[float] = []
            for seed in range(1 if args.quick else args.seeds):
                r = run_env(scen, coord, seed)
                sv += r["solve"]
                print(
                    f"target {scen} {coord:8s} seed {seed}: done {len(r['done'])}/{r['n_agents']}"
                    f" at {max(r['done'].values(), default=None)}, collisions "
                    f"{len(r['collisions'])}, status {dict(r['status'])}"
                )
            a = np.asarray(sv) * 1e3
            print(
                f"target {scen} {coord:8s} solve median {np.median(a):6.1f} ms (<= {med_t:.0f}) "
                f"max {a.max():6.1f} ms (<= {max_t:.0f})"
            )
    if args.env:
        plan = [
            ("scenario1", "dynamic"),
            ("scenario2", "always"),
            ("scenario2", "dynamic"),
            ("scenario3", "dynamic"),
            ("scenario4", "always"),
            ("scenario4", "dynamic"),
        ]
        for scen, coord in plan:
            for seed in range(args.seeds):
                t0 = time.perf_counter()
                r = run_env(scen, coord, seed)
                done = len(r["done"])
                print(
                    f"{scen} {coord:8s} seed {seed}: done {done}/{r['n_agents']} at "
                    f"{max(r['done'].values(), default=None)} steps (episode {r['steps']}), "
                    f"collisions {len(r['collisions'])}, solve {_fmt(r['solve'])} ms, "
                    f"config {_fmt(r['conf'])} ms, sets {r['sets'][0]:.1f}/{r['sets'][1]:.1f}, "
                    f"status {dict(r['status'])}, wall {time.perf_counter() - t0:.0f} s"
                )
    _ = ProblemCache


if __name__ == "__main__":
    main()
