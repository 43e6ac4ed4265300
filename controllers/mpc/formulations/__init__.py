"""The MPC problems (paper, eq. (1)-(12)), one module per formulation, built once per *shape*
and cached.

Every formulation is a subclass of :class:`CompiledProblem` (the shared interface, see
:mod:`controllers.mpc.formulations.base`) registered by name, like the coordination strategies:

``fast`` (default, :mod:`.fast`)
    Hyperplanes fixed from the shifted previous plan, linear constraints, SQP real-time
    iteration.
``paper`` (:mod:`.paper`)
    The paper's: hyperplane variables per boundary and step, IPOPT, none of our additions;
    they are available to it by name: ``paper+traffic``, ``paper+stage``, ``paper+tuned``.

A new formulation is a new module with a subclass and one :func:`register_formulation` call.

Everything that changes between calls is a parameter or a bound: initial states, hyperplanes or
boundary vertices, objective lines and weights, linearisation of the other agents, speed limits
(bounds on ``v``), soft radii.

Example:
    >>> available_formulations()
    ('fast', 'paper')
    >>> formulation_class("paper").__name__
    'PaperFormulation'
    >>> sorted(formulation_class("paper").additions)
    ['merge', 'stage', 'traffic', 'tuned']
"""

from __future__ import annotations

from controllers.mpc.formulations.base import (
    GOAL_ROW,
    CompiledProblem,
    ProblemShape,
    SetInputs,
    SetSolution,
)
from controllers.mpc.formulations.fast import FastFormulation
from controllers.mpc.formulations.paper import PaperFormulation
from controllers.mpc.params import MPCConfig
from semnav_env.robot import RobotParams

_REGISTRY: dict[str, type[CompiledProblem]] = {}


def register_formulation(cls: type[CompiledProblem]) -> type[CompiledProblem]:
    """Register a formulation class under ``cls.name``; a name already taken is an error.

    Example:
        >>> class Mine(FastFormulation):
        ...     name = "fast"
        >>> register_formulation(Mine)
        Traceback (most recent call last):
        ...
        ValueError: formulation 'fast' is already registered (FastFormulation)
    """
    if not (isinstance(cls, type) and issubclass(cls, CompiledProblem)):
        raise TypeError(f"register_formulation: {cls!r} is not a CompiledProblem subclass")
    if not cls.name or "+" in cls.name or "/" in cls.name:
        raise ValueError(
            f"register_formulation: {cls.__name__} needs a plain name, not {cls.name!r}"
        )
    if cls.name in _REGISTRY:
        raise ValueError(
            f"formulation {cls.name!r} is already registered ({_REGISTRY[cls.name].__name__})"
        )
    _REGISTRY[cls.name] = cls
    return cls


def available_formulations() -> tuple[str, ...]:
    return tuple(sorted(_REGISTRY))


def parse_formulation(name: str) -> tuple[type[CompiledProblem], tuple[str, ...]]:
    """``"paper+traffic+stage"`` -> (the ``paper`` class, ``("traffic", "stage")``); an
    unknown formulation or addition is a ``ValueError`` naming it.

    Example:
        >>> cls, extra = parse_formulation("paper+traffic")
        >>> cls.name, extra
        ('paper', ('traffic',))
    """
    base, *extra = name.split("+") if isinstance(name, str) else [name]
    cls = _REGISTRY.get(base) if isinstance(base, str) else None
    if cls is None:
        raise ValueError(f"unknown formulation {name!r}; use one of {available_formulations()}")
    for add in extra:
        if add not in cls.additions:
            known = tuple(sorted(cls.additions)) or "none"
            raise ValueError(
                f"formulation {name!r}: {base!r} has no addition {add!r}; known: {known}"
            )
    if len(set(extra)) != len(extra):
        raise ValueError(f"formulation {name!r}: an addition is named twice")
    return cls, tuple(extra)


def formulation_class(name: str) -> type[CompiledProblem]:
    """The registered class of formulation ``name`` (with or without ``+additions``); an
    unknown name is a ``ValueError``."""
    return parse_formulation(name)[0]


register_formulation(FastFormulation)
register_formulation(PaperFormulation)


class ProblemCache:
    """Compiled problems by shape, built once each (a solve then only sets parameters).

    The cache is an object owned by a policy (no global state); share one between policies
    to share compiled solvers.

    Example:
        >>> cache = ProblemCache(MPCConfig(), RobotParams())
        >>> p = cache.get(ProblemShape("fast", 1, 8, 4))
        >>> cache.get(ProblemShape("fast", 1, 8, 4)) is p
        True
    """

    def __init__(self, config: MPCConfig, robot: RobotParams) -> None:
        self.config, self.robot = config, robot
        self._problems: dict[ProblemShape, CompiledProblem] = {}
        self.builds = 0
        self.build_time_s = 0.0

    def get(self, shape: ProblemShape) -> CompiledProblem:
        prob = self._problems.get(shape)
        if prob is None:
            prob = CompiledProblem(shape, self.config, self.robot)
            self._problems[shape] = prob
            self.builds += 1
            self.build_time_s += prob.build_time_s
        return prob

    def __contains__(self, shape: ProblemShape) -> bool:
        return shape in self._problems

    def __len__(self) -> int:
        return len(self._problems)


__all__ = [
    "GOAL_ROW",
    "CompiledProblem",
    "FastFormulation",
    "PaperFormulation",
    "ProblemCache",
    "ProblemShape",
    "SetInputs",
    "SetSolution",
    "available_formulations",
    "formulation_class",
    "parse_formulation",
    "register_formulation",
]
