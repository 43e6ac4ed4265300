"""The one policy protocol for everything that acts (``semnav_env.api.Policy``: MPC, RL,
heuristics; its example is there), and the adapter that makes a stable-baselines3 model one.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

# The protocol lives in the env package (the contracts between the layers); re-exported here.
from semnav_env.api import Policy, WorldView

__all__ = ["Policy", "SB3Policy"]


class SB3Policy:
    """Adapter: a stable-baselines3 model (one shared network for all agents) as a Policy.

    Calls ``model.predict(obs, deterministic=True)`` once on the stacked observations of the
    active agents and clips the actions to the robot's bounds.

    Example:
        >>> class Const:  # anything with SB3's predict signature
        ...     def predict(self, obs, deterministic=True):
        ...         return np.ones((len(obs), 2)), None
        >>> pol = SB3Policy(Const())
        >>> actions, _ = pol.predict({"a": np.zeros(3)}, view=None)
        >>> actions["a"].tolist()
        [0.5, 0.5]
    """

    def __init__(self, model: Any, *, deterministic: bool = True) -> None:
        self.model = model
        self.deterministic = deterministic
        self._low = np.array([-0.5, -0.5], dtype=np.float32)
        self._high = np.array([0.5, 0.5], dtype=np.float32)

    def reset(self, view: WorldView | None) -> None:
        robot = None if view is None else view.robot
        if robot is not None:
            self._low = np.asarray(robot.action_low, dtype=np.float32)
            self._high = np.asarray(robot.action_high, dtype=np.float32)

    def predict(
        self, observations: Mapping[str, np.ndarray], view: WorldView | None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        live = None if view is None else set(view.agents)
        agents = [a for a in observations if live is None or a in live]
        if not agents:
            return {}, {}
        batch = np.stack([np.asarray(observations[a]) for a in agents])
        act, _ = self.model.predict(batch, deterministic=self.deterministic)
        act = np.asarray(act, dtype=np.float32).reshape(len(agents), -1)
        return {
            a: np.clip(act[k], self._low, self._high).astype(np.float32)
            for k, a in enumerate(agents)
        }, {}
