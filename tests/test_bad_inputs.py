"""Bad inputs end as the project's own clear errors, naming what and where (issue 16)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

import semnav_env
from semnav_bench.cli import main
from semnav_env.semantics import MapError, ScenarioError, load_map, load_map_from_string
from semnav_env.semantics.errors import StartPlacementError
from semnav_env.semantics.scenario import load_scenario, maps_dir

MAPS = maps_dir()
BOX = [(-0.2, -0.2), (0.2, -0.2), (0.2, 0.2), (-0.2, 0.2)]


def _example() -> str:
    return (MAPS / "example.ttl").read_text(encoding="utf-8")


def _scenario(tmp_path: Path, agents: list[tuple[str, list[str]]], name: str = "s") -> Path:
    body = [f'map = "{MAPS / "warehouse.ttl"}"', "max_cycles = 3"]
    for agent, route in agents:
        body += [
            "[[agents]]",
            f"name = {agent!r}".replace("'", '"'),
            f"route = {route!r}".replace("'", '"'),
        ]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(body) + "\n", encoding="utf-8")
    return path


# ---------------------------------------------------------------------------------- maps
def test_a_binary_map_file_is_a_map_error_naming_the_file(tmp_path):
    path = tmp_path / "map.ttl"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe" + bytes(range(256)))
    with pytest.raises(MapError, match=r"map\.ttl: not a Turtle text file: byte 0x89 at offset 0"):
        load_map(path)


def test_a_binary_scenario_file_is_a_scenario_error(tmp_path):
    path = tmp_path / "s.toml"
    path.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ScenarioError, match=r"s\.toml: not a TOML text file"):
        load_scenario(path)


def test_the_same_local_name_in_two_namespaces_is_a_map_error():
    # A second :W0 in another namespace, linked from S0: both share the name "W0".
    text = _example().replace(
        "sn:hasBoundary :W0, :W1 ;",
        "sn:hasBoundary :W0, :W1, <https://other.example/ns#W0> ;",
        1,
    ) + (
        "\n<https://other.example/ns#W0> a sn:Wall ; geo:hasGeometry [ geo:asWKT "
        '"POLYGON ((9 9, 10 9, 10 10, 9 10, 9 9))"^^geo:wktLiteral ] .\n'
    )
    with pytest.raises(MapError, match=r"node 'W0': name is not unique"):
        load_map_from_string(text, "dup.ttl")


@pytest.mark.parametrize(
    ("label", "match"),
    [
        ("sn:clearance 100000.0", r"node 'S0': sn:clearance 100000 m is wider than the area"),
        ("sn:clearance 1.2", r"node 'S0': sn:clearance 1.2 m is wider than the area.*is 1 m"),
        ("sn:speedLimit 100000.0", r"node 'S0': sn:speedLimit must be > 0 and at most 10 m/s"),
    ],
)
def test_labels_no_robot_could_satisfy_are_map_errors_naming_the_area(label, match):
    text = _example().replace("sn:speedLimit 1.0 ; sn:clearance 0.45", label, 1)
    assert label in text
    with pytest.raises(MapError, match=match):
        load_map_from_string(text, "labels.ttl")


def test_run_time_labels_get_the_same_bounds():
    m = load_map("example.ttl")
    with pytest.raises(MapError, match=r"node 'S0': sn:clearance 100000 m is wider"):
        m.set_area_label("S0", clearance_m=100000.0)
    with pytest.raises(MapError, match=r"node 'S1': sn:speedLimit must be > 0 and at most"):
        m.set_area_label("S1", speed_limit_mps=1e5)
    assert m.version == 0
    m.set_area_label("S0", clearance_m=0.5, speed_limit_mps=10.0)  # the bounds themselves


# ----------------------------------------------------------------------------- scenarios
@pytest.mark.parametrize("name", ["", "robot 0", "r/0", "0robot", "x" * 65, "robot\n"])
def test_bad_agent_names_are_scenario_errors(tmp_path, name):
    path = _scenario(tmp_path, [(name, ["H_0_0", "X_1_0"])])
    with pytest.raises(ScenarioError, match=r"agents\[0\].*field 'name'.*agent name must be"):
        load_scenario(path)


def test_too_many_agents_for_a_start_area_say_how_many_fit(tmp_path, capsys):
    path = _scenario(tmp_path, [(f"r{k}", ["H_0_0", "X_1_0"]) for k in range(30)], "crowd")
    env = semnav_env.parallel_env(str(path))
    with pytest.raises(StartPlacementError, match=r"30 agent\(s\) start there and about \d+ fit"):
        env.reset(seed=0)
    # Through `semnav run`: the same message, no traceback, and nothing written.
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "semnav: error:" in err and "crowd.toml" in err and "H_0_0" in err and "fit" in err
    assert "Traceback" not in err
    assert not list(out.glob("*.png"))
    e = pickle.loads(pickle.dumps(StartPlacementError("s.toml", "why", agent="a", field="route")))
    assert isinstance(e, RuntimeError) and e.agent == "a"


def test_semnav_run_checks_out_first_and_names_path_scenarios_by_stem(tmp_path, capsys):
    path = _scenario(tmp_path, [("robot_0", ["H_0_0", "X_1_0", "V_1_0"])], "tiny")
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("")
    assert main(["run", str(path), "--out", str(blocker)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    out = tmp_path / "results"
    assert main(["run", str(path), "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "tiny_dynamic_seed0.json",
        "tiny_dynamic_seed0.png",
    ]
    assert not list(tmp_path.glob("*.png"))  # nothing beside the scenario file


# ----------------------------------------------------------------------------------- env
@pytest.mark.parametrize("seed", [-1, "abc", 1.5, True, [1]])
def test_bad_reset_seeds_are_value_errors(seed):
    env = semnav_env.parallel_env("scenario1")
    with pytest.raises(ValueError, match="reset seed must be None or an integer >= 0"):
        env.reset(seed=seed)
    env.reset(seed=np.int64(3))  # numpy integers are integers


@pytest.mark.parametrize(
    "action",
    [
        "ab",
        ["0.5", 0.0],
        [True, 0.0],
        np.array([True, False]),
        np.array([1 + 2j, 0.0]),
        [0.5, None],
        {"a": 1},
    ],
)
def test_non_numeric_actions_are_refused_naming_the_agent(action):
    env = semnav_env.parallel_env("scenario1")
    env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions["robot_1"] = action
    with pytest.raises(ValueError, match=r"action of agent 'robot_1'"):
        env.step(actions)


def test_remove_boundary_on_a_moving_obstacle_removes_it_for_good():
    env = semnav_env.parallel_env("scenario1")
    env.add_moving_obstacle("cart", BOX, [(4.0, 1.0), (7.0, 1.0)], 0.5, areas=["H_0_0"])
    env.reset(seed=0)
    zero = {a: np.zeros(2, np.float32) for a in env.agents}
    env.step(zero)
    env.remove_boundary("cart")
    assert "cart" not in env.moving_obstacles and "cart" not in env.semantic_map.world.boundaries
    assert env.physics.kinematic_segments().shape == (0, 4)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})
    env.reset(seed=1)
    env.step({a: np.zeros(2, np.float32) for a in env.agents})


@pytest.mark.parametrize(
    "text, names",
    [
        ("{solver", "not JSON"),
        ("[1, 2]", "JSON object"),
        ('{"solver": {"qp_budgett": 6}}', "qp_budgett"),
        ('{"solver": {"qp_budget": "six"}}', "MPCConfig.solver.qp_budget"),
    ],
)
def test_semnav_run_names_what_is_wrong_with_its_config(tmp_path, capsys, text, names):
    out = tmp_path / "out"
    assert main(["run", "scenario1", "--config", text, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "semnav: error:" in err and names in err and "Traceback" not in err
    assert not list(out.glob("*.json"))  # no episode ran


def test_semnav_run_applies_its_config(tmp_path, monkeypatch):
    import controllers

    made = []

    class Spy(controllers.SemanticMPC):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            made.append(self)

    monkeypatch.setattr(controllers, "SemanticMPC", Spy)
    config = '{"horizon": {"steps": 10}, "recovery": {"restore_patience": null}}'
    assert main(["run", "scenario1", "--config", config, "--out", str(tmp_path)]) == 0
    (policy,) = made
    assert policy.config.horizon.steps == 10 and policy.config.recovery.restore_patience is None
    assert policy.config.solver == controllers.MPCConfig().solver  # the rest is the default
