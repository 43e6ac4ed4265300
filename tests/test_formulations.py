"""Every registered formulation against the shared interface (controllers.mpc.formulations)."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.mpc.formulations import (
    CompiledProblem,
    FastFormulation,
    ProblemShape,
    SetSolution,
    available_formulations,
    formulation_class,
    register_formulation,
)
from controllers.mpc.params import MPCConfig, Shapes
from controllers.mpc.sandbox import intersection_case
from controllers.mpc.semantic_mpc import SemanticMPC
from semnav_env.api import SolveStatus


def _set_inputs(formulation: str, n_agents: int):
    """A policy's real inputs for the first ``n_agents`` of the sandbox intersection."""
    view = intersection_case()
    mpc = SemanticMPC(
        coordination="always",
        formulation=formulation,
        config=MPCConfig(shapes=Shapes(precompile=False)),
    )
    mpc.reset(view)
    mpc.predict({}, view)  # configures the setups
    names = sorted(view.agents)[:n_agents]
    states = view.states()
    shape = mpc._shape(names)
    guesses = [mpc._guess(a, states[a])[:2] for a in names]
    inp = mpc._inputs(names, shape, states, guesses, [g[0][:, :2] for g in guesses])
    return mpc, shape, inp


@pytest.mark.parametrize("name", available_formulations())
@pytest.mark.parametrize("n_agents", [1, 2])
def test_formulation_builds_packs_solves_and_unpacks(name: str, n_agents: int) -> None:
    mpc, shape, inp = _set_inputs(name, n_agents)
    prob = mpc.cache.get(shape)
    cls = formulation_class(name)
    assert type(prob) is cls and isinstance(prob, CompiledProblem)
    names = [n for n, _ in prob.param_layout]
    assert len(names) == len(set(names)), "parameter names must be unique"
    p = prob.pack(inp)
    assert p.shape == (sum(s for _, s in prob.param_layout),)
    assert p.size == prob.solver.size_in("p")[0]
    assert np.all(np.isfinite(p))
    sol = prob.solve(inp)
    assert isinstance(sol, SetSolution) and isinstance(sol.status, SolveStatus)
    N = mpc.config.horizon.steps
    assert sol.x.shape == (n_agents, N + 1, 4) and sol.u.shape == (n_agents, N, 2)
    assert np.array_equal(sol.x[:, 0], inp.x0)
    xs, us = prob.unpack(sol.w, inp)
    if sol.status is SolveStatus.OK:  # the plan is the decision vector's
        assert np.array_equal(xs, sol.x) and np.array_equal(us, sol.u)
        assert prob.dynamics_defect(sol) < 1e-3
    lbx, ubx, w0 = prob.bounds_and_guess(inp)
    assert lbx.shape == ubx.shape == w0.shape == (prob.layout.n_w,)
    assert np.all(lbx <= ubx)


@pytest.mark.parametrize("name", available_formulations())
def test_pack_names_a_missing_or_misshapen_parameter(name: str) -> None:
    mpc, shape, inp = _set_inputs(name, 1)
    prob = mpc.cache.get(shape)
    first = prob.param_layout[1][0]
    parts = prob.pack_parts(inp)
    broken = type(prob).pack_parts

    def drop(self, inp):
        out = broken(self, inp)
        del out[first]
        return out

    prob.pack_parts = drop.__get__(prob)
    with pytest.raises(ValueError, match=repr(first)):
        prob.pack(inp)

    def short(self, inp):
        out = dict(parts)
        out[first] = out[first][:-1]
        return out

    prob.pack_parts = short.__get__(prob)
    with pytest.raises(ValueError, match=f"{first!r} has"):
        prob.pack(inp)


def test_registry_rejects_duplicates_and_unknown_names() -> None:
    class Again(FastFormulation):
        name = "fast"

    with pytest.raises(ValueError, match="already registered"):
        register_formulation(Again)

    class Plus(FastFormulation):
        name = "fast+x"

    with pytest.raises(ValueError, match="plain name"):
        register_formulation(Plus)
    with pytest.raises(TypeError):
        register_formulation(int)
    with pytest.raises(ValueError, match="unknown formulation 'nope'"):
        formulation_class("nope")
    with pytest.raises(ValueError, match="unknown formulation"):
        SemanticMPC(formulation="nope")
    with pytest.raises(ValueError, match="unknown formulation"):
        CompiledProblem(ProblemShape("nope", 1, 2, 4), MPCConfig(), None)
    assert available_formulations() == ("fast", "paper")


@pytest.mark.parametrize("n_agents", [1, 2])
def test_paper_formulation_matches_do_mpc_on_the_sandbox_intersection(n_agents: int) -> None:
    """The same problem built in do-mpc (the paper's tool) reaches the same optimum."""
    pytest.importorskip("do_mpc", reason="do-mpc is not installed (pip install -e '.[test]')")
    from controllers.mpc.dompc_reference import solve_with_dompc

    mpc, shape, inp = _set_inputs("paper", n_agents)
    prob = mpc.cache.get(shape)
    sol = prob.solve(inp)
    assert sol.status is SolveStatus.OK, sol.solver_status
    ref = solve_with_dompc(prob, inp)
    assert ref["success"], ref["status"]
    cost_ours, viol_ours = ref["cost_at_ours"](sol)  # ours, measured by do-mpc's objective
    assert viol_ours < 1e-6
    assert abs(cost_ours - ref["cost"]) <= 1e-4 * max(1.0, abs(ref["cost"]))
    assert np.max(np.abs(ref["x"][..., :2] - sol.x[..., :2])) < 1e-3
    assert np.max(np.abs(ref["u"] - sol.u)) < 1e-2  # the last input barely moves the cost


def test_paper_as_written_and_its_additions_by_name() -> None:
    paper = SemanticMPC(formulation="paper")
    assert paper.config.costs.progress_stage_weight == 0.0 and not paper.config.traffic.right_of_way
    assert paper.config.paper_ipopt.options == ()
    both = SemanticMPC(formulation="paper+traffic+stage")
    assert both.config.traffic.right_of_way and both.config.costs.progress_stage_weight == 1.0
    assert SemanticMPC(formulation="fast").config == MPCConfig()  # fast: the config as given
    with pytest.raises(ValueError, match="no addition 'lanes'"):
        SemanticMPC(formulation="paper+lanes")
    with pytest.raises(ValueError, match="no addition"):
        SemanticMPC(formulation="fast+traffic")


@pytest.mark.slow
def test_closed_loop_scenario2_dynamic_paper_completes() -> None:
    semnav_env = pytest.importorskip("semnav_env")
    from semnav_bench.rollout import run_episode

    env = semnav_env.parallel_env("scenario2")
    policy = SemanticMPC(coordination="dynamic", formulation="paper")
    rec = run_episode(env, policy, seed=0, scenario="scenario2", configuration="dynamic/paper")
    assert rec.completed and len(rec.completion_step) == 2, rec.completion_step
    assert rec.collisions == []


def test_sweep_configurations_name_formulations_with_additions() -> None:
    from semnav_bench.sweep import make_policy, validate_configuration

    validate_configuration("dynamic/paper+traffic")
    assert make_policy("always/paper+stage").config.costs.progress_stage_weight == 1.0
    with pytest.raises(ValueError, match=r"'dynamic/paper\+nope'.*no addition 'nope'"):
        validate_configuration("dynamic/paper+nope")
    with pytest.raises(ValueError, match="unknown formulation 'quick'"):
        validate_configuration("never/quick")
