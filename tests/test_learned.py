"""The ``learned`` coordination strategy: weights, partitions, bench, smoke training."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import semnav_env
from controllers.coordination import available_strategies, closure, make_strategy
from controllers.learned import (
    DEFAULT_WEIGHTS,
    N_FEATURES,
    LearnedCoordination,
    PairFeatures,
    PairNetwork,
)


def _is_partition(sets, agents) -> bool:
    members = [a for s in sets for a in s]
    return sorted(members) == sorted(agents) and all(sets)


def test_registered_by_importing_controllers():
    import controllers  # noqa: F401

    assert "learned" in available_strategies()
    strat = make_strategy("learned")
    assert strat.name == "learned" and strat.per_step


def test_shipped_weights_are_small_and_load():
    assert DEFAULT_WEIGHTS.exists()
    assert DEFAULT_WEIGHTS.stat().st_size < 1_000_000
    net = PairNetwork.load(DEFAULT_WEIGHTS)
    z = net.logits(np.zeros((3, N_FEATURES)))
    assert z.shape == (3, 2) and np.isfinite(z).all()


@pytest.mark.parametrize("agents", [["a"], ["a", "b"], ["r0", "r1", "r2", "r3", "r4"]])
def test_closure_is_a_partition_for_every_pair_subset(agents):
    pairs = list(itertools.combinations(agents, 2))
    for mask in range(2 ** len(pairs)) if len(pairs) <= 6 else range(64):
        chosen = [p for k, p in enumerate(pairs) if mask >> k & 1]
        part = closure(agents, chosen)
        assert _is_partition(part, agents)
        for a, b in chosen:  # chosen pairs always end up together
            assert any(a in s and b in s for s in part)


@pytest.mark.parametrize("scenario", ["scenario2", "scenario3", "scenario4"])
def test_learned_returns_a_valid_partition_and_is_deterministic(scenario):
    def run() -> list:
        env = semnav_env.parallel_env(scenario, max_cycles=15)
        env.reset(seed=3)
        strat = LearnedCoordination()
        out = []
        while env.agents:
            part = strat(env.world_view)
            assert _is_partition(part, env.world_view.agents)
            out.append(part)
            env.step({a: np.array([0.5, 0.1], np.float32) for a in env.agents})
        return out

    assert run() == run()


def test_pair_features_are_finite_and_symmetric_in_names():
    env = semnav_env.parallel_env("scenario4")
    env.reset(seed=0)
    pairs, x = PairFeatures()(env.world_view, coordinated=set())
    assert len(pairs) == 6 and x.shape == (6, N_FEATURES)
    assert np.isfinite(x).all() and (x[:, 0] == 1).all()
    assert all(a < b for a, b in pairs)


def test_bench_accepts_learned_configuration():
    from semnav_bench.rollout import run_episode
    from semnav_bench.sweep import make_policy, parse_configuration

    assert parse_configuration("learned") == ("learned", "fast")
    policy = make_policy("learned")
    assert policy.strategy.name == "learned"
    env = semnav_env.parallel_env("scenario3", max_cycles=4)
    rec = run_episode(env, policy, seed=0, scenario="scenario3", configuration="learned")
    assert rec.steps == 4 and len(rec.set_count) == 4


def test_smoke_training_writes_loadable_weights(tmp_path):
    for extra in ("torch", "stable_baselines3", "supersuit"):
        pytest.importorskip(extra, reason="the rl extra (pip install -e '.[rl]')")
    from training.coordination import train

    out = train(
        steps=24,
        seed=0,
        output=tmp_path / "c.npz",
        results=tmp_path,
        smoke=True,
        eval_every=16,
        eval_episodes=1,
    )
    # SB3's own tools ran alongside: the logger (with the robot episodes' figures),
    # checkpoints and EvalCallback's evaluations (issue 17, item 7).
    progress = (tmp_path / "sb3" / "coordination" / "progress.csv").read_text()
    header = progress.splitlines()[0].split(",")
    for key in ("fleet/collision", "fleet/solve_mean_ms", "eval/mean_reward", "train/loss"):
        assert key in header, key
    assert list((tmp_path / "checkpoints").glob("coordination_*_steps.zip"))
    assert (tmp_path / "eval" / "coordination" / "evaluations.npz").is_file()
    strat = LearnedCoordination(out)
    env = semnav_env.parallel_env("scenario3", max_cycles=2)
    env.reset(seed=0)
    assert _is_partition(strat(env.world_view), env.agents)


def test_robots_whose_plans_meet_coordinate_whatever_the_network_says():
    """Safety by construction (sets.plan_merge_s): a network that never coordinates leaves
    every robot alone, yet two robots whose plans meet head-on within 4 s share one set."""
    from controllers import SemanticMPC
    from controllers.mpc.model import rk4_rollout
    from controllers.mpc.sandbox import intersection_case
    from controllers.mpc.semantic_mpc import Plan

    view = intersection_case()  # robot_0 at x = 7 heading east, robot_1 at x = 13.5 west
    no = PairNetwork({"Wout": np.zeros((2, N_FEATURES)), "bout": np.array([1.0, -1.0])})
    strategy = LearnedCoordination(no)
    assert all(len(s) == 1 for s in strategy(view))
    policy = SemanticMPC(coordination=strategy)
    policy.reset(view)
    policy._step = 10
    cfg = policy.config
    u = np.zeros((cfg.horizon.steps, 2))
    for name in ("robot_0", "robot_1"):
        x0 = np.array(view.state(name), dtype=float)[:4]
        x0[3] = 1.0  # planned at 1 m/s along its heading
        x = rk4_rollout(x0[None], u[None], cfg.horizon.step_s, 1)[0]
        policy._plans[name] = Plan(x, u.copy(), policy._step, "ok")
    policy._maybe_reconfigure(view, tuple(sorted(view.agents)))
    assert frozenset({"robot_0", "robot_1"}) in policy.sets
    assert frozenset({"robot_2"}) in policy.sets and frozenset({"robot_3"}) in policy.sets
