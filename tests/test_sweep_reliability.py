"""Sweeps lose nothing (issue 16): interrupts, killed parents, damaged record files, errors that
cross process boundaries, and bad sweeps refused before the first run."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from semnav_bench import sweep
from semnav_bench.rollout import EpisodeRecord
from semnav_env.semantics import MapError, ScenarioError
from semnav_env.semantics.errors import Problem

ROOT = Path(__file__).resolve().parents[1]


def _record(seed: int) -> dict:
    return EpisodeRecord(
        scenario="scenario1", configuration="never", seed=seed, agents=["robot_0"]
    ).to_dict()


def _children(pid: int) -> list[int]:
    """Live child processes of ``pid`` (from /proc: psutil is not a dependency)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def _wait_gone(pids: list[int], timeout: float) -> list[int]:
    """The ``pids`` still alive after up to ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


# ------------------------------------------------------------------------- errors and plans
def test_map_and_scenario_errors_survive_pickling():
    e = MapError("m.ttl", [Problem("S0", "area has no geometry"), Problem("", "file-wide")])
    back = pickle.loads(pickle.dumps(e))
    assert type(back) is MapError and str(back) == str(e) and back.problems == e.problems
    s = ScenarioError("s.toml", "route is empty", agent="robot_0", field="route")
    back = pickle.loads(pickle.dumps(s))
    assert (str(back), back.source, back.reason, back.agent, back.field) == (
        str(s),
        "s.toml",
        "route is empty",
        "robot_0",
        "route",
    )


@pytest.mark.parametrize("runs", [0, -1, 1.5, True, "3"])
def test_plan_refuses_a_bad_number_of_runs(runs):
    with pytest.raises(ValueError, match="runs must be an integer >= 1"):
        sweep.plan(["scenario1"], ["never"], runs)


def test_plan_checks_every_scenario_before_the_first_run(tmp_path):
    with pytest.raises(ScenarioError, match="no_such_scenario"):
        sweep.plan(["scenario1", "no_such_scenario"], ["never"], 1)
    bad = tmp_path / "bad.toml"
    bad.write_text('map = "missing.ttl"\n[[agents]]\nname = "a"\nroute = ["X", "Y"]\n')
    with pytest.raises(ScenarioError, match=r"bad\.toml.*missing\.ttl"):
        sweep.plan([str(bad)], ["never"], 1)
    with pytest.raises(ValueError, match="unknown coordination"):
        sweep.plan(["scenario1"], ["sometimes"], 1)


def test_semnav_bench_runs_0_is_a_clear_error(capsys):
    from semnav_bench.cli import main

    assert (
        main(
            [
                "bench",
                "--scenarios",
                "scenario1",
                "--runs",
                "0",
                "--results",
                "/nonexistent/never-written",
            ]
        )
        == 2
    )
    assert "runs must be an integer >= 1" in capsys.readouterr().err


# ---------------------------------------------------------------------------- records file
def test_a_half_written_last_line_is_moved_aside_and_the_sweep_goes_on(tmp_path, monkeypatch):
    path = tmp_path / sweep.RECORDS_FILE
    whole = json.dumps(_record(0)) + "\n"
    cut = json.dumps(_record(1))[:57]
    path.write_text(whole + cut)
    with pytest.warns(sweep.RecordsRepaired, match="damaged last line"):
        assert [r.seed for r in sweep.load_records(tmp_path)] == [0]  # reading never changes it
    assert path.read_text() == whole + cut

    ran = []
    monkeypatch.setattr(sweep, "run_job", lambda job: ran.append(job.seed) or _record(job.seed))
    jobs = [sweep.Job(scenario="scenario1", configuration="never", seed=k) for k in range(3)]
    with pytest.warns(
        sweep.RecordsRepaired,
        match=r"records\.jsonl:2: damaged last line.*"
        r"moved to .*records\.jsonl\.partial",
    ):
        records = sweep.run_sweep(jobs, tmp_path, workers=1)
    assert ran == [1, 2] and [r.seed for r in records] == [0, 1, 2]
    assert (tmp_path / "records.jsonl.partial").read_text() == cut + "\n"
    lines = path.read_text().splitlines()
    assert [json.loads(line)["seed"] for line in lines] == [0, 1, 2]
    # Whole now: a second look finds nothing to repair, and a report can read it.
    assert sweep.repair_records(tmp_path) is None
    assert len(sweep.load_records(tmp_path)) == 3


def test_a_whole_last_record_without_its_newline_is_kept(tmp_path):
    path = tmp_path / sweep.RECORDS_FILE
    path.write_text(json.dumps(_record(0)) + "\n" + json.dumps(_record(1)))
    with pytest.warns(sweep.RecordsRepaired, match="had no newline"):
        sweep.repair_records(tmp_path)
    assert [r.seed for r in sweep.load_records(tmp_path)] == [0, 1]
    assert path.read_text().endswith("}\n")


def test_a_damaged_line_before_the_last_is_an_error_naming_it(tmp_path):
    (tmp_path / sweep.RECORDS_FILE).write_text(
        json.dumps(_record(0)) + "\n{garbage\n" + json.dumps(_record(1)) + "\n"
    )
    with pytest.raises(ValueError, match=r"records\.jsonl:2: not a valid episode record"):
        sweep.load_records(tmp_path)


# ----------------------------------------------------------------------- signals and kills
_SWEEP = textwrap.dedent("""
    import signal, sys
    # As from a terminal: a shell starting the tests in the background (CI under `&`) hands its
    # children SIGINT ignored, and Python then installs no KeyboardInterrupt handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path.insert(0, {root!r})
    from semnav_bench import sweep
    jobs = sweep.plan(["scenario1"], ["never"], 12)
    try:
        sweep.run_sweep(jobs, {results!r}, workers=2)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
        sys.exit(130)
""")


def _start_sweep(results: Path) -> subprocess.Popen:
    code = _SWEEP.format(root=str(ROOT), results=str(results))
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for(condition, timeout: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None:
            raise AssertionError(f"the sweep ended early: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"timed out waiting: {proc.communicate()}")
        time.sleep(0.1)


def _lines(results: Path) -> list[str]:
    path = results / sweep.RECORDS_FILE
    return path.read_text().splitlines() if path.exists() else []


def test_sigint_stops_the_sweep_at_once_and_keeps_every_finished_run(tmp_path):
    proc = _start_sweep(tmp_path)
    _wait_for(lambda: len(_lines(tmp_path)) >= 1, 120, proc)
    workers = _children(proc.pid)
    assert workers
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    took = time.monotonic() - t0
    assert proc.returncode == 130 and "interrupted" in out, err
    assert took < 8.0, f"took {took:.1f} s to stop"
    lines = _lines(tmp_path)
    assert 1 <= len(lines) < 12  # it did not drain the queue
    assert all(json.loads(line)["seed"] >= 0 for line in lines)  # every line whole
    assert not _wait_gone(workers, 5.0)
    # Resume runs exactly the missing ones (checked without running them).
    done = {r.seed for r in sweep.load_records(tmp_path)}
    assert len(done) == len(lines)


def test_workers_exit_when_the_sweep_process_is_killed(tmp_path):
    proc = _start_sweep(tmp_path)
    # Wait for the spawned workers themselves (the pool's resource tracker is a child too).
    _wait_for(lambda: len(_children(proc.pid)) >= 3, 60, proc)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=10)
    left = _wait_gone(workers, 10.0)
    for w in left:  # do not leave them behind if the test fails
        os.kill(w, signal.SIGKILL)
    assert not left, f"orphaned workers {left}"
