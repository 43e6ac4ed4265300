"""Fuzzing (issue 16): mutated maps, scenarios, actions and run-time edits.

The only exceptions allowed to escape are the project's own: ``MapError``/``ScenarioError``, or
a ``ValueError``/``KeyError``/``TypeError`` raised by the project's code itself (its traceback
ends in ``semnav_env``, ``semnav_bench`` or ``controllers``), never one from inside numpy,
rdflib, shapely or pymunk; and nothing hangs (each example runs under an alarm). Sizes are kept
small so the file runs in well under a minute (``SEMNAV_FUZZ_EXAMPLES`` raises the count).
"""

from __future__ import annotations

import copy
import math
import os
import re
import signal
import tomllib
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rdflib import Graph, Literal
from rdflib.namespace import XSD

from semnav_env.env import EnvConfig, SemnavParallelEnv
from semnav_env.semantics import BoundaryKind, MapError, ScenarioError
from semnav_env.semantics.maps import load_map_from_graph
from semnav_env.semantics.model import Route, Scenario
from semnav_env.semantics.scenario import load_scenario, maps_dir
from semnav_env.semantics.vocab import GEO, SEMNAV

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tuple(str(ROOT / d) for d in ("semnav_env", "semnav_bench", "controllers"))
EXAMPLE = Graph().parse(maps_dir() / "example.ttl", format="turtle")
TRIPLES = sorted(EXAMPLE)
ROUTE = ("S0", "S1", "S2", "S_end")
# SEMNAV_FUZZ_EXAMPLES=500 (and SEMNAV_FUZZ_RANDOM=1 for new draws) hunts longer than the suite.
FUZZ = settings(
    max_examples=int(os.environ.get("SEMNAV_FUZZ_EXAMPLES", "40")),
    deadline=10_000,
    derandomize=not os.environ.get("SEMNAV_FUZZ_RANDOM"),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
ALARM_S = 30  # a hang fails the example instead of stalling the suite


@contextmanager
def _alarm(seconds: int = ALARM_S):
    def hang(_signum, _frame):
        raise TimeoutError(f"example did not finish within {seconds} s")

    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _check_project_error(exc: BaseException) -> None:
    """Fail unless ``exc`` is one of the project's own errors (see the module docstring)."""
    if isinstance(exc, MapError | ScenarioError):
        return
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = tb.tb_frame.f_code.co_filename if tb is not None else "?"
    if isinstance(exc, ValueError | KeyError | TypeError) and where.startswith(PROJECT):
        return
    raise AssertionError(
        f"a library's error escaped: {type(exc).__name__}: {exc} (raised in {where})"
    ) from exc


# ----------------------------------------------------------------------------- strategies
_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.floats(-1e6, 1e6),
    st.integers(-(10**12), 10**12),
    st.sampled_from([0.0, -0.0, 1e308, -1e308, 5e-324, 90000.0]),
)
_coordinate_text = st.one_of(_numbers.map(repr), st.sampled_from(["abc", "", "1e", "--1", "0x10"]))
_label_values = st.one_of(
    _numbers.map(lambda v: Literal(v, datatype=XSD.double) if isinstance(v, float) else Literal(v)),
    st.sampled_from(
        [
            Literal("fast"),
            Literal(True),
            Literal("1.0", datatype=XSD.double),
            Literal("x", datatype=XSD.double),
        ]
    ),
)


@st.composite
def mutated_maps(draw) -> Graph:
    """The example map with triples dropped, duplicated onto other nodes, coordinates and labels
    perturbed."""
    g = copy.deepcopy(EXAMPLE)
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.sampled_from(["drop", "duplicate", "coordinate", "label", "relink"]))
        triples = sorted(g)
        s, p, o = draw(st.sampled_from(triples))
        if kind == "drop":
            g.remove((s, p, o))
        elif kind == "duplicate":  # the same predicate and object on another subject
            s2 = draw(st.sampled_from(sorted({t[0] for t in triples})))
            g.add((s2, p, o))
        elif kind == "relink":  # the object replaced by another node
            o2 = draw(st.sampled_from(sorted({t[0] for t in triples})))
            g.remove((s, p, o))
            g.add((s, p, o2))
        elif kind == "coordinate":
            wkts = [t for t in triples if t[1] == GEO.asWKT]
            s, p, o = draw(st.sampled_from(wkts))
            numbers = list(re.finditer(r"-?\d+(?:\.\d+)?", str(o)))
            m = draw(st.sampled_from(numbers))
            text = str(o)[: m.start()] + draw(_coordinate_text) + str(o)[m.end() :]
            g.remove((s, p, o))
            g.add((s, p, Literal(text, datatype=GEO.wktLiteral)))
        else:
            areas = sorted(set(g.subjects(None, SEMNAV.Area)))
            area = draw(st.sampled_from(areas))
            pred = draw(st.sampled_from([SEMNAV.speedLimit, SEMNAV.clearance, SEMNAV.keepOut]))
            g.add((area, pred, draw(_label_values)))
    return g


_scalars = st.one_of(
    st.none(), st.booleans(), _numbers, st.text(max_size=4), st.complex_numbers(allow_nan=True)
)
_actions = st.one_of(
    _scalars,
    st.lists(_scalars, max_size=4),
    st.tuples(_numbers, _numbers),
    st.builds(
        lambda v, dt: np.array(v).astype(dt),
        st.lists(st.floats(-1e6, 1e6), min_size=0, max_size=4),
        st.sampled_from([np.float32, np.float64, np.int64, np.bool_, np.complex128, "U3", object]),
    ),
    st.builds(np.full, st.sampled_from([(2,), (1, 2), (2, 1), (3,), (0,)]), _numbers),
    st.dictionaries(st.text(max_size=2), _numbers, max_size=2),
)


# ---------------------------------------------------------------------------------- tests
@FUZZ
@given(graph=mutated_maps())
def test_mutated_maps_load_or_fail_with_a_map_error(graph):
    with _alarm():
        try:
            m = load_map_from_graph(graph, "fuzz.ttl")
        except Exception as exc:
            _check_project_error(exc)
            return
        # It loaded: an env on it must reset and step (or refuse with a project error).
        scenario = Scenario(
            name="fuzz",
            source="fuzz.toml",
            map_path="fuzz.ttl",
            routes=(Route(agent="robot_0", areas=ROUTE),),
            max_cycles=3,
        )
        try:
            env = SemnavParallelEnv(scenario, EnvConfig(), semantic_map=m)
            env.reset(seed=0)
            for _ in range(2):
                env.step({a: np.array([0.5, 0.1], np.float32) for a in env.agents})
        except Exception as exc:
            _check_project_error(exc)


_SCENARIO = tomllib.loads((maps_dir() / "scenario2.toml").read_text(encoding="utf-8"))
_toml_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 10**6),
    st.floats(allow_nan=False),
    st.text(max_size=6),
    st.lists(st.text(max_size=6), max_size=3),
    st.sampled_from([["H_0_0"], [], ["X_0_0", "X_2_2"], {"position": [1.0, "a"]}]),
)


@st.composite
def mutated_scenarios(draw) -> dict:
    data = copy.deepcopy(_SCENARIO)
    data["map"] = str(maps_dir() / "warehouse.ttl")
    for _ in range(draw(st.integers(1, 3))):
        target = draw(st.sampled_from(["top", "agent"]))
        agents = data.get("agents")
        table = data
        if target == "agent" and isinstance(agents, list) and agents:
            table = draw(st.sampled_from(agents))
        if not isinstance(table, dict):
            continue
        key = draw(st.sampled_from([*sorted(table), "name", "route", "goal", "extra"]))
        if draw(st.booleans()) and key in table:
            del table[key]
        else:
            value = draw(_toml_values)
            if value is not None:
                table[key] = value
    return data


@FUZZ
@given(data=mutated_scenarios())
def test_mutated_scenarios_load_or_fail_with_a_scenario_error(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    with _alarm():
        try:
            load_scenario(path)
        except Exception as exc:
            _check_project_error(exc)


@pytest.fixture(scope="module")
def env():
    e = SemnavParallelEnv("scenario3", EnvConfig())
    e.reset(seed=0)
    return e


@FUZZ
@given(action=_actions, which=st.integers(0, 3), extra=st.sampled_from([None, "ghost", 7]))
def test_any_action_is_stepped_or_refused_with_a_project_error(env, action, which, extra):
    if not env.agents:
        env.reset(seed=0)
    actions = {a: np.zeros(2, np.float32) for a in env.agents}
    actions[env.agents[which % len(env.agents)]] = action
    if extra is not None:
        actions[extra] = np.zeros(2)
    with _alarm():
        try:
            env.step(actions)
        except Exception as exc:
            _check_project_error(exc)
        # Refused or not, the env still steps.
        if env.agents:
            env.step({a: np.zeros(2, np.float32) for a in env.agents})


_vertex_lists = st.lists(st.tuples(_numbers, _numbers), max_size=5)


@FUZZ
@given(
    op=st.sampled_from(["add", "move", "label", "remove"]),
    name=st.text(max_size=5),
    vertices=st.one_of(_vertex_lists, _scalars),
    value=_scalars,
    kind=st.sampled_from([*BoundaryKind, "wall", None]),
    closed=_scalars,
)
def test_run_time_edits_apply_or_fail_with_a_map_error(
    env, op, name, vertices, value, kind, closed
):
    world = env.semantic_map.world
    area = sorted(world.areas)[0]
    target = name if name and name[0] == "W" else sorted(world.boundaries)[0]
    with _alarm():
        try:
            if op == "add":
                env.add_boundary(name, kind, vertices, areas=[area], closed=closed)
            elif op == "move":
                env.move_boundary(target, vertices)
            elif op == "label":
                env.set_area_label(area, speed_limit_mps=value, clearance_m=value)
            else:
                env.remove_boundary(name)
        except Exception as exc:
            _check_project_error(exc)
        if env.agents:
            env.step({a: np.zeros(2, np.float32) for a in env.agents})
        else:
            env.reset(seed=0)
    assert all(
        math.isfinite(c)
        for b in env.semantic_map.world.boundaries.values()
        for p in b.vertices
        for c in p
    )
