"""Issue 20: the coordinating sets of a step solved on worker processes or Ray actors.

The actions must be the serial solve's (action hashes over a closed loop), compiled problems
stay on the workers that hold them, and a dead worker is a recorded solver failure with the
fallback applied, never a hang or an orphan process.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import signal
import threading
import time

import numpy as np
import pytest

import semnav_env
from controllers import MPCConfig, SemanticMPC
from controllers.mpc.formulations import ProblemCache, ProblemShape
from controllers.mpc.parallel import ProcessPool, SolveRequest, WorkerCrashed, solve_here
from controllers.mpc.params import Parallel, Shapes
from controllers.mpc.sandbox import intersection_case
from semnav_env.api import SolveStatus
from semnav_env.robot import RobotParams


def _closed_loop(config: MPCConfig, steps: int, scenario: str = "scenario3"):
    """Action hash of ``steps`` control steps of ``dynamic`` on ``scenario`` (seed 0)."""
    env = semnav_env.parallel_env(scenario)
    obs, _ = env.reset(seed=0)
    policy = SemanticMPC("dynamic", config=config)
    h, tels = hashlib.sha256(), []
    try:
        policy.reset(env.world_view)
        for _ in range(steps):
            if not env.agents:
                break
            actions, tel = policy.predict({a: obs[a] for a in env.agents}, env.world_view)
            tels.append(tel)
            for a in sorted(actions):
                h.update(a.encode())
                h.update(np.asarray(actions[a], dtype=np.float32).tobytes())
            obs, *_ = env.step(actions)
        pool = policy._pool
    finally:
        policy.close()
        env.close()
    return h.hexdigest(), tels, pool


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_default_is_serial_and_config_checked():
    assert MPCConfig().parallel.workers == 0
    policy = SemanticMPC("dynamic")
    policy.reset(intersection_case())
    assert policy._pool is None
    with pytest.raises(ValueError, match=r"MPCConfig\.parallel: violated backend"):
        MPCConfig(parallel=Parallel(backend="threads"))
    with pytest.raises(ValueError, match=r"MPCConfig\.parallel: violated workers >= 0"):
        MPCConfig(parallel=Parallel(workers=-1))


@pytest.mark.slow
def test_process_workers_give_the_serial_actions_and_leave_no_process():
    serial, _, _ = _closed_loop(MPCConfig(), 24)
    two, tels, pool = _closed_loop(MPCConfig(parallel=Parallel(workers=2)), 24)
    assert two == serial
    assert all(t["solve_workers"] == 2 and t["solve_backend"] == "process" for t in tels)
    assert all(t["ship_time_s"] >= 0.0 and t["solve_wall_s"] > 0.0 for t in tels)
    assert max(len(t["sets"]) for t in tels) >= 2  # there was something to run in parallel
    assert all(set(t["status"]) == {"+".join(sorted(s)) for s in t["sets"]} for t in tels)
    assert pool.closed and pool.pids == []


def test_shapes_stay_on_the_worker_that_compiled_them():
    view = intersection_case()
    policy = SemanticMPC(
        "never", config=MPCConfig(parallel=Parallel(workers=2), shapes=Shapes(precompile=False))
    )
    try:
        policy.reset(view)
        pool = policy._pool
        a, b = ProblemShape("fast", 1, 8, 4), ProblemShape("fast", 2, 8, 4)
        pool.prepare(a)
        pool.prepare(b)
        pool.prepare(a)  # already held: not compiled again
        held = [wk.held for wk in pool._workers]
        assert held == [{a}, {b}]
        # a step of single-robot problems (shape a on worker 0): worker 1 is idle and takes
        # some too (compiling a once), after which both hold it and nothing compiles again
        builds = []
        for _ in range(3):
            _, tel = policy.predict({}, view)
            builds.append(tel["worker_builds"])
            assert tel["worker_crashes"] == 0
        assert all(policy._shape([r]) == a for r in view.agents)
        assert sum(builds) == 3 and builds[-1] == 0  # a, b; a once more on worker 1
    finally:
        policy.close()


def test_solve_here_throws_solver_exceptions_into_the_set():
    cache = ProblemCache(MPCConfig(), RobotParams())

    def gen():
        try:
            yield SolveRequest(ProblemShape("fast", 1, 8, 4), None, None, None)
        except Exception as exc:
            return type(exc).__name__
        return "no error"

    assert solve_here(gen(), cache) == "AttributeError"


def test_a_killed_worker_is_a_recorded_failure_with_fallback_then_restarted():
    view = intersection_case()
    policy = SemanticMPC("never", config=MPCConfig(parallel=Parallel(workers=1, timeout_s=60.0)))
    try:
        policy.reset(view)
        first, _ = policy.predict({}, view)
        pool = policy._pool
        (pid,) = pool.pids
        os.kill(pid, signal.SIGKILL)
        t0 = time.perf_counter()
        actions, tel = policy.predict({}, view)
        assert time.perf_counter() - t0 < 30.0  # no hang
        assert set(actions) == set(first)
        assert tel["worker_crashes"] == 1
        failed = [k for k, s in tel["status"].items() if s is SolveStatus.SOLVER_FAILED]
        assert failed and all("WorkerCrashed" in tel["errors"][k] for k in failed)
        assert all(tel["fallback"][a] for k in failed for a in k.split("+"))
        (new_pid,) = pool.pids
        assert new_pid != pid and not _alive(pid)
        _, tel = policy.predict({}, view)  # the restarted worker solves again
        assert tel["worker_crashes"] == 0
        assert all(not SolveStatus.parse(s).failed for s in tel["status"].values())
    finally:
        policy.close()
    assert not _alive(new_pid)


def test_a_worker_killed_mid_solve_fails_that_problem_only():
    robot, config = RobotParams(), MPCConfig(parallel=Parallel(workers=1))
    pool = ProcessPool(config, robot)
    try:
        pid = pool.pids[0]

        def gen():  # a 9-robot shape: compiling it takes long enough to be killed in it
            try:
                yield SolveRequest(ProblemShape("fast", 9, 16, 4), None, None, None)
            except WorkerCrashed as exc:
                return (str(exc),)
            return ("solved",)

        threading.Timer(1.0, os.kill, (pid, signal.SIGKILL)).start()
        tel: dict = {}
        (out,) = pool.run([gen()], tel)
        assert "died" in out[0] and tel["worker_crashes"] == 1
        assert pool.pids and pool.pids[0] != pid
    finally:
        pool.close()
    assert pool.pids == [] and not _alive(pid)


def test_an_interrupt_mid_step_stops_the_workers():
    pool = ProcessPool(MPCConfig(parallel=Parallel(workers=2)), RobotParams())
    pids = pool.pids

    def busy():  # keeps one worker compiling a 9-robot shape
        yield SolveRequest(ProblemShape("fast", 9, 16, 4), None, None, None)

    def interrupted():
        with contextlib.suppress(AttributeError):  # no inputs given
            yield SolveRequest(ProblemShape("fast", 1, 8, 4), None, None, None)
        raise KeyboardInterrupt  # as Ctrl-C inside the step

    with pytest.raises(KeyboardInterrupt):
        pool.run([busy(), interrupted()])
    assert pool.closed and not any(_alive(p) for p in pids)


@pytest.mark.slow
def test_ray_actors_give_the_serial_actions():
    ray = pytest.importorskip("ray")
    serial, _, _ = _closed_loop(MPCConfig(), 8)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        on_ray, tels, pool = _closed_loop(MPCConfig(parallel=Parallel(workers=2, backend="ray")), 8)
        assert on_ray == serial
        assert all(t["solve_backend"] == "ray" for t in tels)
        assert pool.closed and ray.is_initialized()  # a cluster it joined is left running
    finally:
        ray.shutdown()


def test_bench_scale_lockstep_makespan_and_merge(tmp_path):
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_scale

    assert bench_scale.makespan([3.0, 2.0, 2.0, 1.0], 2) == 4.0
    assert bench_scale.makespan([3.0, 2.0], 8) == 3.0
    assert bench_scale.parse_lane("ray:2") == ("ray", 2)
    with pytest.raises(Exception, match="lane 'threads:2'"):
        bench_scale.parse_lane("threads:2")

    class Const:  # a lane whose actions are fixed
        def __init__(self, value):
            self.value = value

        def predict(self, observations, view):
            return {"a": np.full(2, self.value, np.float32)}, {"solve_time_s": {"a": 0.01}}

    lock = bench_scale.Lockstep([Const(0.1), Const(0.1), Const(0.2)], ["serial", "x", "y"])
    for _ in range(3):
        actions, _ = lock.predict({}, None)
        assert float(actions["a"][0]) == pytest.approx(0.1)  # the first lane's
    assert lock.mismatch_steps == 3 and len(lock.timing["y"]["wall"]) == 3

    lanes = {"process:1": {"wall_median_s": 2.0}, "process:2": {"wall_median_s": 1.0}}
    row = {"agents": 8, "strategy": "dynamic", "seed": 0, "steps": 10, "solver_failure_steps": 1}
    row |= {"max_cycles": 10, "completed": False, "collision_contacts": 0, "solver_failures": 1}
    row |= {"aborted_step_too_slow": False, "action_mismatch_steps": 0, "lanes": lanes}
    (tmp_path / "a.json").write_text(json.dumps({"runs": [row]}))
    out = bench_scale.merge([tmp_path / "a.json"], tmp_path / "m")
    two = next(s for s in out["fleet"] if s["lane"] == "process:2")
    assert two["speedup_vs_process1"] == 2.0 and two["solver_failure_step_share"] == 0.1
    assert (tmp_path / "m" / "scale.png").exists()
    (tmp_path / "bad.json").write_text("[]")
    with pytest.raises(SystemExit, match="not a bench_scale output"):
        bench_scale.merge([tmp_path / "bad.json"], tmp_path / "m2")


def test_bench_scale_checks_its_config_changes_before_any_run(tmp_path, capsys):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import bench_scale

    for bad, named in (('{"sets": {"nope": 1}}', "sets.nope"), ("[1]", "JSON object")):
        with pytest.raises(SystemExit):
            bench_scale.main(["--quick", "--config", bad, "--out", str(tmp_path)])
        assert named in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing ran, nothing written
