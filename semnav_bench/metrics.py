"""Metrics of the paper's Validation section, computed from episode records."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from semnav_bench.rollout import EpisodeRecord
from semnav_env.api import SolveStatus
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
        return cls(
            min=float(v.min()),
            avg=float(v.mean()),
            max=float(v.max()),
            n=int(v.size),
            median=float(np.median(v)),
        )

    def fmt(self, scale: float = 1.0, digits: int = 1) -> str:
        if self.n == 0:
            return "–"
        return ", ".join(f"{x * scale:.{digits}f}" for x in (self.min, self.avg, self.max))


def collided(record: EpisodeRecord) -> bool:
    return bool(record.collisions)


def solver_failures(record: EpisodeRecord) -> list[dict[str, Any]]:
    """The record's failed set-solves, by :class:`SolveStatus`: every entry whose status is not
    ok or inexact (a record written by any version, with any status spelling, counts alike)."""
    return [f for f in record.solver_failures if SolveStatus.parse(f.get("status")).failed]


def failures_by_status(records: Iterable[EpisodeRecord]) -> dict[SolveStatus, int]:
    """Failed set-solves over ``records`` per failure status (every failure status present)."""
    counts = dict.fromkeys((s for s in SolveStatus if s.failed), 0)
    for r in records:
        for f in solver_failures(r):
            counts[SolveStatus.parse(f.get("status"))] += 1
    return counts


def infeasible(record: EpisodeRecord) -> bool:
    """Table II's "infeasible" run: some set-solve failed (any status but ok and inexact)."""
    return bool(solver_failures(record))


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
        "failed set-solves": len(solver_failures(record)),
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
    coordinated_pairs: Stat  # per step: pairs of robots in one set (exchanging plans)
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
        coordinated_pairs=Stat.of(n for r in records for n in r.coordinated_pairs),
        min_agent_distance_m=min((r.min_agent_distance_m for r in records), default=math.inf),
        min_wall_clearance_m=min((r.min_wall_clearance_m for r in records), default=math.inf),
        completed_runs=len(completed),
        failed_solve_fraction=sum(len(solver_failures(r)) for r in records)
        / max(1, sum(len(r.solve_time_max_s) for r in records)),
    )


# -- robustness over layout families (issue 14) --------------------------------------------------

# A robot is stalled when over this many consecutive control steps (10 s at 0.25 s) its distance
# to go never gets more than DEADLOCK_PROGRESS_M below where it was at the window's start.
DEADLOCK_WINDOW_STEPS = 40
DEADLOCK_PROGRESS_M = 0.05


def stall_onset(
    progress_m: Sequence[float],
    window: int = DEADLOCK_WINDOW_STEPS,
    epsilon_m: float = DEADLOCK_PROGRESS_M,
) -> int | None:
    """The first step ``s`` after which the robot gains at most ``epsilon_m`` along its route
    over the next ``window`` steps, or None.

    Args:
        progress_m: metres gained along the route, ``[0]`` at reset and one value per step the
            robot was live (``EpisodeRecord.route_progress_m[agent]``).

    Progress is measured against the window's start, not step to step, so a robot creeping
    forward by less than ``epsilon_m`` per step still progresses, while one that gains 3 cm,
    waits, and gains 1 cm again is stalled. Moving backwards is no progress.
    """
    p = np.asarray(progress_m, dtype=float)
    if p.size <= window:
        return None
    # best[s] = max(p[s+1 .. s+window]): the furthest the robot got within the window.
    ahead = np.lib.stride_tricks.sliding_window_view(p[1:], window)
    gained = ahead.max(axis=1) - p[: ahead.shape[0]]
    stalled = np.flatnonzero(gained <= epsilon_m)
    return int(stalled[0]) if stalled.size else None


def deadlocked_agents(record: EpisodeRecord) -> dict[str, int] | None:
    """Robots that never reached their goal and stalled (``stall_onset``) at some point, with
    the step their stall began; None for a record without route progress (older records).

    A robot that stalls and then moves on to finish is not counted: it waited (a junction
    queue), it was not locked. One that stalls and then crawls but runs out of time is.
    """
    if not record.route_progress_m:
        return None
    out = {}
    for agent in record.agents:
        if agent in record.completion_step:
            continue
        onset = stall_onset(record.route_progress_m.get(agent, ()))
        if onset is not None:
            out[agent] = onset
    return out


def deadlocked(record: EpisodeRecord) -> bool:
    """Run-level deadlock: any robot deadlocked (see ``deadlocked_agents``)."""
    agents = deadlocked_agents(record)
    if agents is None:
        raise ValueError(
            f"{record.scenario} {record.configuration} seed {record.seed}: the "
            "record has no route progress (recorded before it was added)"
        )
    return bool(agents)


def failed_solve_steps(record: EpisodeRecord) -> int:
    """Control steps with at least one failed set-solve (``infeasible``, ``solver_failed``)."""
    return len({f["step"] for f in solver_failures(record)})


@dataclass(frozen=True, kw_only=True)
class Percentiles:
    """p50, p99 and max of a pooled sample (linear interpolation between order statistics, numpy's
    default); NaN when empty."""

    p50: float
    p99: float
    max: float
    n: int

    @classmethod
    def of(cls, values: Iterable[float]) -> Percentiles:
        v = np.asarray(list(values), dtype=float)
        if v.size == 0:
            return cls(p50=math.nan, p99=math.nan, max=math.nan, n=0)
        p50, p99 = np.percentile(v, [50, 99])
        return cls(p50=float(p50), p99=float(p99), max=float(v.max()), n=int(v.size))

    def fmt(self, scale: float = 1.0) -> str:
        """``"p50/p99/max"``, scaled (1e3: seconds to ms); digits shrink as values grow."""
        if self.n == 0:
            return "–"
        return "/".join(_short(x * scale) for x in (self.p50, self.p99, self.max))


def _short(x: float) -> str:
    return f"{x:.1f}" if abs(x) < 100 else f"{x:.0f}"


@dataclass(frozen=True, kw_only=True)
class RobustnessCell:
    """One (layout family, configuration) cell of the robustness table, over its runs."""

    runs: int
    completed_runs: int  # every robot reached its goal
    deadlock_runs: int  # some robot deadlocked (deadlocked_agents)
    collision_runs: int  # some contact, robot-robot or robot-boundary
    failed_solve_runs: int  # some set-solve infeasible or solver_failed
    failed_solve_steps: int  # steps with such a set-solve, summed over the runs
    restored_steps: int  # steps with a set-solve solved again from a clear guess (not failed)
    inside_steps: int  # steps with a set-solve that started inside r_v
    solve_steps: int  # steps with any solve telemetry, summed over the runs (0: no MPC)
    solve_time_s: Percentiles  # per step, max over sets, pooled over the runs' steps


def robustness_cell(records: Sequence[EpisodeRecord]) -> RobustnessCell:
    """Aggregate the runs of one layout family and configuration."""
    return RobustnessCell(
        runs=len(records),
        completed_runs=sum(r.completed for r in records),
        deadlock_runs=sum(deadlocked(r) for r in records),
        collision_runs=sum(collided(r) for r in records),
        failed_solve_runs=sum(infeasible(r) for r in records),
        failed_solve_steps=sum(failed_solve_steps(r) for r in records),
        restored_steps=sum(len({e["step"] for e in r.restored_solves}) for r in records),
        inside_steps=sum(len({e["step"] for e in r.started_inside}) for r in records),
        solve_steps=sum(len(r.solve_time_max_s) for r in records),
        solve_time_s=Percentiles.of(t for r in records for t in r.solve_time_max_s),
    )
