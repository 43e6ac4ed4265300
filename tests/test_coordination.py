"""Coordination strategies: partitions of the active agents."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.coordination import (
    available_strategies,
    make_strategy,
    normalise,
    register_strategy,
)


class View:
    def __init__(self, routes, modes, positions=None):
        self._routes, self._modes = routes, modes
        self._pos = positions or {a: (0.0, 0.0) for a in routes}
        self.agents = tuple(sorted(routes))

    def route(self, a):
        return self._routes[a]

    def mode(self, a):
        return self._modes[a]

    def states(self):
        return {a: np.array([*self._pos[a], 0.0, 0.0]) for a in self.agents}


ROUTES = {
    "a": ("A", "B", "C", "D"),
    "b": ("D", "C", "E"),
    "c": ("X", "Y"),
    "d": ("Y", "Z"),
}


def _is_partition(sets, agents):
    flat = [a for s in sets for a in s]
    return sorted(flat) == sorted(agents) and len(flat) == len(set(flat))


def test_never_always():
    v = View(ROUTES, dict.fromkeys(ROUTES, 0))
    assert make_strategy("never")(v) == tuple(frozenset({a}) for a in "abcd")
    assert make_strategy("always")(v) == (frozenset("abcd"),)


def test_dynamic_overlap_horizon_one():
    # N_hA = 1: current area and the next. a: {A, B}; b: {D, C}; c: {X, Y}; d: {Y, Z}
    v = View(ROUTES, dict.fromkeys(ROUTES, 0))
    sets = make_strategy("dynamic", horizon=1)(v)
    assert sets == (frozenset({"a"}), frozenset({"b"}), frozenset({"c", "d"}))
    v = View(ROUTES, {"a": 1, "b": 0, "c": 0, "d": 0})  # a: {B, C} overlaps b: {D, C}
    assert frozenset({"a", "b"}) in make_strategy("dynamic", horizon=1)(v)


def test_dynamic_transitive():
    routes = {"a": ("P", "Q"), "b": ("Q", "R"), "c": ("R", "S")}
    v = View(routes, dict.fromkeys(routes, 0))
    assert make_strategy("dynamic")(v) == (frozenset("abc"),)


def test_distance_transitive():
    pos = {"a": (0, 0), "b": (4, 0), "c": (8, 0), "d": (30, 0)}
    v = View(dict.fromkeys(pos, ("A",)), dict.fromkeys(pos, 0), pos)
    strat = make_strategy("distance", radius_m=5.0)
    assert strat.per_step
    assert strat(v) == (frozenset("abc"), frozenset("d"))


def test_learned_hook():
    with pytest.raises(KeyError, match="unknown coordination strategy"):
        make_strategy("nonexistent_learned")  # message names the registration hook for "learned"
    register_strategy("learned_test", lambda **kw: make_strategy("always"))
    assert "learned_test" in available_strategies()
    v = View(ROUTES, dict.fromkeys(ROUTES, 0))
    assert make_strategy("learned_test")(v) == (frozenset("abcd"),)


def test_a_registered_name_is_not_overwritten_silently():
    register_strategy("dup_test", lambda **kw: make_strategy("always"))
    with pytest.raises(ValueError, match="'dup_test' is already registered"):
        register_strategy("dup_test", lambda **kw: make_strategy("never"))
    v = View(ROUTES, dict.fromkeys(ROUTES, 0))
    assert make_strategy("dup_test")(v) == (frozenset("abcd"),)  # still the first
    register_strategy("dup_test", lambda **kw: make_strategy("never"), replace=True)
    assert len(make_strategy("dup_test")(v)) == 4  # replaced on request
    with pytest.raises(ValueError, match="already registered"):
        register_strategy("always", lambda **kw: make_strategy("never"))  # built-ins too


def test_normalise_rejects_overlap():
    with pytest.raises(ValueError):
        normalise([{"a", "b"}, {"b"}], ["a", "b"])


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.lists(st.integers(0, 6), min_size=1, max_size=5), min_size=1, max_size=6),
    st.integers(0, 3),
)
def test_algorithm2_is_a_partition_closed_under_overlap(routes_raw, horizon):
    routes = {f"r{i}": tuple(f"A{x}" for x in r) for i, r in enumerate(routes_raw)}
    modes = {a: 0 for a in routes}
    sets = make_strategy("dynamic", horizon=horizon)(View(routes, modes))
    assert _is_partition(sets, routes)
    win = {a: set(routes[a][: horizon + 1]) for a in routes}
    for s in sets:
        for t in sets:
            if s != t:
                assert not any(win[a] & win[b] for a in s for b in t)
    v = View(routes, modes)
    assert _is_partition(make_strategy("dynamic", horizon=horizon)(v), routes)
