"""The robustness suite over layout families: deadlock detection, percentiles, the table, the
suite end to end (on a stand-in layouts module, and on the real one where it is installed)."""

from __future__ import annotations

import json
import shlex
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from semnav_bench import cli, layouts
from semnav_bench.layouts import LayoutEntry, Manifest
from semnav_bench.metrics import (
    Percentiles,
    deadlocked,
    deadlocked_agents,
    robustness_cell,
    stall_onset,
)
from semnav_bench.report import coordination_table, layouts_table, write_report
from semnav_bench.rollout import EpisodeRecord
from semnav_bench.sweep import RECORDS_FILE, load_records

# -- deadlock detector on synthetic progress ---------------------------------------------------


def _moving(steps: int, start: float = 0.0, speed: float = 0.1) -> list[float]:
    return [start + speed * (k + 1) for k in range(steps)]


def _series(*pieces: list[float]) -> list[float]:
    out = [0.0]
    for piece in pieces:
        out += piece
    return out


def _waiting(steps: int, at: float) -> list[float]:
    return [at] * steps


def test_a_robot_stuck_40_steps_stalls_and_39_does_not():
    # 10 steps at 0.1 m/step reach 1.0 m; then it stays there.
    stuck_40 = _series(_moving(10), _waiting(40, 1.0))
    stuck_39 = _series(_moving(10), _waiting(39, 1.0))
    assert stall_onset(stuck_40) == 10  # the window (10, 50] gains nothing
    assert stall_onset(stuck_39) is None
    # The same when it moves on afterwards: the stall is the 40 steps, not the episode's end.
    assert stall_onset(stuck_40 + _moving(5, 1.0)) == 10
    assert stall_onset(stuck_39 + _moving(5, 1.0)) is None


def test_progress_counts_against_the_windows_start_not_step_to_step():
    # 2 cm per step: every step is below the 5 cm epsilon, but 40 steps gain 0.8 m.
    assert stall_onset(_series(_moving(100, speed=0.02))) is None
    # Waits 30 steps, gains 3 cm, waits 30 more: 4 cm over 61 steps is a stall.
    creep = _series(_moving(5), _waiting(30, 0.5), [0.53], _waiting(30, 0.53))
    assert stall_onset(creep) == 5
    # Backing off 1 m and coming back is no progress either.
    back = _series(
        _moving(5), [0.5 - 0.05 * k for k in range(1, 21)], [-0.5 + 0.05 * k for k in range(1, 21)]
    )
    assert stall_onset(back) == 5


def _record(progress: dict[str, list[float]], completion: dict[str, int], **kw) -> EpisodeRecord:
    agents = sorted(progress)
    return EpisodeRecord(
        scenario=kw.pop("scenario", "maps/tiny_s0.toml"),
        configuration=kw.pop("configuration", "dynamic"),
        seed=kw.pop("seed", 0),
        agents=agents,
        steps=max(len(p) - 1 for p in progress.values()),
        completion_step=completion,
        route_progress_m=progress,
        **kw,
    )


def test_deadlock_is_an_unfinished_robot_that_stalled():
    stuck = _series(_moving(10), _waiting(60, 1.0))  # 60 steps stuck to the end
    waited = _series(_moving(10), _waiting(60, 1.0), _moving(20, 1.0))  # then moves on, arrives
    short = _series(_moving(10), _waiting(39, 1.0), _moving(21, 1.0))  # 70 steps, no goal
    record = _record({"robot_0": stuck, "robot_1": waited}, completion={"robot_1": 90})
    assert deadlocked_agents(record) == {"robot_0": 10}
    assert deadlocked(record)
    # The robot that waited 60 steps and then reached its goal alone: no deadlock.
    assert not deadlocked(_record({"robot_1": waited}, completion={"robot_1": 90}))
    # Unfinished, but never 40 steps without progress: no deadlock.
    assert not deadlocked(_record({"robot_0": short}, completion={}))
    with pytest.raises(ValueError, match="no route progress"):
        deadlocked(EpisodeRecord(scenario="s", configuration="c", seed=0, agents=["robot_0"]))


# -- percentiles ---------------------------------------------------------------------------------


def test_percentiles_interpolate_between_order_statistics():
    # 1..100, shuffled: p50 halfway between the 50th and 51st values, p99 at 98.01 of 99 steps.
    values = list(np.random.default_rng(0).permutation(np.arange(1, 101)))
    p = Percentiles.of(values)
    assert (p.p50, p.p99, p.max, p.n) == (pytest.approx(50.5), pytest.approx(99.01), 100.0, 100)
    assert Percentiles.of([0.004]).fmt(1e3) == "4.0/4.0/4.0"
    assert Percentiles.of([]).fmt() == "–"


# -- the table -----------------------------------------------------------------------------------


def _manifest() -> Manifest:
    entries = (
        LayoutEntry(family="tiny", seed=0, scenario_file="tiny_s0.toml", robots=2, sha256="a"),
        LayoutEntry(family="tiny", seed=1, scenario_file="tiny_s1.toml", robots=2, sha256="b"),
        LayoutEntry(family="tiny", seed=2, scenario_file="tiny_s2.toml", robots=2, sha256="c"),
        LayoutEntry(family="big", seed=0, scenario_file="big_s0.toml", robots=7, sha256="d"),
    )
    return Manifest(
        families=("tiny", "big"),
        seeds=3,
        configurations=("dynamic", "always", "orca"),
        robots=None,
        layouts=entries,
    )


def test_table_counts_runs_and_pools_solve_steps():
    done = _series(_moving(50))
    stuck = _series(_moving(10), _waiting(40, 1.0))
    failure = {"set": "robot_0", "status": "infeasible"}
    records = [
        # Completed, 50 steps at 10 ms.
        _record(
            {"robot_0": done, "robot_1": done},
            {"robot_0": 50, "robot_1": 50},
            scenario="out/x/maps/tiny_s0.toml",
            seed=0,
            solve_time_max_s=[0.010] * 50,
        ),
        # robot_1 deadlocked, 49 steps at 20 ms.
        _record(
            {"robot_0": done, "robot_1": stuck},
            {"robot_0": 50},
            scenario="elsewhere/maps/tiny_s1.toml",
            seed=1,
            solve_time_max_s=[0.020] * 49,
        ),
        # Completed with a contact and two failed set-solves at step 5, one at step 7; 100 ms.
        _record(
            {"robot_0": done, "robot_1": done},
            {"robot_0": 50, "robot_1": 50},
            scenario="maps/tiny_s2.toml",
            seed=2,
            solve_time_max_s=[0.100],
            collisions=[
                {"step": 3, "agent": "robot_0", "with": "wall", "kind": "boundary", "depth_m": 0.01}
            ],
            solver_failures=[
                {"step": 5, **failure},
                {"step": 5, **failure},
                {"step": 7, **failure},
            ],
            restored_solves=[{"step": 8, "set": "robot_0"}, {"step": 8, "set": "robot_1"}],
            started_inside=[
                {"step": 0, "set": "robot_0", "depth_m": 0.02},
                {"step": 0, "set": "robot_1", "depth_m": 0.01},
                {"step": 4, "set": "robot_0", "depth_m": 0.01},
            ],
        ),
        # orca on tiny seed 0: planner times but no set-solve statuses; a collision, completed.
        _record(
            {"robot_0": done, "robot_1": done},
            {"robot_0": 50, "robot_1": 50},
            scenario="maps/tiny_s0.toml",
            seed=0,
            configuration="orca",
            solve_time_max_s=[0.001, 0.002, 0.003],
            collisions=[
                {"step": 9, "agent": "robot_1", "with": "robot_0", "kind": "agent", "depth_m": 0.02}
            ],
        ),
        # A record of a layout not in the manifest is left out of the table.
        _record({"robot_0": done}, {"robot_0": 50}, scenario="maps/other.toml", seed=0),
    ]
    cell = robustness_cell(records[:3])
    assert (cell.failed_solve_runs, cell.failed_solve_steps, cell.solve_steps) == (1, 2, 100)
    assert cell.restored_steps == 1  # two sets restored at one step
    assert cell.inside_steps == 2  # three sets started inside r_v, at two steps
    lines = layouts_table(records, _manifest()).splitlines()
    assert lines[0] == (
        "| family | dynamic: runs | dynamic: solve [ms] | always: runs | "
        "always: solve [ms] | orca: runs | orca: solve [ms] |"
    )
    # Pooled 50 x 10 ms, 49 x 20 ms, 1 x 100 ms: p50 = (10 + 20) / 2, p99 = 20 + 0.01 x 80.
    assert lines[2] == (
        "| tiny | 2/1/1/1 of 3 | 15.0/20.8/100; 2/100; 1 restored; 2 started inside | – | – | "
        "1/0/1/– of 1 | "
        "2.0/3.0/3.0 |"
    )
    assert lines[3] == "| big | – | – | – | – | – | – |"


def test_coordination_table_gives_the_mean_costs_per_family_and_mpc_configuration():
    done = _series(_moving(50))
    cost = {"solve_time_max_s": [0.010] * 30 + [0.040] * 20, "solve_time_sum_s": [0.030] * 50}
    records = [
        _record(
            {"robot_0": done, "robot_1": done},
            {"robot_0": 50, "robot_1": 40},
            coordinated_pairs=[1] * 10 + [0] * 40,
            **cost,
        ),
        _record(  # an unfinished run: its costs count, its task time does not
            {"robot_0": done, "robot_1": done},
            {"robot_0": 50},
            scenario="maps/tiny_s1.toml",
            seed=1,
            coordinated_pairs=[0] * 50,
            **cost,
        ),
        _record(
            {"robot_0": done},
            {"robot_0": 70},
            configuration="orca",
            solve_time_max_s=[0.001] * 50,
        ),
    ]
    lines = coordination_table(records, _manifest()).splitlines()
    assert len(lines) == 3  # head, rule, one row: orca reports no sets and is left out
    # Mean of 30 x 10 ms and 20 x 40 ms over both runs = 22 ms; pairs 10 of 100 steps.
    assert lines[2] == "| tiny | dynamic | 22.0 | 30.0 | 0.10 | 50.0 (1 of 2) |"


def test_always_is_skipped_beyond_six_robots():
    manifest = _manifest()
    skipped = manifest.skipped()
    assert [(s.family, s.seed, s.configuration) for s in skipped] == [("big", 0, "always")]
    jobs = manifest.jobs(Path("res"))
    assert len(jobs) == 4 * 3 - 1
    assert all(j.seed == int(Path(j.scenario).stem[-1]) for j in jobs)  # episode seed = layout's
    assert ("res/maps/big_s0.toml", "always", 0) not in {j.key for j in jobs}


# -- the suite end to end ------------------------------------------------------------------------


def _stand_in_layouts(tag: str = "") -> types.ModuleType:
    """A layouts module with one small family: the 2 x 2 grid warehouse with 2 random routes
    (so these tests do not depend on the real generator's sizes or its changes)."""
    from semnav_env.semantics import load_map
    from semnav_env.semantics.generate import GridWarehouse, random_scenario, scenario_toml

    module = types.ModuleType("semnav_env.semantics.layouts")
    module.FAMILIES = ("tiny",)

    def generate_layout(family: str, seed: int, robots: int | None = None):
        if family not in module.FAMILIES:
            raise ValueError(family)
        return types.SimpleNamespace(
            name=f"{family}_s{seed}",
            seed=seed,
            robots=robots or 2,
            grid=GridWarehouse(columns_x_m=(1.0, 9.0), rows_y_m=(1.0, 7.0), name=family),
        )

    def write_layout(layout, folder: Path) -> Path:
        folder = Path(folder)
        ttl = folder / f"{layout.name}.ttl"
        ttl.write_text(layout.grid.to_turtle() + tag, encoding="utf-8")
        routes = random_scenario(
            load_map(ttl).world, agents=layout.robots, seed=layout.seed, min_length_m=5.0
        )
        toml = folder / f"{layout.name}.toml"
        toml.write_text(
            scenario_toml(layout.name, "stand-in", ttl.name, routes, 150), encoding="utf-8"
        )
        return toml

    module.generate_layout, module.write_layout = generate_layout, write_layout
    return module


def _use(patch: pytest.MonkeyPatch, module: types.ModuleType) -> None:
    """Make ``module`` the layouts module for ``from semnav_env.semantics import layouts``:
    once the real one has been imported (by another test in this process), that import reads
    the package's attribute, not ``sys.modules``."""
    import semnav_env.semantics

    patch.setitem(sys.modules, "semnav_env.semantics.layouts", module)
    patch.setattr(semnav_env.semantics, "layouts", module, raising=False)


@pytest.fixture(scope="module")
def suite_run(tmp_path_factory):
    """``semnav bench --suite layouts`` on the stand-in's one layout x dynamic x 1 seed."""
    results = tmp_path_factory.mktemp("layouts")
    patch = pytest.MonkeyPatch()
    _use(patch, _stand_in_layouts())
    argv = [
        "bench",
        "--suite",
        "layouts",
        "--families",
        "tiny",
        "--seeds",
        "1",
        "--configurations",
        "dynamic",
        "--workers",
        "1",
        "--results",
        str(results),
    ]
    try:
        assert cli.main(argv) == 0
    finally:
        patch.undo()
    return results, argv


def test_suite_writes_maps_records_report_and_plot(suite_run):
    results, argv = suite_run
    manifest = json.loads((results / "maps" / "layouts.json").read_text())
    assert [(e["family"], e["seed"], e["robots"]) for e in manifest["layouts"]] == [("tiny", 0, 2)]
    assert (results / "maps" / "tiny_s0.ttl").is_file()
    (record,) = load_records(results)
    assert (Path(record.scenario), record.configuration, record.seed) == (
        results / "maps" / "tiny_s0.toml",
        "dynamic",
        0,
    )
    assert record.provenance["command"] == "semnav " + shlex.join(argv)
    assert record.provenance["commit"] and "casadi" in record.provenance["packages"]
    report = (results / "report_layouts.md").read_text()
    # The row from the record, counted here by hand.
    completed = int(set(record.completion_step) == set(record.agents))
    failed = int(bool(record.solver_failures))
    assert f"| tiny | {completed}/0/{int(bool(record.collisions))}/{failed} of 1 |" in report
    assert (results / "plots" / "trajectories_tiny.png").stat().st_size > 1000


def test_route_progress_ends_at_the_distance_to_go_the_env_observed_at_reset(suite_run):
    import semnav_env

    results, _ = suite_run
    (record,) = load_records(results)
    env = semnav_env.parallel_env(record.scenario)
    obs, _ = env.reset(seed=record.seed)
    togo = env.observation_layout.slices["route_progress"].start + 2
    for agent, step in record.completion_step.items():
        progress = record.route_progress_m[agent]
        assert len(progress) == step + 1  # reset, then one per step up to its goal
        # At its goal the distance to go is 0: all of the reset's distance was gained.
        assert progress[-1] == pytest.approx(float(obs[agent][togo]), abs=1e-3)
    assert record.completed, "the stand-in's two robots should reach their goals"


def test_rerunning_the_suite_runs_nothing_and_report_regenerates(suite_run, monkeypatch):
    from semnav_bench import sweep

    results, argv = suite_run
    before = (results / RECORDS_FILE).read_text()
    _use(monkeypatch, _stand_in_layouts())
    monkeypatch.setattr(sweep, "run_job", lambda job: pytest.fail(f"{job} ran again"))
    assert cli.main(argv) == 0
    assert (results / RECORDS_FILE).read_text() == before
    (results / "report_layouts.md").unlink()
    assert cli.main(["report", str(results)]) == 0
    assert "| tiny |" in (results / "report_layouts.md").read_text()
    assert not (results / "report.md").exists()  # not the paper's report


def test_a_changed_generator_does_not_overwrite_recorded_layouts(suite_run, monkeypatch):
    results, _ = suite_run
    before = (results / "maps" / "tiny_s0.ttl").read_text()
    _use(monkeypatch, _stand_in_layouts(tag="\n# changed\n"))
    with pytest.raises(ValueError, match="differ from the ones their recorded runs used"):
        layouts.prepare(results, family_names=["tiny"], seeds=1, configurations=["dynamic"])
    assert (results / "maps" / "tiny_s0.ttl").read_text() == before


def test_unknown_family_and_configuration_fail_before_any_run(tmp_path, monkeypatch):
    _use(monkeypatch, _stand_in_layouts())
    with pytest.raises(ValueError, match="unknown layout families"):
        layouts.prepare(tmp_path, family_names=["nope"], seeds=1)
    with pytest.raises(ValueError, match="unknown coordination"):
        layouts.prepare(tmp_path, family_names=["tiny"], seeds=1, configurations=["alwayz"])
    assert not (tmp_path / RECORDS_FILE).exists()


def test_the_real_layouts_module_runs_through_the_suite(tmp_path):
    # About 10 s: office seed 0 with 2 robots, dynamic.
    real = pytest.importorskip("semnav_env.semantics.layouts")
    family = real.FAMILIES[0]
    argv = [
        "bench",
        "--suite",
        "layouts",
        "--families",
        family,
        "--seeds",
        "1",
        "--robots",
        "2",
        "--configurations",
        "dynamic",
        "--workers",
        "1",
        "--results",
        str(tmp_path),
    ]
    assert cli.main(argv) == 0
    (record,) = load_records(tmp_path)
    assert len(record.agents) == 2 and record.route_progress_m
    assert f"| {family} |" in (tmp_path / "report_layouts.md").read_text()


def test_the_general_report_of_layout_runs_names_each_plot_by_its_scenario_file(
    suite_run, tmp_path
):
    # `semnav report` on a layouts folder: a scenario is a file path, and the path in the
    # plot's name made nested folders under plots/.
    results, _argv = suite_run
    write_report(load_records(results), tmp_path, command="semnav report (test)")
    plots = tmp_path / "plots"
    assert (plots / "trajectories_tiny_s0.png").stat().st_size > 1000
    assert all(p.parent == plots for p in plots.rglob("*"))
