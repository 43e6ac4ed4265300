"""Scale benchmark (issue 7): 8, 16 and 32 agents on a generated warehouse.

Run ``python benchmarks/bench_scale.py`` (``--quick`` for a smoke run). It writes
``out/scale/scale.json`` (one row per run plus a summary per strategy and fleet size) and
``out/scale/scale.png`` (per-step solve time, max and sum over sets, and configuration time
against the number of agents, one line per strategy), and prints progress as it goes. ``--out``
writes elsewhere; ``--update-committed`` refreshes the committed ``results/scale``.

Method:

* Map: a :class:`~semnav_env.semantics.generate.GridWarehouse` of ``--grid`` x ``--grid``
  intersections (default 7 x 7: 84 corridor areas, more than twice the 32 agents' distinct
  start and goal corridors), 9 m x 7 m spacing, corridors 2 m wide.
* Scenario per (fleet size, seed): ``random_scenario(K, seed)`` (shortest paths over the area
  graph, ``--min-route-m`` .. ``--max-route-m``), written to a temporary TOML next to the map.
* Policy: ``SemanticMPC(coordination)`` through ``semnav_bench.rollout.run_episode``. Reset-time
  precompilation is off: it compiles every set size 1..N the strategy could produce, i.e. 32
  sizes for ``dynamic`` with 32 agents, which takes longer than the episode. Shapes are then
  compiled on first use and that compile time is inside the configuration time of that step;
  the JSON also gives the configuration time without the compile (``config_nocompile``).
* Budget: ``--steps STRATEGY=N`` caps a strategy's episodes at ``N`` control steps (timing only:
  completion is then not measured); strategies without a cap run to ``--max-cycles``.
  ``always`` is tried at every size with ``--always-step-limit-s``: once one step's solve takes
  longer than that, the strategy is declared infeasible at that size and larger ones are skipped.

Example:
    python benchmarks/bench_scale.py --sizes 8 16 32 --seeds 0 \
        --strategies dynamic distance never always --steps never=40 distance=40 always=10
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import platform
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import semnav_env
from controllers import MPCConfig, SemanticMPC
from semnav_bench.outputs import OUT, add_update_flag, choose_output
from semnav_bench.rollout import EpisodeRecord, run_episode
from semnav_env.semantics import load_map
from semnav_env.semantics.generate import GridWarehouse, random_scenario, scenario_toml

ROOT = Path(__file__).resolve().parents[1]


class _StepLimitExceeded(Exception):
    """Raised from the rollout's callback to abandon an episode that is too slow to run."""


def warehouse(grid: int) -> GridWarehouse:
    """The benchmark's map: ``grid`` x ``grid`` intersections, 9 m x 7 m apart."""
    return GridWarehouse(
        columns_x_m=tuple(1.0 + 9.0 * c for c in range(grid)),
        rows_y_m=tuple(1.0 + 7.0 * r for r in range(grid)),
        name=f"scale{grid}x{grid}",
    )


def _pct(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def run_one(
    folder: Path,
    world: Any,
    *,
    agents: int,
    strategy: str,
    seed: int,
    max_cycles: int,
    min_route_m: float,
    max_route_m: float,
    config: MPCConfig,
    step_limit_s: float | None,
) -> dict[str, Any]:
    """One episode; returns its row of ``scale.json`` (times in seconds)."""
    routes = random_scenario(
        world, agents=agents, seed=seed, min_length_m=min_route_m, max_length_m=max_route_m
    )
    toml = folder / f"k{agents}_s{seed}.toml"
    toml.write_text(
        scenario_toml(toml.stem, f"{agents} random routes", "map.ttl", routes, max_cycles),
        encoding="utf-8",
    )
    env = semnav_env.parallel_env(str(toml), max_cycles=max_cycles)
    policy = SemanticMPC(coordination=strategy, config=config)
    extra: dict[str, list] = {"max_set": [], "compile": [], "config_nocompile": []}
    aborted = False

    def on_step(step: int, tel: Mapping[str, Any]) -> None:
        sets = tel.get("sets") or ()
        extra["max_set"].append(max((len(s) for s in sets), default=0))
        if tel.get("config_time_s") is not None:
            comp = tel.get("compile_time_s") or 0.0
            extra["compile"].append(comp)
            extra["config_nocompile"].append(tel["config_time_s"] - comp)
        if step % 25 == 0:
            print(
                f"    step {step}: {len(env.agents)} live, "
                f"solve max {tel.get('solve_time_max_s', 0) * 1e3:.0f} ms",
                flush=True,
            )
        if step_limit_s is not None and tel.get("solve_time_max_s", 0.0) > step_limit_s:
            raise _StepLimitExceeded

    t0 = time.perf_counter()
    try:
        record: EpisodeRecord = run_episode(
            env, policy, seed=seed, scenario=toml.stem, configuration=strategy, on_step=on_step
        )
    except _StepLimitExceeded:
        aborted = True
        record = None
    wall = time.perf_counter() - t0
    route_m = [_route_length(world, r.areas) for r in routes]
    row: dict[str, Any] = {
        "agents": agents,
        "strategy": strategy,
        "seed": seed,
        "max_cycles": max_cycles,
        "route_length_m": [round(x, 1) for x in route_m],
        "wall_time_s": wall,
        "aborted_step_too_slow": aborted,
    }
    if record is None:
        row["first_step_solve_s"] = None
        return row
    solve_max, solve_sum = record.solve_time_max_s, record.solve_time_sum_s
    row.update(
        {
            "steps": record.steps,
            "completed": record.completed,
            "completed_agents": len(record.completion_step),
            "task_time_steps": record.task_time_steps,
            "collision_contacts": len(record.collisions),
            "collided_agents": len({c["agent"] for c in record.collisions}),
            "collision_kinds": sorted({c["kind"] for c in record.collisions}),
            "solver_failure_steps": len({f["step"] for f in record.solver_failures}),
            "solver_failures": len(record.solver_failures),
            "solve_max_median_s": _pct(solve_max, 50),
            "solve_max_p95_s": _pct(solve_max, 95),
            "solve_max_max_s": max(solve_max, default=None),
            "solve_sum_median_s": _pct(solve_sum, 50),
            "solve_sum_max_s": max(solve_sum, default=None),
            "config_median_s": _pct(record.config_time_s, 50),
            "config_max_s": max(record.config_time_s, default=None),
            "config_nocompile_median_s": _pct(extra["config_nocompile"], 50),
            "config_nocompile_max_s": max(extra["config_nocompile"], default=None),
            "compile_total_s": float(sum(extra["compile"])),
            "reconfigurations": len(record.config_time_s),
            "set_count_mean": float(np.mean(record.set_count)) if record.set_count else None,
            "set_size_mean": float(np.mean(record.set_mean_size)) if record.set_mean_size else None,
            "set_size_max": max(extra["max_set"], default=0),
            "min_agent_distance_m": (
                None if math.isinf(record.min_agent_distance_m) else record.min_agent_distance_m
            ),
        }
    )
    env.close()
    return row


def _route_length(world: Any, areas: Sequence[str]) -> float:
    c = [np.mean(np.asarray(world.areas[a].polygon), axis=0) for a in areas]
    return float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(c)))


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (strategy, agents): runs, completion, collision runs, medians of the run figures."""
    out = []
    keys = sorted({(r["strategy"], r["agents"]) for r in rows})
    for strategy, agents in keys:
        rs = [r for r in rows if r["strategy"] == strategy and r["agents"] == agents]
        ok = [r for r in rs if not r["aborted_step_too_slow"]]
        full = [r for r in ok if r["max_cycles"] >= 200]

        def med(key: str, runs: list[dict[str, Any]] = ok) -> float | None:
            vals = [r[key] for r in runs if r.get(key) is not None]
            return float(np.median(vals)) if vals else None

        out.append(
            {
                "strategy": strategy,
                "agents": agents,
                "runs": len(rs),
                "aborted": len(rs) - len(ok),
                "full_runs": len(full),
                "completed_runs": sum(bool(r["completed"]) for r in full),
                "collision_runs": sum(r["collision_contacts"] > 0 for r in ok),
                "solver_failure_runs": sum(r["solver_failures"] > 0 for r in ok),
                "solve_max_median_s": med("solve_max_median_s"),
                "solve_sum_median_s": med("solve_sum_median_s"),
                "config_median_s": med("config_median_s"),
                "config_nocompile_median_s": med("config_nocompile_median_s"),
                "set_size_mean": med("set_size_mean"),
                "set_size_max": med("set_size_max"),
                "task_time_steps": med("task_time_steps", full),
            }
        )
    return out


def plot(summary: list[dict[str, Any]], path: Path) -> Path:
    """Solve time (max and sum over sets) and configuration time against the fleet size."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.6), dpi=130)
    axes = fig.subplots(1, 3)
    panels = (
        ("solve_max_median_s", "solve time per step, max over sets [ms]"),
        ("solve_sum_median_s", "solve time per step, sum over sets [ms]"),
        ("config_nocompile_median_s", "configuration time (no compile) [ms]"),
    )
    for ax, (key, label) in zip(axes, panels, strict=True):
        for strategy in sorted({s["strategy"] for s in summary}):
            pts = [
                (s["agents"], s[key])
                for s in summary
                if s["strategy"] == strategy and s[key] is not None
            ]
            if pts:
                xs, ys = zip(*sorted(pts), strict=True)
                ax.plot(xs, np.asarray(ys) * 1e3, marker="o", label=strategy)
        if key == "solve_max_median_s":
            ax.axhline(30.0, color="0.5", ls=":", lw=1, label="target 30 ms")
        ax.set_xlabel("agents")
        ax.set_ylabel(label, fontsize=8)
        ax.set_yscale("log")
        ax.set_xticks(sorted({s["agents"] for s in summary}))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("median over steps (median over runs); " + platform.processor()[:40], fontsize=8)
    # tight_layout ignores the suptitle: leave it the top 6% so the title is not cut off.
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the scale benchmark; returns what it writes to ``scale.json``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--strategies", nargs="+", default=["dynamic", "distance", "never", "always"])
    p.add_argument("--grid", type=int, default=7)
    p.add_argument("--max-cycles", type=int, default=400)
    p.add_argument(
        "--steps",
        nargs="*",
        default=[],
        metavar="STRATEGY=N",
        help="cap a strategy's episodes at N control steps (timing only)",
    )
    p.add_argument("--min-route-m", type=float, default=15.0)
    p.add_argument("--max-route-m", type=float, default=60.0)
    p.add_argument("--always-step-limit-s", type=float, default=5.0)
    # MPCConfig.fast_hessian (the SQP loop's Hessian); None keeps MPCConfig's default.
    p.add_argument("--hessian", default=None, help="MPCConfig.fast_hessian (default: its own)")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for scale.json / scale.png (default: out/scale)",
    )
    add_update_flag(p, "figures (results/scale, quoted in the README)")
    p.add_argument("--quick", action="store_true", help="8 agents, 10 steps per strategy")
    args = p.parse_args(argv)
    args.out = choose_output(
        args.out,
        default=OUT / "scale",
        committed=ROOT / "results" / "scale",
        update_committed=args.update_committed,
    )
    caps = {k: int(v) for k, v in (s.split("=") for s in args.steps)}
    if args.quick:
        args.sizes, caps = [8], dict.fromkeys(args.strategies, 10)
    extra = {} if args.hessian is None else {"fast_hessian": args.hessian}
    config = MPCConfig(precompile=False, **extra)
    wh = warehouse(args.grid)
    rows: list[dict[str, Any]] = []
    infeasible_from: dict[str, int] = {}
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "map.ttl").write_text(wh.to_turtle(), encoding="utf-8")
        world = load_map(folder / "map.ttl").world
        for agents in args.sizes:
            for strategy in args.strategies:
                if strategy in infeasible_from:
                    continue
                for seed in args.seeds:
                    cycles = caps.get(strategy, args.max_cycles)
                    print(
                        f"[{time.perf_counter() - t_start:6.0f} s] {strategy} K={agents} "
                        f"seed={seed} (<= {cycles} steps)",
                        flush=True,
                    )
                    limit = args.always_step_limit_s if strategy == "always" else None
                    row = run_one(
                        folder,
                        world,
                        agents=agents,
                        strategy=strategy,
                        seed=seed,
                        max_cycles=cycles,
                        min_route_m=args.min_route_m,
                        max_route_m=args.max_route_m,
                        config=config,
                        step_limit_s=limit,
                    )
                    rows.append(row)
                    brief = {
                        k: row.get(k)
                        for k in (
                            "steps",
                            "completed_agents",
                            "collision_contacts",
                            "solve_max_median_s",
                            "solve_sum_median_s",
                            "config_median_s",
                            "set_size_max",
                            "wall_time_s",
                            "aborted_step_too_slow",
                        )
                    }
                    print(f"    -> {json.dumps(brief)}", flush=True)
                    if row["aborted_step_too_slow"]:
                        infeasible_from[strategy] = agents
                        break
    summary = summarise(rows)
    result = {
        "machine": {
            "processor": platform.processor(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "settings": {**vars(args), "out": str(args.out), "caps": caps, "mpc_config": repr(config)},
        "infeasible_from": infeasible_from,
        "summary": summary,
        "runs": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.json").write_text(
        json.dumps(result, indent=1, default=str), encoding="utf-8"
    )
    plot(summary, args.out / "scale.png")
    print(f"wrote {args.out / 'scale.json'} and scale.png ({time.perf_counter() - t_start:.0f} s)")
    return result


if __name__ == "__main__":
    main()
