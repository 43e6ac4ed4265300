"""Sweeps of scenarios x configurations x seeded runs, resumable, on local processes or Ray.

Each finished run is appended as one JSON line to ``records.jsonl`` in the results folder, so an
interrupted sweep continues where it stopped: runs already recorded are not repeated.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from semnav_bench.rollout import EpisodeRecord, run_episode

PAPER_SCENARIOS = ("scenario1", "scenario2", "scenario3", "scenario4")
PAPER_CONFIGURATIONS = ("always", "dynamic", "never")
# Configurations without the MPC: the PPO navigation policy, navground's reactive planners.
REACTIVE_CONFIGURATIONS = ("orca", "hrvo")
POLICY_CONFIGURATIONS = ("rl", *REACTIVE_CONFIGURATIONS)
RECORDS_FILE = "records.jsonl"


@dataclass(frozen=True, kw_only=True)
class Job:
    """One run: a scenario, a configuration ``coordination[/formulation]`` and a seed."""

    scenario: str
    configuration: str
    seed: int

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.scenario, self.configuration, self.seed)


def parse_configuration(configuration: str) -> tuple[str, str]:
    """``"always/paper"`` -> ``("always", "paper")``; the formulation defaults to ``fast``."""
    coordination, _, formulation = configuration.partition("/")
    if not coordination:
        raise ValueError(f"configuration {configuration!r}: empty coordination strategy")
    return coordination, formulation or "fast"


def validate_configuration(configuration: str) -> None:
    """Raise ``ValueError`` for a configuration ``make_policy`` would not build, before any run
    starts (a typo would otherwise fail in every worker, after the sweep is under way)."""
    if configuration in POLICY_CONFIGURATIONS:
        if configuration in REACTIVE_CONFIGURATIONS:
            try:
                import controllers.reactive  # noqa: F401
            except ImportError as exc:
                raise ValueError(f"configuration {configuration!r} needs controllers.reactive "
                                 f"and navground: {exc}") from exc
        return
    coordination, formulation = parse_configuration(configuration)
    from controllers.coordination import available_strategies
    from controllers.mpc.params import FORMULATIONS

    if coordination not in available_strategies():
        raise ValueError(f"configuration {configuration!r}: unknown coordination "
                         f"{coordination!r}; use one of {available_strategies()} or "
                         f"{POLICY_CONFIGURATIONS}")
    if formulation not in FORMULATIONS:
        raise ValueError(f"configuration {configuration!r}: unknown formulation "
                         f"{formulation!r}; use one of {FORMULATIONS}")


def make_policy(configuration: str) -> Any:
    """The policy a configuration names: ``rl`` (the shipped PPO navigation policy, no MPC),
    ``orca`` or ``hrvo`` (navground's reactive planners, no MPC), or the semantic MPC with the
    named coordination strategy and formulation."""
    if configuration == "rl":
        from controllers.rl_navigation import make_rl_policy

        return make_rl_policy()
    if configuration in REACTIVE_CONFIGURATIONS:
        # Lazy: navground is only needed by sweeps that run these.
        from controllers.reactive import make_reactive_policy

        return make_reactive_policy(configuration)
    from controllers import SemanticMPC

    coordination, formulation = parse_configuration(configuration)
    return SemanticMPC(coordination=coordination, formulation=formulation)


def run_job(job: Job) -> dict[str, Any]:
    """Run one job in this process and return its record as a dict (picklable for any backend),
    stamped with the provenance of the process that ran it (a Ray worker may be another host)."""
    import semnav_env
    from semnav_bench.provenance import provenance

    env = semnav_env.parallel_env(job.scenario)
    try:
        record = run_episode(env, make_policy(job.configuration), seed=job.seed,
                             scenario=job.scenario, configuration=job.configuration)
    finally:
        env.close()
    record.provenance = dict(provenance())
    return record.to_dict()


def plan(scenarios: Sequence[str], configurations: Sequence[str], runs: int,
         base_seed: int = 0) -> list[Job]:
    """All jobs of a sweep. Run ``k`` of every configuration uses seed ``base_seed + k``, so the
    configurations are compared on the same random start poses."""
    for configuration in configurations:
        validate_configuration(configuration)
    return [Job(scenario=s, configuration=c, seed=base_seed + k)
            for s in scenarios for c in configurations for k in range(runs)]


def load_records(results: Path) -> list[EpisodeRecord]:
    path = Path(results) / RECORDS_FILE
    if not path.exists():
        return []
    lines = path.read_text(encoding="utf-8").splitlines()
    records = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            records.append(EpisodeRecord.from_dict(json.loads(line)))
        except (json.JSONDecodeError, TypeError) as exc:
            # A last line cut short by an interruption is the expected damage: that run reruns.
            if lineno == len(lines):
                continue
            raise ValueError(f"{path}:{lineno}: not a valid episode record ({exc})") from exc
    return records


def run_sweep(
    jobs: Iterable[Job],
    results: Path,
    *,
    backend: str = "process",
    workers: int | None = None,
    ray_address: str | None = None,
    on_record: Callable[[EpisodeRecord], None] | None = None,
    command: str | None = None,
) -> list[EpisodeRecord]:
    """Run the jobs not yet in ``results/records.jsonl`` and append each record as it finishes.

    Args:
        jobs: the sweep's plan (see ``plan``).
        results: results folder (created if needed).
        backend: ``"process"`` (local worker processes) or ``"ray"`` (an existing cluster at
            ``ray_address``, else a local instance with ``workers`` CPUs).
        workers: parallel runs (default: the machine's cores).
        on_record: called with each new record (progress bars).
        command: the command line that ran the sweep, stored in each new record's provenance.

    Returns:
        All records of the plan, the earlier ones included, in plan order.
    """
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)
    jobs = list(jobs)
    done = {(r.scenario, r.configuration, r.seed): r for r in load_records(results)}
    todo = [j for j in jobs if j.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    runner = {"process": _run_processes, "ray": _run_ray}.get(backend)
    if runner is None:
        raise ValueError(f"unknown backend {backend!r}: use 'process' or 'ray'")

    _drop_partial_last_line(results / RECORDS_FILE)
    with (results / RECORDS_FILE).open("a", encoding="utf-8") as sink:
        for record_dict in runner(todo, workers, ray_address):
            if command is not None:
                record_dict.setdefault("provenance", {})["command"] = command
            sink.write(json.dumps(record_dict) + "\n")
            sink.flush()
            record = EpisodeRecord.from_dict(record_dict)
            done[(record.scenario, record.configuration, record.seed)] = record
            if on_record is not None:
                on_record(record)
    return [done[j.key] for j in jobs]


def _drop_partial_last_line(path: Path) -> None:
    """Cut a last line an interruption left without its newline, so appends start clean."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        path.write_bytes(data[: data.rfind(b"\n") + 1])


def _run_processes(jobs: list[Job], workers: int, _address: str | None):
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield run_job(job)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: CasADi and pymunk hold native state that is not safe to fork mid-use.
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = [pool.submit(run_job, job) for job in jobs]
        for future in as_completed(futures):
            yield future.result()


def _run_ray(jobs: list[Job], workers: int, address: str | None):
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs the 'ray' extra: pip install 'semnav[ray]'") \
            from exc
    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_job)
        pending = [remote.remote(job) for job in jobs]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            yield ray.get(ready[0])
    finally:
        if started:
            ray.shutdown()
