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

* ``--merge A.json B.json ...`` runs nothing: it summarises the runs of earlier outputs into one
  ``scale.json`` and plot (fleet sizes run with different step caps or lanes).
* Parallel set solving (issue 20): ``--workers N [N ...]`` and ``--backend process|ray``
  (``MPCConfig.parallel.workers`` / ``backend``; ``0`` workers: serial in this process) or
  ``--lanes serial process:1 process:2 ray:2``. With more than one lane the lanes run in
  lockstep on one env: every step each lane's policy predicts from the same view (the order
  rotates from step to step, so no lane always goes first on a loaded machine), the env steps
  with the first lane's actions and the other lanes' actions are compared with them (their
  hashes must match: ``action_mismatch_steps``). Per lane and step: the predict wall time, the
  max and sum over sets, the shipping overhead (round trips less the workers' solve time) and
  the solve phase's wall time. The JSON then also holds ``lanes`` (per run and lane) and the
  plot is the wall time per step against the fleet size, one line per lane.

Example:
    python benchmarks/bench_scale.py --sizes 8 16 32 --seeds 0 \
        --strategies dynamic distance never always --steps never=40 distance=40 always=10
    python benchmarks/bench_scale.py --sizes 64 --seeds 0 --strategies dynamic --grid 9 \
        --lanes serial process:1 process:2 ray:2
"""

from __future__ import annotations

import argparse
import hashlib
import itertools
import json
import math
import platform
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import semnav_env
from controllers import MPCConfig, SemanticMPC
from semnav_bench.outputs import OUT, add_update_flag, choose_output
from semnav_bench.provenance import machine_description, provenance
from semnav_bench.rollout import EpisodeRecord, run_episode
from semnav_bench.sweep import mpc_config_json
from semnav_env.semantics import load_map
from semnav_env.semantics.generate import GridWarehouse, random_scenario, scenario_toml

ROOT = Path(__file__).resolve().parents[1]


class _StepLimitExceeded(Exception):
    """Raised from the rollout's callback to abandon an episode that is too slow to run."""


def parse_lane(text: str) -> tuple[str, int]:
    """``serial`` or ``BACKEND:WORKERS`` (``process:2``, ``ray:2``) -> (backend, workers)."""
    if text == "serial":
        return ("serial", 0)
    backend, _, n = text.partition(":")
    if backend not in ("process", "ray") or not n.isdigit() or int(n) < 1:
        raise argparse.ArgumentTypeError(
            f"lane {text!r}: use 'serial' or process:N / ray:N with N >= 1"
        )
    return (backend, int(n))


def lane_name(lane: tuple[str, int]) -> str:
    return "serial" if lane[1] == 0 else f"{lane[0]}:{lane[1]}"


def _action_hash(actions: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in sorted(actions):
        h.update(a.encode())
        h.update(np.asarray(actions[a], dtype=np.float32).tobytes())
    return h.hexdigest()


CORES = (1, 2, 4, 8, 16, 32)  # core counts of the projected step time


def makespan(times: Sequence[float], cores: int) -> float:
    """Longest-job-first schedule of ``times`` on ``cores`` workers: when the last ends."""
    load = [0.0] * cores
    for t in sorted(times, reverse=True):
        load[load.index(min(load))] += t
    return max(load, default=0.0)


class Lockstep:
    """Several policies (lanes) on one env: each predicts from the same view every step, in
    an order that rotates; the first lane's actions and telemetry are returned, the others'
    actions are compared with them. ``timing[lane]`` holds per-step figures."""

    def __init__(self, policies: Sequence[Any], names: Sequence[str]) -> None:
        self.policies, self.names = list(policies), list(names)
        self.timing: dict[str, dict[str, list[float]]] = {
            n: {
                k: []
                for k in (
                    "wall",
                    "solve_max",
                    "solve_sum",
                    "ship",
                    "solve_wall",
                    "local",
                    *(f"cores{c}" for c in CORES),
                )
            }
            for n in names
        }
        self.mismatch_steps = 0
        self._step = 0

    def reset(self, view: Any) -> None:
        for pol in self.policies:
            pol.reset(view)

    def predict(self, observations: Mapping[str, np.ndarray], view: Any):
        k = len(self.policies)
        out: list[Any] = [None] * k
        for j in range(k):
            i = (self._step + j) % k
            t0 = time.perf_counter()
            out[i] = self.policies[i].predict(observations, view)
            wall = time.perf_counter() - t0
            tel = out[i][1]
            times = list((tel.get("solve_time_s") or {}).values())
            row = self.timing[self.names[i]]
            row["wall"].append(wall)
            row["solve_max"].append(max(times, default=0.0))
            row["solve_sum"].append(float(sum(times)))
            row["ship"].append(float(tel.get("ship_time_s", 0.0)))
            row["solve_wall"].append(float(tel.get("solve_wall_s", sum(times))))
            row["local"].append(float(tel.get("solve_local_s", 0.0)))
            for c in CORES:  # this step on c dedicated cores, from its measured set times
                row[f"cores{c}"].append(max(makespan(times, c), row["local"][-1]))
        ref = _action_hash(out[0][0])
        self.mismatch_steps += any(_action_hash(o[0]) != ref for o in out[1:])
        self._step += 1
        return out[0]

    def close(self) -> None:
        for pol in self.policies:
            close = getattr(pol, "close", None)
            if close is not None:
                close()


def lane_summary(timing: Mapping[str, list[float]]) -> dict[str, Any]:
    """Medians over the steps of one lane (seconds), and the overhead as a share of wall."""
    wall = np.asarray(timing["wall"])
    ship = np.asarray(timing["ship"])
    return {
        "steps": len(wall),
        "wall_median_s": _pct(wall, 50),
        "wall_p95_s": _pct(wall, 95),
        "wall_total_s": float(wall.sum()),
        "solve_max_median_s": _pct(timing["solve_max"], 50),
        "solve_max_p95_s": _pct(timing["solve_max"], 95),
        "solve_sum_median_s": _pct(timing["solve_sum"], 50),
        "solve_wall_median_s": _pct(timing["solve_wall"], 50),
        "ship_median_s": _pct(ship, 50),
        "ship_share_median": _pct(ship / np.maximum(wall, 1e-9), 50),
        "solve_local_median_s": _pct(timing["local"], 50),
        # the step on c dedicated cores: the longest-first schedule of its measured set times,
        # at least the geometry done in the policy's process (solve_local)
        **{f"cores{c}_median_s": _pct(timing[f"cores{c}"], 50) for c in CORES},
        **{f"cores{c}_p95_s": _pct(timing[f"cores{c}"], 95) for c in CORES},
    }


def _paired(timing: Mapping[str, Mapping[str, list[float]]], name: str) -> dict[str, Any]:
    """Step-by-step against the other lanes of the same steps: the median of
    ``(wall - wall_serial) / wall`` (the cost of shipping, for one worker) and of
    ``wall_process1 / wall`` (the speedup over one worker)."""
    w = np.asarray(timing[name]["wall"])
    out: dict[str, Any] = {"overhead_share_vs_serial": None, "speedup_vs_process1_paired": None}
    if "serial" in timing and name != "serial" and len(w):
        out["overhead_share_vs_serial"] = _pct((w - np.asarray(timing["serial"]["wall"])) / w, 50)
    if "process:1" in timing and len(w):
        out["speedup_vs_process1_paired"] = _pct(np.asarray(timing["process:1"]["wall"]) / w, 50)
    return out


def auto_grid(agents: int) -> int:
    """Smallest ``g`` whose ``g x g`` warehouse has ``2 g (g - 1) >= 2 agents`` corridors."""
    g = 2
    while 2 * g * (g - 1) < 2 * agents:
        g += 1
    return g


def _routes_found(world: Any, agents: int, args: argparse.Namespace) -> bool:
    """Does every seed find ``agents`` routes of the requested lengths on ``world``?"""
    try:
        for seed in args.seeds:
            random_scenario(
                world,
                agents=agents,
                seed=seed,
                min_length_m=args.min_route_m,
                max_length_m=args.max_route_m,
            )
    except ValueError:
        return False
    return True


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
    lanes: Sequence[tuple[str, int]] = (("serial", 0),),
) -> dict[str, Any]:
    """One episode (all ``lanes`` in lockstep); returns its row of ``scale.json`` (times in
    seconds)."""
    routes = random_scenario(
        world, agents=agents, seed=seed, min_length_m=min_route_m, max_length_m=max_route_m
    )
    toml = folder / f"k{agents}_s{seed}.toml"
    toml.write_text(
        scenario_toml(toml.stem, f"{agents} random routes", "map.ttl", routes, max_cycles),
        encoding="utf-8",
    )
    env = semnav_env.parallel_env(str(toml), max_cycles=max_cycles)
    names = [lane_name(lane) for lane in lanes]
    policy = Lockstep(
        [
            SemanticMPC(
                coordination=strategy,
                config=config.with_changes(
                    {"parallel": {"workers": n, "backend": "process" if n == 0 else backend}}
                ),
            )
            for backend, n in lanes
        ],
        names,
    )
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
    finally:
        policy.close()  # the lanes' solver workers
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
        "lanes": {n: lane_summary(policy.timing[n]) | _paired(policy.timing, n) for n in names},
        "action_mismatch_steps": policy.mismatch_steps,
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


def summarise_lanes(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (strategy, agents, lane): medians over runs of the lane's per-step medians; the
    speedup of every lane over ``process:1`` (ratio of median wall per step, same runs)."""
    out = []
    for strategy, agents in sorted({(r["strategy"], r["agents"]) for r in rows}):
        rs = [r for r in rows if (r["strategy"], r["agents"]) == (strategy, agents)]
        rs = [r for r in rs if r.get("lanes")]
        for name in sorted({n for r in rs for n in r["lanes"]}):
            runs = [r for r in rs if name in r["lanes"]]

            def med(key: str, runs: list[dict[str, Any]] = runs, name: str = name) -> Any:
                vals = [v for r in runs if (v := r["lanes"][name].get(key)) is not None]
                return float(np.median(vals)) if vals else None

            speed = [
                r["lanes"]["process:1"]["wall_median_s"] / r["lanes"][name]["wall_median_s"]
                for r in runs
                if "process:1" in r["lanes"]
            ]
            out.append(
                {
                    "strategy": strategy,
                    "agents": agents,
                    "lane": name,
                    "runs": len(runs),
                    "seeds": [r["seed"] for r in runs],
                    "completed_runs": sum(bool(r.get("completed")) for r in runs),
                    "collision_runs": sum((r.get("collision_contacts") or 0) > 0 for r in runs),
                    "solver_failure_step_share": float(
                        np.mean([r["solver_failure_steps"] / max(r["steps"], 1) for r in runs])
                    )
                    if all("steps" in r for r in runs)
                    else None,
                    "action_mismatch_steps": sum(r["action_mismatch_steps"] for r in runs),
                    **{
                        k: med(k)
                        for k in (
                            "wall_median_s",
                            "wall_p95_s",
                            "solve_max_median_s",
                            "solve_max_p95_s",
                            "solve_sum_median_s",
                            "solve_wall_median_s",
                            "ship_median_s",
                            "ship_share_median",
                            "solve_local_median_s",
                            "overhead_share_vs_serial",
                            "speedup_vs_process1_paired",
                            *(f"cores{c}_median_s" for c in CORES),
                            *(f"cores{c}_p95_s" for c in CORES),
                        )
                    },
                    "speedup_vs_process1": float(np.median(speed)) if speed else None,
                }
            )
    return out


def plot_lanes(fleet: list[dict[str, Any]], path: Path) -> Path:
    """Wall time per step, critical path (max over sets) and shipping overhead against the
    fleet size, one line per lane."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 3.6), dpi=130)
    axes = fig.subplots(1, 3)
    panels = (
        ("wall_median_s", "wall time per step (predict) [ms]"),
        ("solve_max_median_s", "critical path: solve max over sets [ms]"),
        ("ship_median_s", "shipping overhead per step [ms]"),
    )
    for ax, (key, label) in zip(axes, panels, strict=True):
        for lane in sorted({s["lane"] for s in fleet}):
            pts = [(s["agents"], s[key]) for s in fleet if s["lane"] == lane and s[key]]
            if pts:
                xs, ys = zip(*sorted(pts), strict=True)
                ax.plot(xs, np.asarray(ys) * 1e3, marker="o", label=lane)
        if key == "wall_median_s":
            ax.axhline(250.0, color="0.5", ls=":", lw=1, label="control period 250 ms")
        if key == "solve_max_median_s":
            ax.axhline(50.0, color="0.5", ls=":", lw=1, label="target 50 ms")
        ax.set_xlabel("robots")
        ax.set_ylabel(label, fontsize=8)
        ax.set_yscale("log")
        ax.set_xticks(sorted({s["agents"] for s in fleet}))
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    fig.suptitle(
        "median over steps (median over runs), lanes in lockstep in one process; "
        + machine_description()[:60],
        fontsize=8,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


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


def merge(paths: Sequence[Path], out: Path) -> dict[str, Any]:
    """One ``scale.json`` and plot from the runs of several (each run keeps its settings)."""
    rows, sources = [], []
    for path in paths:
        try:
            data = json.loads(Path(path).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(f"--merge: cannot read {path}: {exc}") from exc
        if not isinstance(data, dict) or not isinstance(data.get("runs"), list):
            raise SystemExit(f"--merge: {path} is not a bench_scale output (no 'runs' list)")
        rows += [{**row, "source": str(path)} for row in data["runs"]]
        sources.append(
            {
                "path": str(path),
                "settings": data.get("settings"),
                "provenance": data.get("provenance"),
            }
        )
    fleet = summarise_lanes(rows)
    result = {"merged_from": sources, "summary": summarise(rows), "fleet": fleet, "runs": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "scale.json").write_text(json.dumps(result, indent=1, default=str), encoding="utf-8")
    if fleet:
        plot_lanes(fleet, out / "scale.png")
    print(f"merged {len(rows)} runs into {out / 'scale.json'} and scale.png")
    return result


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the scale benchmark; returns what it writes to ``scale.json``."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[8, 16, 32])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--strategies", nargs="+", default=["dynamic", "distance", "never", "always"])
    p.add_argument(
        "--grid",
        type=lambda v: v if v == "auto" else int(v),
        default=7,
        help="intersections per side, or 'auto': per fleet size, the smallest grid with at "
        "least two corridor areas per robot on which every seed finds its routes (32: 7, "
        "64: 9, 128: 13 at 15-60 m)",
    )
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
    p.add_argument(
        "--workers",
        type=int,
        nargs="+",
        default=None,
        help="solver workers per lane (0: serial); one lane per value and backend",
    )
    p.add_argument("--backend", nargs="+", choices=("process", "ray"), default=["process"])
    p.add_argument(
        "--lanes",
        nargs="+",
        type=parse_lane,
        default=None,
        help="lanes run in lockstep: serial, process:N, ray:N (instead of --workers)",
    )
    p.add_argument(
        "--max-set-size", type=int, default=None, help="MPCConfig.sets.max_size (default: off)"
    )
    # MPCConfig.solver.hessian (the SQP loop's Hessian); None keeps MPCConfig's default.
    p.add_argument("--hessian", default=None, help="MPCConfig.solver.hessian (default: its own)")
    p.add_argument(
        "--config",
        default=None,
        help='changes to MPCConfig as a JSON object of its groups, e.g. \'{"sets": '
        '{"solve_apart_m": null}}\' (applied after the flags above)',
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="folder for scale.json / scale.png (default: out/scale)",
    )
    p.add_argument(
        "--merge",
        type=Path,
        nargs="+",
        default=None,
        metavar="JSON",
        help="no runs: summarise the runs of earlier scale.json files into one (and its plot)",
    )
    add_update_flag(p, "figures (results/scale, quoted in the README)")
    p.add_argument("--quick", action="store_true", help="8 agents, 10 steps per strategy")
    args = p.parse_args(argv)
    if threading.current_thread() is threading.main_thread():
        # kill / a job runner's TERM: unwind (stop the solver workers, Ray) as on Ctrl-C
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    args.out = choose_output(
        args.out,
        default=OUT / "scale",
        committed=ROOT / "results" / "scale",
        update_committed=args.update_committed,
    )
    if args.merge:
        return merge(args.merge, args.out)
    caps = {k: int(v) for k, v in (s.split("=") for s in args.steps)}
    if args.quick:
        args.sizes, caps = [8], dict.fromkeys(args.strategies, 10)
    changes: dict[str, dict] = {"shapes": {"precompile": False}}
    if args.hessian is not None:
        changes["solver"] = {"hessian": args.hessian}
    if args.max_set_size is not None:
        changes["sets"] = {"max_size": args.max_set_size}
    try:  # checked as semnav bench checks it: the error names the field, before any run
        given = json.loads(mpc_config_json(args.config) or "{}")
    except ValueError as exc:
        p.error(f"--config: {exc}")
    for group, values in given.items():
        changes[group] = {**changes.get(group, {}), **values}
    config = MPCConfig.from_dict(changes)
    if args.lanes is not None and args.workers is not None:
        p.error("give --lanes or --workers/--backend, not both")
    lanes = args.lanes or [
        ("serial", 0) if n == 0 else (b, n) for b in args.backend for n in (args.workers or [0])
    ]
    lanes = list(dict.fromkeys(lanes))  # serial once
    args.lanes = [lane_name(lane) for lane in lanes]
    ray_lanes = [n for b, n in lanes if b == "ray"]
    if ray_lanes:  # one local Ray instance for every Ray lane (a cluster: RAY_ADDRESS)
        import os

        import ray

        if os.environ.get("RAY_ADDRESS"):
            ray.init(log_to_driver=False)
        else:
            ray.init(num_cpus=max(ray_lanes), include_dashboard=False, log_to_driver=False)
    rows: list[dict[str, Any]] = []
    infeasible_from: dict[str, int] = {}
    t_start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        grid = None
        for agents in args.sizes:
            if args.grid == "auto" or grid is None:
                want = auto_grid(agents) if args.grid == "auto" else args.grid
                while True:
                    if want != grid:
                        grid = want
                        (folder / "map.ttl").write_text(
                            warehouse(grid).to_turtle(), encoding="utf-8"
                        )
                        world = load_map(folder / "map.ttl").world
                    if args.grid != "auto" or _routes_found(world, agents, args):
                        break
                    want = grid + 1  # some seed finds too few routes: one row more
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
                        lanes=lanes,
                    )
                    row["grid"] = grid
                    rows.append(row)
                    # after every run, so an interrupted benchmark keeps what it measured
                    (args.out / "scale.json").write_text(
                        json.dumps({"partial": True, "runs": rows}, indent=1, default=str),
                        encoding="utf-8",
                    )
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
                    if len(lanes) > 1 or lanes[0][1] > 0:
                        for name, ls in row["lanes"].items():
                            print(
                                f"       {name:10s} wall {ls['wall_median_s'] * 1e3:.0f} ms, "
                                f"max {ls['solve_max_median_s'] * 1e3:.0f}, "
                                f"sum {ls['solve_sum_median_s'] * 1e3:.0f}, "
                                f"ship {ls['ship_median_s'] * 1e3:.1f} ms "
                                f"(median per step); mismatches {row['action_mismatch_steps']}",
                                flush=True,
                            )
                    if row["aborted_step_too_slow"]:
                        infeasible_from[strategy] = agents
                        break
    if ray_lanes:
        import ray

        ray.shutdown()
    summary = summarise(rows)
    fleet = summarise_lanes(rows) if len(lanes) > 1 or lanes[0][1] > 0 else None
    result = {
        "machine": {
            "processor": platform.processor(),
            "python": platform.python_version(),
            "platform": platform.platform(),
        },
        "settings": {**vars(args), "out": str(args.out), "caps": caps, "mpc_config": repr(config)},
        # which commit, machine and command made these figures
        "provenance": {**provenance(), "command": " ".join(["bench_scale.py", *sys.argv[1:]])},
        "infeasible_from": infeasible_from,
        "summary": summary,
        "fleet": fleet,
        "runs": rows,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scale.json").write_text(
        json.dumps(result, indent=1, default=str), encoding="utf-8"
    )
    if fleet is not None:
        plot_lanes(fleet, args.out / "scale.png")
    else:
        plot(summary, args.out / "scale.png")
    print(f"wrote {args.out / 'scale.json'} and scale.png ({time.perf_counter() - t_start:.0f} s)")
    return result


if __name__ == "__main__":
    main()
