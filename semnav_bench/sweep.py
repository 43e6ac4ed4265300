"""Sweeps of scenarios x configurations x seeded runs, resumable, on local processes or Ray.

Each finished run is appended as one JSON line to ``records.jsonl`` in the results folder, so an
interrupted sweep continues where it stopped: runs already recorded are not repeated.

What an interruption can and cannot lose:

* A record is written with one ``write`` of the whole line on a file opened for appending, then
  flushed and fsync'ed before the next run is taken: a kill (even SIGKILL, or a power cut after
  the fsync) leaves every finished run's line whole. If the file still ends in a damaged line
  (cut short by a crash of an older version, a full disk, an editor), :func:`repair_records`
  moves that line aside to ``records.jsonl.partial`` and says so (:class:`RecordsRepaired`)
  before the sweep appends anything; that run reruns.
* SIGINT (Ctrl-C) stops the sweep at once: queued runs are cancelled, running workers are
  terminated (their runs rerun on resume), every finished run is on disk, and
  ``KeyboardInterrupt`` propagates to the caller. Workers ignore SIGINT themselves (a terminal
  sends it to the whole process group), so they never die mid-record with a traceback.
* Workers exit on their own within about a second when the sweep's process dies (SIGKILL
  included): a watchdog thread in each polls its parent.
* Everything a run needs is checked in :func:`plan`, before the first run: the number of runs,
  every configuration name and every scenario (its file, its map, its routes).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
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
PARTIAL_SUFFIX = ".partial"  # records.jsonl's damaged last line goes to records.jsonl.partial
_WATCHDOG_PERIOD_S = 0.5  # how often a worker checks that the sweep's process is alive


class RecordsRepaired(UserWarning):
    """``records.jsonl`` ended in a damaged line, which was moved aside (the run reruns)."""


@dataclass(frozen=True, kw_only=True)
class Job:
    """One run: a scenario, a configuration ``coordination[/formulation]`` and a seed; and
    ``mpc_config``, changes to the MPC's ``MPCConfig`` as canonical JSON (``""``: its defaults;
    see :func:`mpc_config_json`), stored in the run's provenance."""

    scenario: str
    configuration: str
    seed: int
    mpc_config: str = ""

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
                raise ValueError(
                    f"configuration {configuration!r} needs controllers.reactive "
                    f"and navground: {exc}"
                ) from exc
        return
    coordination, formulation = parse_configuration(configuration)
    from controllers.coordination import available_strategies
    from controllers.mpc.formulations import formulation_class

    if coordination not in available_strategies():
        raise ValueError(
            f"configuration {configuration!r}: unknown coordination "
            f"{coordination!r}; use one of {available_strategies()} or "
            f"{POLICY_CONFIGURATIONS}"
        )
    try:
        formulation_class(formulation)
    except ValueError as exc:
        raise ValueError(f"configuration {configuration!r}: {exc}") from None


def mpc_config_json(changes: str | Mapping[str, Any] | None) -> str:
    """Changes to ``MPCConfig`` (a JSON object of its groups, or the mapping) as the canonical
    JSON a :class:`Job` carries (``""`` for none: ``changes`` None or empty), checked: text that
    is not a JSON object, an unknown group or field, or a value its checks reject, raises
    ``ValueError`` naming it before any run starts (``semnav run`` and ``semnav bench``).

    Example:
        >>> mpc_config_json('{"traffic": {"approach_m": 0}}')
        '{"traffic": {"approach_m": 0}}'
    """
    if changes is None:
        return ""
    if isinstance(changes, str):
        try:
            changes = json.loads(changes)
        except json.JSONDecodeError as exc:
            raise ValueError(f"MPC config changes: not JSON ({exc}): {changes!r}") from None
    if not isinstance(changes, Mapping):
        raise ValueError(f"MPC config changes must be a JSON object, got {changes!r}")
    from controllers.mpc.params import MPCConfig

    try:
        MPCConfig().with_changes(changes)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"MPC config changes {json.dumps(changes)}: {exc}") from None
    return json.dumps(changes, sort_keys=True) if changes else ""


def make_policy(configuration: str, mpc_config: str = "") -> Any:
    """The policy a configuration names: ``rl`` (the shipped PPO navigation policy, no MPC),
    ``orca`` or ``hrvo`` (navground's reactive planners, no MPC), or the semantic MPC with the
    named coordination strategy and formulation, its ``MPCConfig`` changed by ``mpc_config``
    (:func:`mpc_config_json`; the other policies take none)."""
    if configuration == "rl":
        from controllers.rl_navigation import make_rl_policy

        return make_rl_policy()
    if configuration in REACTIVE_CONFIGURATIONS:
        # Lazy: navground is only needed by sweeps that run these.
        from controllers.reactive import make_reactive_policy

        return make_reactive_policy(configuration)
    from controllers import SemanticMPC
    from controllers.mpc.params import MPCConfig

    coordination, formulation = parse_configuration(configuration)
    config = MPCConfig().with_changes(json.loads(mpc_config)) if mpc_config else None
    return SemanticMPC(coordination=coordination, formulation=formulation, config=config)


def run_job(job: Job) -> dict[str, Any]:
    """Run one job in this process and return its record as a dict (picklable for any backend),
    stamped with the provenance of the process that ran it (a Ray worker may be another host)."""
    import semnav_env
    from semnav_bench.provenance import provenance

    env = semnav_env.parallel_env(job.scenario)
    try:
        policy = make_policy(job.configuration, job.mpc_config)
        try:
            record = run_episode(
                env,
                policy,
                seed=job.seed,
                scenario=job.scenario,
                configuration=job.configuration,
            )
        finally:
            close = getattr(policy, "close", None)  # e.g. the MPC's set-solver workers
            if close is not None:
                close()
    finally:
        env.close()
    record.provenance = dict(provenance())
    if job.mpc_config:
        record.provenance["mpc_config"] = json.loads(job.mpc_config)
    return record.to_dict()


def validate_scenario(scenario: str) -> None:
    """Load ``scenario`` (a built-in name or a file) with its map, so that a bad one fails here
    as a ``ScenarioError``/``MapError`` naming it, not in every worker of a started sweep."""
    from semnav_env.semantics import load_scenario

    if not isinstance(scenario, str) or not scenario:
        raise ValueError(f"scenario must be a built-in name or a file path, got {scenario!r}")
    load_scenario(scenario)


def plan(
    scenarios: Sequence[str],
    configurations: Sequence[str],
    runs: int,
    base_seed: int = 0,
    mpc_config: str | Mapping[str, Any] | None = None,
) -> list[Job]:
    """All jobs of a sweep. Run ``k`` of every configuration uses seed ``base_seed + k``, so the
    configurations are compared on the same random start poses; every MPC runs with the
    ``MPCConfig`` changes ``mpc_config`` (:func:`mpc_config_json`).

    Raises:
        ValueError: ``runs`` or ``base_seed`` not a usable integer, no scenario or
            configuration, an unknown configuration name, or bad MPC config changes.
        ScenarioError, MapError: a scenario (or its map) that cannot be loaded.
    """
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(
            f"runs must be an integer >= 1 (runs per scenario and configuration), got {runs!r}"
        )
    if isinstance(base_seed, bool) or not isinstance(base_seed, int) or base_seed < 0:
        raise ValueError(f"the first seed must be an integer >= 0, got {base_seed!r}")
    if not scenarios:
        raise ValueError("a sweep needs at least one scenario")
    if not configurations:
        raise ValueError("a sweep needs at least one configuration")
    for configuration in configurations:
        validate_configuration(configuration)
    changes = mpc_config_json(mpc_config or None)
    for scenario in dict.fromkeys(scenarios):
        validate_scenario(scenario)
    return [
        Job(scenario=s, configuration=c, seed=base_seed + k, mpc_config=changes)
        for s in scenarios
        for c in configurations
        for k in range(runs)
    ]


def load_records(results: Path) -> list[EpisodeRecord]:
    """The records of ``results/records.jsonl`` (none if it does not exist).

    A damaged *last* line (a run cut short by a crash) is skipped with a
    :class:`RecordsRepaired` warning: reading never changes the file (:func:`run_sweep` repairs
    it before it appends). A damaged line anywhere else is a ``ValueError`` naming the line.
    """
    path = Path(results) / RECORDS_FILE
    if not path.exists():
        return []
    data = path.read_bytes()
    lines = data.splitlines()
    records = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        record = _parse_record(line)
        if isinstance(record, EpisodeRecord):
            records.append(record)
        elif lineno == len(lines):
            warnings.warn(
                f"{path}:{lineno}: ignoring a damaged last line ({record}); the next "
                "sweep moves it aside and reruns that run",
                RecordsRepaired,
                stacklevel=2,
            )
        else:
            raise ValueError(f"{path}:{lineno}: not a valid episode record ({record})")
    return records


def _parse_record(line: bytes) -> EpisodeRecord | str:
    """The record of one line, or why it is not one."""
    try:
        return EpisodeRecord.from_dict(json.loads(line.decode("utf-8")))
    except (UnicodeDecodeError, json.JSONDecodeError, TypeError, AttributeError) as exc:
        return f"{type(exc).__name__}: {exc}"


def repair_records(results: Path) -> str | None:
    """Make ``results/records.jsonl`` end in a whole line before anything is appended to it.

    A damaged last line (not a record: cut short by a crash, or garbage) is moved to
    ``records.jsonl.partial`` (appended there, so nothing is ever lost) and cut from the file;
    a whole record that only lacks its newline gets one. Returns a message saying what was
    done (also issued as a :class:`RecordsRepaired` warning), or None if the file was whole.
    """
    path = Path(results) / RECORDS_FILE
    if not path.exists():
        return None
    data = path.read_bytes()
    body = data[:-1] if data.endswith(b"\n") else data
    start = body.rfind(b"\n") + 1  # the last line starts here
    last = body[start:]
    lineno = data.count(b"\n", 0, start) + 1
    if not last.strip() or isinstance(_parse_record(last), EpisodeRecord):
        if data.endswith(b"\n") or not data:
            return None
        with path.open("ab") as f:
            f.write(b"\n")
            f.flush()
            os.fsync(f.fileno())
        message = f"{path}:{lineno}: the last record had no newline; added it"
    else:
        aside = path.with_name(path.name + PARTIAL_SUFFIX)
        with aside.open("ab") as f:
            f.write(last + b"\n")
            f.flush()
            os.fsync(f.fileno())
        with path.open("r+b") as f:
            f.truncate(start)
            f.flush()
            os.fsync(f.fileno())
        message = (
            f"{path}:{lineno}: damaged last line ({len(last)} bytes, "
            f"{_parse_record(last)}) moved to {aside}; that run reruns"
        )
    warnings.warn(message, RecordsRepaired, stacklevel=2)
    return message


def _append_line(fd: int, line: str) -> None:
    """Append one whole record line: a single ``write`` on an ``O_APPEND`` descriptor (so no
    other line can interleave and a signal cannot split it), then fsync (so a kill or a crash
    after it cannot take the line back)."""
    data = line.encode("utf-8")
    view = memoryview(data)
    while view:  # a regular file takes it in one call; loop for the pathological short write
        view = view[os.write(fd, view) :]
    os.fsync(fd)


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

    Raises:
        KeyboardInterrupt: on SIGINT, within about a second, with every finished run recorded.
    """
    results = Path(results)
    results.mkdir(parents=True, exist_ok=True)
    jobs = list(jobs)
    repair_records(results)
    done = {(r.scenario, r.configuration, r.seed): r for r in load_records(results)}
    for j in jobs:  # a resumed run must be the run this sweep would make
        if j.key in done and (made := _mpc_config_of(done[j.key])) != j.mpc_config:
            raise ValueError(
                f"{results / RECORDS_FILE}: run {j.key} was recorded with MPC config changes "
                f"{made or 'none'}, this sweep's are {j.mpc_config or 'none'}; use another "
                "results folder"
            )
    todo = [j for j in jobs if j.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    runner = {"process": _run_processes, "ray": _run_ray}.get(backend)
    if runner is None:
        raise ValueError(f"unknown backend {backend!r}: use 'process' or 'ray'")

    # closing(): on an interrupt between two records the runner still stops its workers now,
    # not whenever the generator happens to be collected.
    fd = os.open(results / RECORDS_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        with contextlib.closing(runner(todo, workers, ray_address)) as finished:
            for record_dict in finished:
                if command is not None:
                    record_dict.setdefault("provenance", {})["command"] = command
                _append_line(fd, json.dumps(record_dict) + "\n")
                record = EpisodeRecord.from_dict(record_dict)
                done[(record.scenario, record.configuration, record.seed)] = record
                if on_record is not None:
                    on_record(record)
    finally:
        os.close(fd)
    return [done[j.key] for j in jobs]


def _mpc_config_of(record: EpisodeRecord) -> str:
    """The MPC config changes a record's run was made with, as a :class:`Job` carries them."""
    changes = (record.provenance or {}).get("mpc_config")
    return json.dumps(changes, sort_keys=True) if changes else ""


def _worker_init(parent: int) -> None:
    """Set up a sweep worker: ignore SIGINT (the sweep's process decides, see the module
    docstring) and exit when the process that started it is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            if os.getppid() != parent:  # re-parented: the sweep's process died
                os._exit(1)
            threading.Event().wait(_WATCHDOG_PERIOD_S)

    threading.Thread(target=watch, name="semnav-parent-watchdog", daemon=True).start()


def _stop_pool(pool: Any) -> None:
    """Cancel the queued runs and terminate the running ones, without waiting for them."""
    # ProcessPoolExecutor has no public way to stop running tasks (3.14 adds
    # terminate_workers()); its process table is the only handle, and shutdown() drops it.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        if p.is_alive():
            p.terminate()
    for p in processes:
        p.join(timeout=5.0)


def _run_processes(jobs: list[Job], workers: int, _address: str | None) -> Iterator[dict[str, Any]]:
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            yield run_job(job)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: CasADi and pymunk hold native state that is not safe to fork mid-use.
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_worker_init, initargs=(os.getpid(),)
    )
    try:
        futures = [pool.submit(run_job, job) for job in jobs]
        for future in as_completed(futures):
            yield future.result()
    except BaseException:
        # Ctrl-C, the caller closing us (GeneratorExit) or a failed run: stop now. Leaving the
        # pool's context manager instead would run every queued job first.
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _run_ray(jobs: list[Job], workers: int, address: str | None):
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "the ray backend needs the 'ray' extra: pip install 'semnav[ray]'"
        ) from exc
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
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                yield ray.get(ready[0])
        except BaseException:
            # Interrupted or failed: an external cluster would otherwise run the rest.
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        if started:
            ray.shutdown()
