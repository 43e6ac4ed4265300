"""The Rerun replay recorder (issue 17, item 8), read back with rerun's own reader.

A scripted policy gives known telemetry (predicted paths, sets, a yielding robot, solve times),
so the logged values can be checked exactly; ``semnav run scenario3 --record`` runs the real
MPC end to end. Both skip without rerun-sdk (the replay extra: CI's base-dependency leg).
"""

from __future__ import annotations

import shutil
import subprocess
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun", reason="needs rerun-sdk (the replay extra)")
RrdReader = pytest.importorskip("rerun.chunk", reason="rerun-sdk without rerun.chunk").RrdReader

import semnav_env  # noqa: E402
from semnav_bench.replay import EpisodeRecorder  # noqa: E402
from semnav_bench.rollout import run_episode  # noqa: E402


def _rows(path: Path) -> dict[str, list[dict]]:
    """Entity path -> its rows (step and components), in step order, from the recording."""
    readers = RrdReader(path)
    assert len(readers.recordings()) == 1
    rows: dict[str, list[dict]] = defaultdict(list)
    for chunk in readers.stream():
        rows[chunk.entity_path].extend(chunk.to_record_batch().to_pylist())
    for entity in rows:
        rows[entity].sort(key=lambda r: r.get("step", -1))
    return rows


class _Scripted:
    """Keeps every robot where it starts (none finishes); telemetry the test checks."""

    def reset(self, view):
        self.k = 0

    def predict(self, observations, view):
        self.k += 1
        states = view.states()
        agents = sorted(observations)
        ahead = np.array([[0.1 * j, 0.0] for j in range(4)])
        predicted = {a: states[a][:2] + ahead for a in agents}
        sets = [agents[:2], *[[a] for a in agents[2:]]]
        route = view.route("robot_1")
        entry = np.asarray(view.world.interface_between(route[0], route[1]).line, dtype=float)
        behind = entry + np.array([0.0, 0.5])
        telemetry = {
            "predicted": predicted,
            "sets": sets,
            # a stop line half a metre behind the entry, as the arbiter sets a queue's back
            "stop_lines": {"robot_1": behind} if self.k == 2 else {},
            "solve_time_s": {"+".join(s): 0.001 * self.k * len(s) for s in sets},
            "config_time_s": 0.005 if self.k == 1 else None,
            "status": {"+".join(sets[0]): "infeasible" if self.k == 3 else "ok"},
        }
        return {a: np.zeros(2, dtype=np.float32) for a in agents}, telemetry


def test_recording_reads_back_with_the_logged_entities(tmp_path):
    steps = 5
    env = semnav_env.parallel_env("scenario3", max_cycles=steps)
    path = tmp_path / "episode.rrd"
    with EpisodeRecorder(path) as recorder:
        record = run_episode(
            env,
            _Scripted(),
            seed=0,
            scenario="scenario3",
            configuration="scripted",
            on_reset=recorder.start,
            on_step=recorder.step,
        )
    assert record.steps == steps
    rows = _rows(path)
    world = env.world_view.world
    agents = list(env.possible_agents)

    # The map: one strip per area, interface and wall, labelled by name.
    (areas,) = rows["/map/areas"]
    assert sorted(areas["LineStrips3D:labels"]) == sorted(world.areas)
    (interfaces,) = rows["/map/interfaces"]
    assert len(interfaces["LineStrips3D:strips"]) == len(world.interfaces)
    assert "/map/walls" in rows

    # Robots: one entity each, where the rollout had them at each step (the env drops all at
    # the truncating step: the last frame is step - 1's).
    robots = sorted(e.split("/")[2] for e in rows if e.count("/") == 2 and "/robots/" in e)
    assert robots == sorted(agents) and len(robots) == 4
    for agent in agents:
        got = [r["step"] for r in rows[f"/robots/{agent}"]]
        assert got == list(range(steps)) == list(range(len(record.trajectories[agent])))
        xy = [r["Points3D:positions"][0][:2] for r in rows[f"/robots/{agent}"]]
        np.testing.assert_allclose(xy, record.trajectories[agent], atol=1e-5)

    # The decision from state k is logged at step k: predicted paths start at the robot.
    first = rows["/mpc/predicted/robot_0"][0]
    assert first["step"] == 0
    np.testing.assert_allclose(
        np.array(first["LineStrips3D:strips"][0])[0, :2], record.trajectories["robot_0"][0], 1e-5
    )
    assert [r["step"] for r in rows["/mpc/predicted/robot_0"]] == list(range(steps))

    # Sets: the pair is drawn and labelled; the count is a scalar per step.
    assert rows["/mpc/sets"][0]["LineStrips3D:labels"] == ["robot_0+robot_1"]
    assert [r["Scalars:scalars"] for r in rows["/sets/count"]] == [[3.0]] * steps

    # robot_1 yields at the second decision only: the line it was given, then cleared.
    stop = rows["/mpc/stop_lines/robot_1"]
    assert [r["step"] for r in stop] == [1, 2]
    view = env.world_view
    route = view.route("robot_1")
    line = np.asarray(world.interface_between(route[0], route[1]).line) + np.array([0.0, 0.5])
    np.testing.assert_allclose(np.array(stop[0]["LineStrips3D:strips"][0])[:, :2], line)
    assert "Clear:is_recursive" in stop[1]

    # Solve times in ms per step, max and sum over sets; config time where it reconfigured.
    max_ms = [r["Scalars:scalars"][0] for r in rows["/solve_time/max_ms"]]
    np.testing.assert_allclose(max_ms, [2.0 * k for k in range(1, steps + 1)])
    sum_ms = [r["Scalars:scalars"][0] for r in rows["/solve_time/sum_ms"]]
    np.testing.assert_allclose(sum_ms, [4.0 * k for k in range(1, steps + 1)])
    assert [r["step"] for r in rows["/solve_time/config_ms"]] == [0]

    # The step log names the failed solve.
    log = rows["/mpc/log"]
    assert len(log) == steps
    assert "failed: robot_0+robot_1 (infeasible)" in log[2]["TextLog:text"][0]
    assert log[2]["TextLog:level"] == ["WARN"]
    assert "yielding: robot_1" in log[1]["TextLog:text"][0]


def test_recorder_needs_start_first(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "x.rrd")
    with pytest.raises(RuntimeError, match="start"):
        recorder.step(1, {})
    recorder.close()


def test_record_flag_rejects_a_bad_path(tmp_path, capsys):
    from semnav_bench.cli import main

    assert main(["run", "scenario1", "--record", str(tmp_path / "no" / "e.rrd")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["run", "scenario1", "--record", str(tmp_path / "e.mp4")]) == 2
    assert ".rrd" in capsys.readouterr().err


@pytest.mark.slow
def test_semnav_run_record_scenario3(tmp_path):
    """The issue's command, with the semantic MPC: every entity kind is in the file."""
    from semnav_bench.cli import main

    path = tmp_path / "episode.rrd"
    assert main(["run", "scenario3", "--record", str(path), "--out", str(tmp_path)]) == 0
    rows = _rows(path)
    steps = len(rows["/solve_time/max_ms"])
    assert steps > 20
    for entity in ("/map/areas", "/map/interfaces", "/map/walls", "/mpc/sets", "/sets/count"):
        assert entity in rows, entity
    for agent in ("robot_0", "robot_1", "robot_2", "robot_3"):
        assert rows[f"/robots/{agent}"][0]["step"] == 0
        assert f"/mpc/predicted/{agent}" in rows
    # Scenario 3's junction: somebody yields on the way (the arbiter's stop lines).
    assert any(e.startswith("/mpc/stop_lines/") for e in rows)
    assert all(r["Scalars:scalars"][0] > 0.0 for r in rows["/solve_time/max_ms"])
    # The viewer's own loader accepts the file (the `rerun` command of rerun-sdk).
    viewer = shutil.which("rerun")
    if viewer is not None:
        done = subprocess.run(
            [viewer, "rrd", "verify", str(path)], capture_output=True, text=True, timeout=300
        )
        assert done.returncode == 0, done.stderr


def test_an_interrupted_run_keeps_what_it_recorded(tmp_path, monkeypatch):
    from semnav_bench import cli

    def interrupted(env, policy, *, on_reset, on_step, **_kw):
        env.reset(seed=0)
        on_reset(env.world_view)
        on_step(1, {"solve_time_s": {"robot_0": 0.01}})
        raise KeyboardInterrupt  # Ctrl-C during step 2

    monkeypatch.setattr("semnav_bench.rollout.run_episode", interrupted)
    path = tmp_path / "cut.rrd"
    assert cli.main(["run", "scenario1", "--record", str(path), "--out", str(tmp_path)]) == 130
    rows = _rows(path)
    assert [r["step"] for r in rows["/robots/robot_0"]] == [0, 1]
    assert [r["Scalars:scalars"] for r in rows["/solve_time/max_ms"]] == [[10.0]]
