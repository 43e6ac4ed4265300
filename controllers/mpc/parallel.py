"""Coordinating sets solved in parallel (issue 20): local worker processes or Ray actors.

The sets of one control step are independent problems. :meth:`SemanticMPC._set_solver`
writes one set's solve (warm start, repair rounds, solo guesses of a cold joint start) as a
generator that *yields* each problem (a :class:`SolveRequest`) and is sent its solution; the
geometry between two solves (linearised walls and pairs) stays in the policy's process, only
the solves move. :func:`solve_here` drives one generator with the local
:class:`~controllers.mpc.formulations.ProblemCache` (the serial path); a
:class:`SetSolverPool` drives all of a step's generators at once on its workers:

* every worker keeps a ``ProblemCache`` of its own: a shape is compiled once per worker that
  gets it, and a problem goes to an idle worker that already holds its shape; only when no
  idle worker holds it does another one compile it (a compile costs much more than waiting,
  but an idle core costs more over an episode than one compile);
* larger sets are dispatched first (longest job first, for the step's makespan);
* a worker that dies or stays silent longer than ``MPCConfig.parallel.timeout_s`` on one problem
  fails that problem with :class:`WorkerCrashed` (thrown into the set's generator, which records
  ``solver_failed`` and its fallback applies) and is restarted; the step goes on;
* on any other exception (Ctrl-C) in the middle of a step, or :meth:`close`, the workers are
  stopped; worker processes also exit when the policy's process goes away (pipe closed,
  parent watchdog), so none is left behind.

The solution of a problem does not depend on which process solves it (same compiled code,
same inputs, same warm start), so the actions are the serial solve's: the tests compare action
hashes.

Example:
    >>> from controllers.mpc.params import MPCConfig
    >>> from semnav_env.robot import RobotParams
    >>> make_pool(MPCConfig(), RobotParams()) is None  # parallel.workers=0: serial
    True
"""

from __future__ import annotations

import contextlib
import os
import pickle
import threading
import time
from collections import deque
from collections.abc import Generator, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from controllers.mpc.formulations import ProblemCache, ProblemShape, SetInputs, SetSolution
from controllers.mpc.params import MPCConfig
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams

_PICKLE = pickle.HIGHEST_PROTOCOL
_POLL_S = 0.5  # how often a waiting pool checks its workers' health


class SolveRequest(NamedTuple):
    """One problem of a set's solve: what :meth:`CompiledProblem.solve` is called with."""

    shape: ProblemShape
    inp: SetInputs
    warm: SetSolution | None
    max_qp: int | None


# What a set's solve returns: (solution, status, QPs).
SetResult = tuple[SetSolution | None, SolveStatus, int]
SetSolver = Generator[SolveRequest, SetSolution, SetResult]
# A message between a pool and its workers: (kind, *payload).
Message = tuple[Any, ...]


class WorkerCrashed(RuntimeError):
    """The worker solving a problem died or stopped answering; the problem failed."""


class RemoteSolveError(RuntimeError):
    """A solve raised on a worker an exception that could not be sent back as itself."""


def solve_here(gen: SetSolver, cache: ProblemCache) -> SetResult:
    """Drive one set's generator in this process; returns what the generator returns."""
    try:
        req = next(gen)
        while True:
            try:
                sol = cache.get(req.shape).solve(req.inp, req.warm, max_qp=req.max_qp)
            except Exception as exc:  # the generator decides (solver_failed, fallback)
                req = gen.throw(exc)
            else:
                req = gen.send(sol)
    except StopIteration as stop:
        result: SetResult = stop.value
        return result


def make_pool(config: MPCConfig, robot: RobotParams) -> SetSolverPool | None:
    """The pool ``config.parallel`` asks for (``workers``, ``backend``), or None: serial."""
    if config.parallel.workers <= 0:
        return None
    if config.parallel.backend == "ray":
        return RayPool(config, robot)
    return ProcessPool(config, robot)


# ---------------------------------------------------------------------------------- workers
def _handle(cache: ProblemCache, msg: Message) -> Message | None:
    """A worker's answer to one message: (kind, payload, work_s, compile_s, builds); None:
    stop."""
    kind = msg[0]
    if kind == "stop":
        return None
    t0, b0, n0 = time.perf_counter(), cache.build_time_s, cache.builds
    if kind == "compile":
        cache.get(msg[1])
        out: Message = ("compiled", msg[1])
    elif kind == "solve":
        req: SolveRequest = msg[1]
        try:
            out = ("sol", cache.get(req.shape).solve(req.inp, req.warm, max_qp=req.max_qp))
        except Exception as exc:
            try:
                pickle.dumps(exc, _PICKLE)
            except Exception:
                exc = RemoteSolveError(f"{type(exc).__name__}: {exc}")
            out = ("err", exc)
    elif kind == "ping":
        out = ("pong", os.getpid())
    else:
        raise ValueError(f"solver worker: unknown message {kind!r}")
    return (*out, time.perf_counter() - t0, cache.build_time_s - b0, cache.builds - n0)


def _watch_parent(parent: int) -> None:
    def watch() -> None:
        while True:
            if os.getppid() != parent:  # re-parented: the policy's process died
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="semnav-solver-watchdog", daemon=True).start()


def _process_worker(conn: Any, config: MPCConfig, robot: RobotParams, parent: int) -> None:
    """Entry point of a local worker process: answer messages until stopped or orphaned."""
    _watch_parent(parent)
    cache = ProblemCache(config, robot)
    while True:
        try:
            data = conn.recv_bytes()
        except (EOFError, OSError):  # the pool's end closed: nobody to answer
            return
        reply = _handle(cache, pickle.loads(data))
        if reply is None:
            return
        conn.send_bytes(pickle.dumps(reply, _PICKLE))


class _RaySolver:
    """The Ray actor: one ``ProblemCache`` per actor (wrapped by ``ray.remote`` at use)."""

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        # Ray starts its workers at nice 15 (RAY_worker_niceness); a solver actor runs at the
        # driver's priority, as the local worker processes do (an unprivileged user cannot
        # lower it again: then it stays where Ray put it).
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, 0, os.getpriority(os.PRIO_PROCESS, os.getppid()))
        self.cache = ProblemCache(config, robot)

    def handle(self, msg: Message) -> Message | None:
        return _handle(self.cache, msg)

    def pid(self) -> int:
        return os.getpid()


# ---------------------------------------------------------------------------------- the pool
@dataclass
class _Sent:
    kind: str  # "solve" or "compile"
    t_send: float
    job: int = -1  # index of the set's generator (solve)


@dataclass
class _Worker:
    held: set[ProblemShape] = field(default_factory=set)  # compiled or queued to compile
    sent: deque[_Sent] = field(default_factory=deque)  # messages without an answer, in order

    @property
    def idle(self) -> bool:
        return not self.sent


class SetSolverPool:
    """Solves the sets of a step on ``config.parallel.workers`` workers (see the module doc).

    Subclasses give the transport: ``_start(w)``, ``_send(w, msg)``, ``_replies(timeout)``,
    ``_kill(w)``, ``_shutdown()``.
    """

    backend = ""

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        if config.parallel.workers < 1:
            raise ValueError(
                f"SetSolverPool: MPCConfig.parallel.workers must be >= 1: {config.parallel.workers}"
            )
        self.config, self.robot = config, robot
        self.n_workers = config.parallel.workers
        self._workers = [_Worker() for _ in range(self.n_workers)]
        self.crashes = 0
        self.closed = False
        for w in range(self.n_workers):
            self._start(w)

    def serves(self, config: MPCConfig, robot: RobotParams) -> bool:
        """Were this pool's workers built for ``config`` and ``robot``?"""
        return not self.closed and config == self.config and robot == self.robot

    # -------------------------------------------------------------- transport (subclasses)
    def _start(self, w: int) -> None:
        raise NotImplementedError

    def _send(self, w: int, msg: Message) -> None:
        raise NotImplementedError

    def _replies(self, timeout: float) -> list[tuple[int, Message | None]]:
        """Answers that arrived (at most ``timeout`` s of waiting), in each worker's order;
        ``(w, None)``: worker ``w`` died."""
        raise NotImplementedError

    def _kill(self, w: int) -> None:
        raise NotImplementedError

    def _shutdown(self) -> None:
        pass

    # -------------------------------------------------------------- scheduling
    def prepare(self, shape: ProblemShape) -> None:
        """Compile ``shape`` on the worker holding fewest shapes, unless one holds it already
        (not waited for: the worker answers before its next problem)."""
        if self.closed or any(shape in wk.held for wk in self._workers):
            return
        w = min(range(self.n_workers), key=lambda i: (len(self._workers[i].held), i))
        self._post(w, ("compile", shape), _Sent("compile", time.perf_counter()))

    def _post(self, w: int, msg: Message, sent: _Sent) -> bool:
        wk = self._workers[w]
        if msg[0] in ("compile", "solve"):
            wk.held.add(msg[1] if msg[0] == "compile" else msg[1].shape)
        wk.sent.append(sent)
        try:
            self._send(w, msg)
        except (BrokenPipeError, EOFError, OSError):
            return False  # dead: found by _replies
        return True

    def _pick(self, w: int, ready: list[tuple[int, SolveRequest]]) -> int:
        """Index into ``ready`` (not empty, sorted by priority) of the problem idle worker
        ``w`` takes: one whose shape it holds, else one no worker holds, else the first."""
        held = self._workers[w].held
        for k, (_, req) in enumerate(ready):
            if req.shape in held:
                return k
        for k, (_, req) in enumerate(ready):
            if not any(req.shape in wk.held for wk in self._workers):
                return k
        return 0

    def run(
        self,
        gens: Sequence[SetSolver],
        tel: dict[str, Any] | None = None,
        sizes: Sequence[int] | None = None,
    ) -> list[tuple[SetSolution | None, SolveStatus, int, float]]:
        """Drive every generator to its end on the workers; returns, in order, each one's
        result extended by its solve time (its geometry here + its problems' solve time on a
        worker, compiles excluded). The generators start largest set first (``sizes``: robots
        per set; None: in order), and each first problem is sent as soon as it is ready, so the
        workers solve while the later sets' geometry is done here. ``tel`` gets
        ``solve_wall_s`` (the whole phase), ``ship_time_s`` (sum over problems of the round
        trip less the worker's time: pickling, transfer, waiting to be read),
        ``worker_compile_s`` and ``worker_builds`` (compiles on the workers, answered this
        step), ``worker_crashes``, ``solve_local_s`` (the generators' own time here),
        ``solve_backend`` and ``solve_workers``."""
        if self.closed:
            raise RuntimeError(f"{type(self).__name__} is closed")
        t_start = time.perf_counter()
        n = len(gens)
        results: list[Any] = [None] * n
        own_s = [0.0] * n  # time in each generator here (geometry between solves)
        work_s = [0.0] * n
        size = [0] * n
        ready: list[tuple[int, SolveRequest]] = []
        stats: dict[str, float] = {"ship": 0.0, "compile": 0.0, "builds": 0, "crashes": 0}

        def advance(i: int, value: Any = None, exc: BaseException | None = None) -> None:
            t0 = time.perf_counter()
            try:
                req = gens[i].throw(exc) if exc is not None else gens[i].send(value)
            except StopIteration as stop:
                results[i] = stop.value
            else:
                size[i] = req.shape.n_agents
                ready.append((i, req))
            finally:
                own_s[i] += time.perf_counter() - t0

        order = sorted(range(n), key=lambda i: -sizes[i]) if sizes is not None else range(n)
        unstarted = deque(order)
        try:
            while unstarted or ready or any(not wk.idle for wk in self._workers):
                ready.sort(key=lambda item: (-size[item[0]], item[0]))
                for w, wk in enumerate(self._workers):
                    if wk.idle and ready:
                        i, req = ready.pop(self._pick(w, ready))
                        self._post(w, ("solve", req), _Sent("solve", time.perf_counter(), i))
                if unstarted:
                    # Answers first, if any are in (a worker waits on them); else the next set's
                    # geometry here while the workers solve.
                    got = self._replies(0.0)
                    if not got:
                        advance(unstarted.popleft())
                        continue
                else:
                    got = self._collect()
                for w, reply in got:
                    sent = self._workers[w].sent.popleft()
                    if reply is None:  # the worker is gone: fail what it had
                        lost = [sent, *self._workers[w].sent]
                        self._restart(w)
                        stats["crashes"] += 1
                        for s in lost:
                            if s.kind == "solve":
                                advance(s.job, exc=WorkerCrashed(self._crash_text(w)))
                        continue
                    kind, payload, t_work, t_compile, builds = reply
                    stats["compile"] += t_compile
                    stats["builds"] += builds
                    if sent.kind != "solve":
                        continue
                    stats["ship"] += max(time.perf_counter() - sent.t_send - t_work, 0.0)
                    work_s[sent.job] += t_work - t_compile
                    if kind == "sol":
                        advance(sent.job, value=payload)
                    else:
                        advance(sent.job, exc=payload)
        except BaseException:
            # Interrupted mid-step: the workers hold stale problems; stop them all.
            self.close()
            raise
        if tel is not None:
            tel["solve_wall_s"] = time.perf_counter() - t_start
            tel["solve_local_s"] = float(sum(own_s))  # the sets' geometry, in this process
            tel["ship_time_s"] = stats["ship"]
            tel["worker_compile_s"] = stats["compile"]
            tel["worker_builds"] = stats["builds"]
            tel["worker_crashes"] = stats["crashes"]
            tel["solve_backend"] = self.backend
            tel["solve_workers"] = self.n_workers
        self.crashes += int(stats["crashes"])
        # Each generator's return value, with its time appended.
        timed: list[Any] = [(*r, own_s[i] + work_s[i]) for i, r in enumerate(results)]
        return timed

    def _collect(self) -> list[tuple[int, Message | None]]:
        """Wait for answers; a worker silent past the timeout is killed (a crash)."""
        while True:
            got = self._replies(_POLL_S)
            if got:
                return got
            now = time.perf_counter()
            for w, wk in enumerate(self._workers):
                if wk.sent and now - wk.sent[0].t_send > self.config.parallel.timeout_s:
                    self._kill(w)
                    return [(w, None)]

    def _restart(self, w: int) -> None:
        self._kill(w)
        self._workers[w] = _Worker()
        self._start(w)

    def _crash_text(self, w: int) -> str:
        return f"{self.backend} solver worker {w} died or hung (restarted)"

    def close(self) -> None:
        """Stop every worker (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for w in range(self.n_workers):
            self._kill(w)
        self._shutdown()

    def __enter__(self) -> SetSolverPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


class ProcessPool(SetSolverPool):
    """Worker processes on this machine (spawned: CasADi's native state is not fork-safe),
    one pipe each."""

    backend = "process"

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        import multiprocessing

        self._ctx = multiprocessing.get_context("spawn")
        self._procs: list[Any] = [None] * config.parallel.workers
        self._conns: list[Any] = [None] * config.parallel.workers
        super().__init__(config, robot)

    def _start(self, w: int) -> None:
        ours, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=_process_worker,
            args=(theirs, self.config, self.robot, os.getpid()),
            name=f"semnav-solver-{w}",
            daemon=True,  # multiprocessing ends it at exit too
        )
        proc.start()
        theirs.close()
        self._procs[w], self._conns[w] = proc, ours

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs if p is not None]

    def _send(self, w: int, msg: Message) -> None:
        self._conns[w].send_bytes(pickle.dumps(msg, _PICKLE))

    def _replies(self, timeout: float) -> list[tuple[int, Message | None]]:
        from multiprocessing.connection import wait

        busy = [w for w, wk in enumerate(self._workers) if not wk.idle]
        handles = [self._conns[w] for w in busy] + [self._procs[w].sentinel for w in busy]
        wait(handles, timeout)
        out: list[tuple[int, Message | None]] = []
        for w in busy:
            conn, got = self._conns[w], 0
            try:
                while got < len(self._workers[w].sent) and conn.poll():
                    out.append((w, pickle.loads(conn.recv_bytes())))
                    got += 1
            except (EOFError, OSError):  # closed mid-answer: the worker died
                out.append((w, None))
                continue
            if got == 0 and not self._procs[w].is_alive():
                out.append((w, None))
        return out

    def _kill(self, w: int) -> None:
        proc, conn = self._procs[w], self._conns[w]
        if conn is not None:
            try:
                if proc is not None and proc.is_alive():
                    conn.send_bytes(pickle.dumps(("stop",), _PICKLE))
            except OSError:
                pass
            conn.close()
        if proc is not None:
            proc.join(timeout=0.5)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=5.0)
        self._procs[w], self._conns[w] = None, None


class RayPool(SetSolverPool):
    """Ray actors (one CPU each), on the cluster ``ray.init`` joined; when Ray is not
    initialised, a local instance with ``parallel.workers`` CPUs is started (and shut down by
    :meth:`close`)."""

    backend = "ray"

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        try:
            import ray
        except ImportError as exc:
            raise RuntimeError(
                "MPCConfig.parallel.backend='ray' needs the 'ray' extra: pip install 'semnav[ray]'"
            ) from exc
        self._ray = ray
        self._started_ray = False
        if not ray.is_initialized():
            ray.init(num_cpus=config.parallel.workers, include_dashboard=False, log_to_driver=False)
            self._started_ray = True
        self._actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_RaySolver)
        self._actors: list[Any] = [None] * config.parallel.workers
        self._refs: list[deque[Any]] = [deque() for _ in range(config.parallel.workers)]
        super().__init__(config, robot)
        try:  # actors that cannot be placed (no free CPU) would wait forever: fail instead
            ray.get([a.pid.remote() for a in self._actors], timeout=config.parallel.timeout_s)
        except Exception as exc:
            self.close()
            raise RuntimeError(
                f"RayPool: {config.parallel.workers} solver actors (1 CPU each) did not start "
                f"within {config.parallel.timeout_s} s; cluster resources: "
                f"{ray.available_resources()}"
            ) from exc

    def _start(self, w: int) -> None:
        self._actors[w] = self._actor_cls.remote(self.config, self.robot)
        self._refs[w] = deque()

    def _send(self, w: int, msg: Message) -> None:
        self._refs[w].append(self._actors[w].handle.remote(msg))

    def _replies(self, timeout: float) -> list[tuple[int, Message | None]]:
        ray = self._ray
        heads = {self._refs[w][0]: w for w in range(self.n_workers) if self._refs[w]}
        if not heads:
            return []
        done, _ = ray.wait(list(heads), num_returns=1, timeout=timeout)
        if done:  # whatever else is finished too
            done, _ = ray.wait(list(heads), num_returns=len(heads), timeout=0)
        out: list[tuple[int, Message | None]] = []
        for ref in done:
            w = heads[ref]
            self._refs[w].popleft()
            try:
                out.append((w, ray.get(ref)))
            except (ray.exceptions.RayActorError, ray.exceptions.WorkerCrashedError):
                out.append((w, None))
        return out

    def _kill(self, w: int) -> None:
        actor = self._actors[w]
        if actor is not None:
            with contextlib.suppress(Exception):
                self._ray.kill(actor, no_restart=True)
        self._actors[w] = None
        self._refs[w] = deque()

    def _shutdown(self) -> None:
        if self._started_ray and self._ray.is_initialized():
            self._ray.shutdown()
