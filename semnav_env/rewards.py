"""Reward terms and their weights (HighwayEnv style: a term per weight, same names).

Each term is computed unweighted and signed (penalties are negative), the reward is
``sum(weight * term)``, and ``infos[agent]["reward_terms"]`` holds the unweighted terms under the
names of the weights:

* ``progress``: decrease of the distance to go over this step, metres (positive when the agent
  approaches its active interface; the distance to go continues from interface midpoint to
  midpoint to the goal, so it does not jump when the mode increments).
* ``goal``: 1.0 on the step the agent reaches its goal area, else 0.
* ``collision``: -1.0 on a step with at least one contact (agent or boundary), else 0.
* ``control_effort``: ``-((a / a_bound)^2 + (omega / omega_bound)^2)`` of the applied (clipped)
  action, each bound the larger magnitude of its two limits.
* ``time``: -1.0 every step (weight 0 by default).

The env computes the terms and the reward of every agent and step here (:class:`Rewards`).

Example:
    >>> w = RewardWeights(goal=5.0)
    >>> w.combine({"progress": 0.2, "goal": 1.0, "collision": 0.0,
    ...            "control_effort": 0.0, "time": -1.0})
    5.2
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

REWARD_TERMS = ("progress", "goal", "collision", "control_effort", "time")


@dataclass(frozen=True, kw_only=True)
class RewardWeights:
    """Weights of the reward terms (see the module docstring for each term's definition)."""

    progress: float = 1.0
    goal: float = 10.0
    collision: float = 5.0
    control_effort: float = 0.01
    time: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"RewardWeights.{f.name} must be a finite number, got {v!r}")

    def combine(self, terms: Mapping[str, float]) -> float:
        """The weighted sum of ``terms`` (keys exactly :data:`REWARD_TERMS`)."""
        if set(terms) != set(REWARD_TERMS):
            raise KeyError(f"reward terms must be {REWARD_TERMS}, got {tuple(terms)}")
        return float(sum(getattr(self, name) * terms[name] for name in REWARD_TERMS))


class Rewards:
    """The reward terms of one agent's step, and their weighted sum, for one env.

    Args:
        weights: The weights (one per term, same names).
        a_bound: Acceleration scale of ``control_effort``, m/s² (the larger magnitude of the
            robot's two acceleration limits).
        omega_bound: Turn-rate scale of ``control_effort``, rad/s (likewise).

    Example:
        >>> r = Rewards(RewardWeights(), a_bound=0.5, omega_bound=0.5)
        >>> t = r.terms(progress_m=0.1, reached=False, collided=True, a=0.25, omega=0.0)
        >>> t["collision"], t["control_effort"], round(r.reward(t), 6)
        (-1.0, -0.25, -4.9025)
    """

    __slots__ = ("_a_bound", "_omega_bound", "weights")

    def __init__(self, weights: RewardWeights, *, a_bound: float, omega_bound: float) -> None:
        self.weights = weights
        self._a_bound = a_bound
        self._omega_bound = omega_bound

    def terms(
        self, *, progress_m: float, reached: bool, collided: bool, a: float, omega: float
    ) -> dict[str, float]:
        """The unweighted terms (module docstring): ``progress_m`` is the decrease of the
        distance to go, ``a``/``omega`` the applied (clipped) action."""
        return {
            "progress": progress_m,
            "goal": 1.0 if reached else 0.0,
            "collision": -1.0 if collided else 0.0,
            "control_effort": -((a / self._a_bound) ** 2 + (omega / self._omega_bound) ** 2),
            "time": -1.0,
        }

    def reward(self, terms: Mapping[str, float]) -> float:
        """``sum(weight * term)`` over the terms of :meth:`terms` (:meth:`RewardWeights.combine`
        without its key check: the same sum, term by term, in :data:`REWARD_TERMS` order)."""
        w = self.weights
        return float(
            sum(
                (
                    w.progress * terms["progress"],
                    w.goal * terms["goal"],
                    w.collision * terms["collision"],
                    w.control_effort * terms["control_effort"],
                    w.time * terms["time"],
                )
            )
        )
