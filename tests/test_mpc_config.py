"""MPCConfig: frozen groups, nested mappings from JSON, errors that name the bad key or field."""

from __future__ import annotations

import dataclasses
import json

import pytest

from controllers.mpc.params import MPCConfig, Parallel, Solver, Traffic


def test_groups_are_frozen_and_the_config_hashable():
    cfg = MPCConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.solver.qp_budget = 3  # type: ignore[misc]
    assert hash(cfg) == hash(MPCConfig())  # no mutable field left (the options are pairs)
    assert cfg.solver.piqp_options == (("max_iter", 30),)


def test_nested_mapping_round_trips_through_json():
    cfg = MPCConfig(solver=Solver(qp_budget=6, piqp_options=(("max_iter", 40),)))
    data = json.loads(json.dumps(cfg.to_dict()))
    assert MPCConfig.from_dict(data) == cfg
    # JSON gives options as an object and tuples as lists: both read back as pairs/tuples
    got = MPCConfig.from_dict(
        {"costs": {"r_input": [0.1, 0.2]}, "paper_ipopt": {"options": {"tol": 1e-6}}}
    )
    assert got.costs.r_input == (0.1, 0.2)
    assert got.paper_ipopt.options == (("tol", 1e-6),)


def test_with_changes_keeps_the_other_fields():
    base = MPCConfig(traffic=Traffic(lane_weight=0.0))
    cfg = base.with_changes({"traffic": {"right_of_way": False}})
    assert cfg.traffic == Traffic(lane_weight=0.0, right_of_way=False)
    assert cfg.solver == base.solver
    assert base.with_changes({}) is base


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"solvers": {}}, r"unknown key 'solvers'"),
        ({"solver": {"qp_budgets": 6}}, r"unknown key 'solver\.qp_budgets'"),
        ({"horizon_steps": 10}, r"unknown key 'horizon_steps'"),  # the old flat name
    ],
)
def test_unknown_keys_are_named(changes, message):
    with pytest.raises(ValueError, match=message):
        MPCConfig.from_dict(changes)


def test_bad_values_name_the_field():
    with pytest.raises(ValueError, match=r"MPCConfig\.solver: violated qp_budget >= sqp"):
        MPCConfig.from_dict({"solver": {"qp_budget": 2}})
    with pytest.raises(ValueError, match=r"MPCConfig\.horizon: violated steps >= 2"):
        MPCConfig.from_dict({"horizon": {"steps": 1}})
    with pytest.raises(TypeError, match=r"MPCConfig\.horizon\.steps must be"):
        MPCConfig.from_dict({"horizon": {"steps": "10"}})
    with pytest.raises(TypeError, match=r"MPCConfig\.solver\.piqp_options must be"):
        Solver(piqp_options={"max_iter": 30})  # type: ignore[arg-type]  # a mutable dict
    with pytest.raises(ValueError, match=r"piqp_options names unique"):
        Solver(piqp_options=(("max_iter", 30), ("max_iter", 40)))
    with pytest.raises(TypeError, match=r"MPCConfig\.parallel must be a Parallel"):
        MPCConfig(parallel={"workers": 2})  # type: ignore[arg-type]
    with pytest.raises(TypeError, match=r"MPCConfig\.traffic must be a mapping"):
        MPCConfig.from_dict({"traffic": True})
    assert MPCConfig(parallel=Parallel(workers=2)).parallel.workers == 2
