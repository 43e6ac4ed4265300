"""One episode of a policy in the env, recorded as plain data (the benchmark's unit of work).

The same loop evaluates every policy (semantic MPC, an SB3 model, a heuristic): the policy protocol
of ``controllers.policy`` is all it relies on.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import shapely

from semnav_env.api import SolveStatus, Telemetry, WorldView
from semnav_env.semantics.model import WorldModel

# Statuses a policy's telemetry reports per set that count as a solver failure (paper, Table II:
# "the solver concluding that the problem is infeasible"): every SolveStatus but "ok" and
# "inexact" (stopped at the iteration cap with a usable plan). Telemetry is read through
# SolveStatus.parse, so "solver_failed: <exception>" and unknown strings count too.
FAILURE_STATUSES = frozenset(s for s in SolveStatus if s.failed)


@dataclass(kw_only=True)
class EpisodeRecord:
    """Everything the benchmark's metrics need from one run (JSON-serialisable via ``to_dict``)."""

    scenario: str
    configuration: str
    seed: int
    agents: list[str]
    steps: int = 0  # control steps taken
    completion_step: dict[str, int] = field(default_factory=dict)  # agent -> step it reached goal
    collisions: list[dict[str, Any]] = field(default_factory=list)  # step, agent, with, kind, depth
    # step, set, status (a SolveStatus value) and, when the policy said more, its raw "detail"
    solver_failures: list[dict[str, Any]] = field(default_factory=list)
    solve_time_max_s: list[float] = field(default_factory=list)  # per step: max over sets
    solve_time_sum_s: list[float] = field(default_factory=list)  # per step: sum over sets
    config_time_s: list[float] = field(default_factory=list)  # at steps that reconfigured
    set_count: list[int] = field(default_factory=list)  # per step
    set_mean_size: list[float] = field(default_factory=list)  # per step
    # per step: pairs of robots in one set, who exchange plans (the cost of coordinating)
    coordinated_pairs: list[int] = field(default_factory=list)
    # step, set: set-solves whose plan came inside r_v and were solved again from a clear guess
    restored_solves: list[dict[str, Any]] = field(default_factory=list)
    # step, set, depth_m: set-solves that started inside r_v (constraints.start_relief_s)
    started_inside: list[dict[str, Any]] = field(default_factory=list)
    min_agent_distance_m: float = math.inf  # centre to centre, over the episode
    min_wall_clearance_m: float = math.inf  # centre to nearest physical boundary
    trajectories: dict[str, list[list[float]]] = field(default_factory=dict)  # agent -> [[x, y]]
    # agent -> metres gained along its route since reset, [0] at reset then one per step it was
    # live (the sum of the env's "progress" reward term: the decrease of its distance to go).
    route_progress_m: dict[str, list[float]] = field(default_factory=dict)
    wall_time_s: float = 0.0
    provenance: dict[str, Any] = field(default_factory=dict)  # host, machine, commit, packages

    @property
    def completed(self) -> bool:
        return len(self.completion_step) == len(self.agents)

    @property
    def task_time_steps(self) -> int | None:
        """Completion time of the last agent, in control steps (paper, Table III)."""
        return max(self.completion_step.values()) if self.completed else None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        for key in ("min_agent_distance_m", "min_wall_clearance_m"):
            if math.isinf(d[key]):
                d[key] = None
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EpisodeRecord:
        d = dict(d)
        for key in ("min_agent_distance_m", "min_wall_clearance_m"):
            if d.get(key) is None:
                d[key] = math.inf
        return cls(**d)


class _WallDistance:
    """Distance from points to the physical boundaries of a world snapshot (shapely STRtree)."""

    def __init__(self, world: WorldModel) -> None:
        self.version = world.version
        shapes = [
            shapely.Polygon(b.vertices) if b.closed else shapely.LineString(b.vertices)
            for b in world.boundaries.values()
            if b.kind.physical
        ]
        self._union = shapely.union_all(shapes) if shapes else None

    def __call__(self, xy: np.ndarray) -> float:
        if self._union is None or len(xy) == 0:
            return math.inf
        return float(np.min(shapely.distance(shapely.points(xy), self._union)))


def run_episode(
    env: Any,
    policy: Any,
    *,
    seed: int,
    scenario: str,
    configuration: str,
    on_step: Callable[[int, Mapping[str, Any]], None] | None = None,
    on_reset: Callable[[Any], None] | None = None,
) -> EpisodeRecord:
    """Run one seeded episode of ``policy`` in ``env`` and record it.

    Args:
        env: a ``semnav_env`` ParallelEnv (not yet reset).
        policy: anything with ``reset(view)`` and ``predict(observations, view)``.
        seed: passed to ``env.reset``; the same seed gives the same record.
        scenario, configuration: labels stored in the record.
        on_step: called with the step index and the policy's telemetry after every step
            (progress bars, rendering).
        on_reset: called with the world view after the reset, before the first step (a
            recorder logs the map and the start poses: ``semnav_bench.replay``).

    Example:
        >>> import semnav_env
        >>> from controllers import SemanticMPC
        >>> env = semnav_env.parallel_env("scenario1")
        >>> record = run_episode(env, SemanticMPC(coordination="dynamic"), seed=0,
        ...                      scenario="scenario1", configuration="dynamic")  # doctest: +SKIP
    """
    import time

    start = time.perf_counter()
    observations, infos = env.reset(seed=seed)
    view = env.world_view
    policy.reset(view)
    if on_reset is not None:
        on_reset(view)
    record = EpisodeRecord(
        scenario=scenario, configuration=configuration, seed=seed, agents=list(env.possible_agents)
    )
    walls = _WallDistance(view.world)
    _record_positions(record, view, walls)
    # Summed from the reward term rather than read from the observation, whose distance to go is
    # clipped at the map's extent (a long route would look stalled at the clip).
    progress = dict.fromkeys(record.agents, 0.0)
    for agent in record.agents:
        record.route_progress_m[agent] = [0.0]

    step = 0
    while env.agents:
        # Agents that finished last step still have an observation; only live agents act.
        live = {a: observations[a] for a in env.agents}
        actions, telemetry = policy.predict(live, view)
        observations, _rewards, _terminations, _truncations, infos = env.step(actions)
        step += 1
        _record_telemetry(record, step, telemetry)
        for agent, info in infos.items():
            for hit in info.get("collisions", ()):
                record.collisions.append({"step": step, "agent": agent, **hit})
            if info.get("reached_goal"):
                record.completion_step.setdefault(agent, step)
            progress[agent] += float(info.get("reward_terms", {}).get("progress", 0.0))
            # 0.1 mm: far below the deadlock test's 5 cm, and it keeps the JSON lines short.
            record.route_progress_m[agent].append(round(progress[agent], 4))
        if walls.version != view.world.version:
            walls = _WallDistance(view.world)
        _record_positions(record, view, walls)
        if on_step is not None:
            on_step(step, telemetry)
    record.steps = step
    record.wall_time_s = time.perf_counter() - start
    return record


def _record_telemetry(
    record: EpisodeRecord, step: int, telemetry: Telemetry | Mapping[str, Any]
) -> None:
    solve = telemetry.get("solve_time_s") or {}
    if solve:
        record.solve_time_max_s.append(max(solve.values()))
        record.solve_time_sum_s.append(sum(solve.values()))
    config = telemetry.get("config_time_s")
    if config is not None:
        record.config_time_s.append(float(config))
    sets = telemetry.get("sets")
    if sets:
        record.set_count.append(len(sets))
        record.set_mean_size.append(float(np.mean([len(s) for s in sets])))
        record.coordinated_pairs.append(sum(len(s) * (len(s) - 1) // 2 for s in sets))
    for key in telemetry.get("restored") or ():
        record.restored_solves.append({"step": step, "set": str(key)})
    for key, depth in (telemetry.get("started_inside") or {}).items():
        record.started_inside.append({"step": step, "set": str(key), "depth_m": float(depth)})
    for key, raw in (telemetry.get("status") or {}).items():
        status = SolveStatus.parse(raw)
        if status.failed:
            entry: dict[str, Any] = {"step": step, "set": str(key), "status": status.value}
            if str(raw) != status.value:  # e.g. "solver_failed: <exception>": keep the why
                entry["detail"] = str(raw)
            record.solver_failures.append(entry)


def _record_positions(record: EpisodeRecord, view: WorldView, walls: _WallDistance) -> None:
    states = view.states()
    if not states:
        return
    names = sorted(states)
    xy = np.array([states[a][:2] for a in names], dtype=float)
    for agent, p in zip(names, xy, strict=True):
        record.trajectories.setdefault(agent, []).append([float(p[0]), float(p[1])])
    record.min_wall_clearance_m = min(record.min_wall_clearance_m, walls(xy))
    if len(xy) > 1:
        d = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
        d[np.diag_indices(len(xy))] = np.inf
        record.min_agent_distance_m = min(record.min_agent_distance_m, float(d.min()))
