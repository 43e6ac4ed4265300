"""Coordination strategies: who is in which coordinating set (one MPC problem per set).

Every strategy is a callable ``strategy(view) -> tuple[frozenset[str], ...]`` returning a
partition of ``view.agents``, sorted by the smallest agent name in each set. Registered by name:

``never``     every agent alone, blind to the others (paper, configuration **N**);
``always``    one set of all agents (**A**);
``dynamic``   Algorithm 2 (route-horizon overlap over ``N_hA``, transitive; **D**), through
              :func:`semnav_env.semantics.coordinating_sets`;
``distance``  agents closer than a radius, closed transitively (a common heuristic);
``learned``   whatever a trained model decides: register it with :func:`register_strategy`.

``per_step`` strategies (distance, learned) depend on the state, so the MPC re-evaluates them
every control step; the others only change when a mode or the graph changes.

Example:
    >>> strat = make_strategy("never")
    >>> class View:
    ...     agents = ("b", "a")
    >>> strat(View())
    (frozenset({'a'}), frozenset({'b'}))
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

import numpy as np

Partition = tuple[frozenset[str], ...]


class Strategy(Protocol):
    name: str
    per_step: bool

    def __call__(self, view: Any) -> Partition: ...


def normalise(sets: Iterable[Iterable[str]], agents: Sequence[str]) -> Partition:
    """Check that ``sets`` partition ``agents`` and sort them by their smallest name."""
    out = [frozenset(s) for s in sets if s]
    seen: set[str] = set()
    for s in out:
        if seen & s:
            raise ValueError(f"coordinating sets overlap: {sorted(seen & s)}")
        seen |= s
    missing = set(agents) - seen
    out += [frozenset({a}) for a in missing]
    extra = seen - set(agents)
    if extra:
        out = [s - extra for s in out if s - extra]
    return tuple(sorted(out, key=min))


class Never:
    name, per_step = "never", False

    def __call__(self, view: Any) -> Partition:
        return normalise(({a} for a in view.agents), view.agents)


class Always:
    name, per_step = "always", False

    def __call__(self, view: Any) -> Partition:
        return normalise([set(view.agents)], view.agents)


def _algorithm2(
    routes: Mapping[str, Sequence[str]], modes: Mapping[str, int], horizon: int
) -> Partition:
    """Paper's Algorithm 2 (used only if the semantics package does not provide it)."""
    agents = sorted(routes)
    win = {a: set(routes[a][modes[a] : modes[a] + horizon + 1]) for a in agents}
    parent = {a: a for a in agents}

    def find(a: str) -> str:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, a in enumerate(agents):
        for b in agents[i + 1 :]:
            if win[a] & win[b]:
                parent[find(a)] = find(b)
    groups: dict[str, set[str]] = {}
    for a in agents:
        groups.setdefault(find(a), set()).add(a)
    return normalise(groups.values(), agents)


class Dynamic:
    """Algorithm 2 with route horizon ``P_i[m_i .. m_i + N_hA]`` (``N_hA = 1``: this area and
    the next), the reading of ``semnav_env/semantics/api_contract.md``."""

    name, per_step = "dynamic", False

    def __init__(self, horizon: int = 1) -> None:
        self.horizon = horizon

    def __call__(self, view: Any) -> Partition:
        routes = {a: tuple(view.route(a)) for a in view.agents}
        modes = {a: int(view.mode(a)) for a in view.agents}
        try:
            from semnav_env.semantics import coordinating_sets
        except ImportError:  # the semantics package is still being written
            coordinating_sets = None
        if coordinating_sets is None:
            return _algorithm2(routes, modes, self.horizon)
        return normalise(coordinating_sets(routes, modes, horizon=self.horizon), view.agents)


class Distance:
    """Agents within ``radius_m`` of each other coordinate, closed transitively."""

    name, per_step = "distance", True

    def __init__(self, radius_m: float = 5.0) -> None:
        if radius_m <= 0:
            raise ValueError(f"Distance.radius_m must be > 0, got {radius_m}")
        self.radius_m = radius_m

    def __call__(self, view: Any) -> Partition:
        agents = sorted(view.agents)
        states = view.states()
        pos = np.array([states[a][:2] for a in agents]).reshape(-1, 2)
        parent = list(range(len(agents)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
        for i in range(len(agents)):
            for j in range(i + 1, len(agents)):
                if d[i, j] <= self.radius_m:
                    parent[find(i)] = find(j)
        groups: dict[int, set[str]] = {}
        for i, a in enumerate(agents):
            groups.setdefault(find(i), set()).add(a)
        return normalise(groups.values(), agents)


_REGISTRY: dict[str, Callable[..., Strategy]] = {
    "never": Never,
    "always": Always,
    "dynamic": Dynamic,
    "distance": Distance,
}


def register_strategy(name: str, factory: Callable[..., Strategy]) -> None:
    """Register a strategy factory by name (the hook for ``learned``).

    Example:
        >>> register_strategy("everyone", Always)
        >>> make_strategy("everyone").name
        'always'
    """
    _REGISTRY[name] = factory


def available_strategies() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def make_strategy(name: str | Strategy, **kwargs: Any) -> Strategy:
    """A strategy by name (``never``, ``always``, ``dynamic``, ``distance``, ``learned``)."""
    if not isinstance(name, str):
        return name
    if name not in _REGISTRY:
        hint = " (register a trained one with register_strategy)" if name == "learned" else ""
        raise KeyError(
            f"unknown coordination strategy {name!r}{hint}; known: {available_strategies()}"
        )
    return _REGISTRY[name](**kwargs)
