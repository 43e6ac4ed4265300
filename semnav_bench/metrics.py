"""Metrics of the paper's Validation section, computed from episode records (DESIGN section 6)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from semnav_bench.rollout import EpisodeRecord
from semnav_env.robot import RobotParams


@dataclass(frozen=True, kw_only=True)
class Stat:
    """[min, avg, max] of a sample; ``n`` values; NaN when empty."""

    min: float
    avg: float
    max: float
    n: int
    median: float = math.nan

    @classmethod
    def of(cls, values: Iterable[float]) -> Stat:
        v = np.asarray(list(values), dtype=float)
        if v.size == 0:
            return cls(min=math.nan, avg=math.nan, max=math.nan, n=0)
        return cls(min=float(v.min()), avg=float(v.mean()), max=float(v.max()), n=int(v.size),
                   median=float(np.median(v)))

    def fmt(self, scale: float = 1.0, digits: int = 1) -> str:
        if self.n == 0:
            return "–"
        return ", ".join(f"{x * scale:.{digits}f}" for x in (self.min, self.avg, self.max))


def collided(record: EpisodeRecord) -> bool:
    return bool(record.collisions)


def infeasible(record: EpisodeRecord) -> bool:
    return bool(record.solver_failures)


def summarise_episode(record: EpisodeRecord) -> dict[str, Any]:
    """One run's figures, for printing; gaps are between footprints (negative: overlap)."""
    radius = RobotParams().footprint_radius_m
    solve = Stat.of(record.solve_time_max_s)
    config = Stat.of(record.config_time_s)
    return {
        "scenario": record.scenario,
        "configuration": record.configuration,
        "seed": record.seed,
        "completed agents": f"{len(record.completion_step)}/{len(record.agents)}",
        "task time [steps]": record.task_time_steps,
        "collisions (contacts)": len(record.collisions),
        "failed set-solves": len(record.solver_failures),
        "min agent-agent gap [m]": _gap(record.min_agent_distance_m, 2 * radius),
        "min agent-wall gap [m]": _gap(record.min_wall_clearance_m, radius),
        "T_mpc [ms] min/avg/max": solve.fmt(1e3),
        "T_mpc median [ms]": f"{solve.median * 1e3:.1f}" if solve.n else "–",
        "T_conf [ms] min/avg/max": config.fmt(1e3, 2),
        "sets (avg count / size)": _sets(record),
        "wall time [s]": f"{record.wall_time_s:.1f}",
    }


def _gap(distance: float, subtract: float) -> str:
    return "–" if math.isinf(distance) else f"{distance - subtract:.3f}"


def _sets(record: EpisodeRecord) -> str:
    if not record.set_count:
        return "–"
    return f"{np.mean(record.set_count):.2f} / {np.mean(record.set_mean_size):.2f}"


@dataclass(frozen=True, kw_only=True)
class CellMetrics:
    """One (scenario, configuration) cell of the paper's Tables II–VI, over its runs."""

    runs: int
    infeasible_runs: int
    collision_runs: int
    task_time_steps: Stat  # over completed runs
    solve_time_s: Stat  # per step, max over sets
    solve_time_sum_s: Stat  # per step, sum over sets
    config_time_s: Stat  # at reconfiguration steps
    set_count: float
    set_size: float
    min_agent_distance_m: float
    min_wall_clearance_m: float
    completed_runs: int
    failed_solve_fraction: float  # set-solves with a failure status / steps with a solve


def cell_metrics(records: Sequence[EpisodeRecord]) -> CellMetrics:
    """Aggregate runs of one scenario and configuration as the paper does."""
    completed = [r for r in records if r.completed]
    return CellMetrics(
        runs=len(records),
        infeasible_runs=sum(infeasible(r) for r in records),
        collision_runs=sum(collided(r) for r in records),
        task_time_steps=Stat.of(r.task_time_steps for r in completed),
        solve_time_s=Stat.of(t for r in records for t in r.solve_time_max_s),
        solve_time_sum_s=Stat.of(t for r in records for t in r.solve_time_sum_s),
        config_time_s=Stat.of(t for r in records for t in r.config_time_s),
        set_count=float(np.mean([c for r in records for c in r.set_count] or [math.nan])),
        set_size=float(np.mean([c for r in records for c in r.set_mean_size] or [math.nan])),
        min_agent_distance_m=min((r.min_agent_distance_m for r in records), default=math.inf),
        min_wall_clearance_m=min((r.min_wall_clearance_m for r in records), default=math.inf),
        completed_runs=len(completed),
        failed_solve_fraction=sum(len(r.solver_failures) for r in records)
        / max(1, sum(len(r.solve_time_max_s) for r in records)),
    )
