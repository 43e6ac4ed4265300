"""A Gymnasium single-agent view of the parallel env: one agent learns, the others follow a policy.

The learning agent (chosen by name) gets the parallel env's observation and action spaces
unchanged; its reward, termination and infos are the parallel env's for that agent; truncation
happens at ``max_cycles`` as in the parallel env. The other agents act through a
``controllers.policy.Policy`` (``reset(view)``, ``predict(observations, view)``), a plain callable
``observations -> actions`` (both mappings agent -> value), or, by default, :class:`Brake`.
Once the learning agent's episode ends, call ``reset`` (Gymnasium's contract); the others'
episodes end with it.

Example:
    >>> import numpy as np, semnav_env
    >>> env = semnav_env.single_agent_env("scenario3", agent="robot_1", max_cycles=5)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape == env.observation_space.shape, info["mode"]
    (True, 0)
    >>> obs, reward, terminated, truncated, info = env.step(np.array([0.5, 0.0], np.float32))
    >>> type(reward).__name__, terminated, truncated
    ('float', False, False)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import gymnasium
import numpy as np

from semnav_env.env import SemnavParallelEnv

ObservationDict = Mapping[str, np.ndarray]
ActionFn = Callable[[ObservationDict], Mapping[str, Any]]


class Brake:
    """The default policy of the other agents: full braking, no turning (``a = a_min``,
    ``omega = 0``), so they come to rest and stay there.

    Example:
        >>> import numpy as np, semnav_env
        >>> env = semnav_env.parallel_env("scenario1")
        >>> _ = env.reset(seed=0)
        >>> actions, telemetry = Brake().predict({"robot_1": np.zeros(3)}, env.world_view)
        >>> actions["robot_1"].tolist(), telemetry
        ([-0.5, 0.0], {})
    """

    def reset(self, view: Any) -> None:
        """Nothing to reset (stateless)."""

    def predict(
        self, observations: ObservationDict, view: Any
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """``[a_min, 0]`` for every agent in ``observations``, and empty telemetry."""
        act = np.array([view.robot.a_min_mps2, 0.0], dtype=np.float32)
        return {a: act.copy() for a in observations}, {}


class _CallablePolicy:
    """Adapts ``fn(observations) -> actions`` to the policy protocol."""

    def __init__(self, fn: ActionFn) -> None:
        self.fn = fn

    def reset(self, view: Any) -> None:
        pass

    def predict(
        self, observations: ObservationDict, view: Any
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return dict(self.fn(observations)), {}


def _as_policy(others: Any) -> Any:
    if others is None:
        return Brake()
    if callable(getattr(others, "predict", None)) and callable(getattr(others, "reset", None)):
        return others
    if callable(others):
        return _CallablePolicy(others)
    raise TypeError(
        "others must be None, a policy with reset(view) and predict(observations, view), "
        f"or a callable observations -> actions; got {others!r}"
    )


class SingleAgentEnv(gymnasium.Env):
    """One agent of a :class:`~semnav_env.env.SemnavParallelEnv` as a ``gymnasium.Env``.

    Args:
        parallel: The parallel env to wrap (this wrapper owns it from now on).
        agent: The learning agent's name; None takes the first of ``possible_agents``.
        others: The other agents' policy: a ``controllers.policy.Policy``, a callable
            ``observations -> actions`` (mappings agent -> observation / ``[a, omega]``), or
            None for :class:`Brake`. It is reset after each ``reset`` with the world view and
            asked each step for the other agents still live.

    Raises:
        KeyError: ``agent`` is not one of the parallel env's agents.
        TypeError: ``others`` is none of the above.

    Example:
        >>> import numpy as np, semnav_env
        >>> par = semnav_env.parallel_env("scenario1", max_cycles=2)
        >>> env = SingleAgentEnv(par, others=lambda obs: {a: np.zeros(2) for a in obs})
        >>> _ = env.reset(seed=1)
        >>> _, _, _, truncated, _ = env.step(env.action_space.sample())
        >>> _, _, _, truncated, _ = env.step(env.action_space.sample())
        >>> env.agent, truncated
        ('robot_0', True)
    """

    metadata: dict[str, Any] = {  # noqa: RUF012  # gymnasium declares it an instance variable
        "render_modes": list(SemnavParallelEnv.metadata["render_modes"]),
        "render_fps": SemnavParallelEnv.metadata["render_fps"],
    }

    def __init__(
        self, parallel: SemnavParallelEnv, agent: str | None = None, others: Any = None
    ) -> None:
        if not isinstance(parallel, SemnavParallelEnv):
            raise TypeError(f"parallel must be a SemnavParallelEnv, got {parallel!r}")
        self.parallel = parallel
        self.agent = parallel.possible_agents[0] if agent is None else agent
        if self.agent not in parallel.possible_agents:
            raise KeyError(f"unknown agent {self.agent!r} (agents: {parallel.possible_agents})")
        self.others = _as_policy(others)
        self.observation_space = parallel.observation_space(self.agent)
        self.action_space = parallel.action_space(self.agent)
        self.render_mode = parallel.render_mode
        self._obs: dict[str, np.ndarray] = {}

    @property
    def world_view(self) -> Any:
        """The parallel env's read-only world view."""
        return self.parallel.world_view

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the parallel env (``seed`` makes it reproducible bit for bit) and the others'
        policy; the learning agent's observation and infos."""
        super().reset(seed=seed)
        obs, infos = self.parallel.reset(seed=seed, options=options)
        self.others.reset(self.parallel.world_view)
        self._obs = obs
        return obs[self.agent].copy(), infos[self.agent]

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step all agents: ``action`` for the learning one, the policy's for the others.

        Raises:
            RuntimeError: the learning agent's episode has ended (call ``reset``), or before
                the first ``reset``.
        """
        par = self.parallel
        if self.agent not in par.agents:
            raise RuntimeError(f"agent {self.agent!r} is not live; call reset() first")
        live = par.agents
        others = {a: self._obs[a] for a in live if a != self.agent}
        actions: dict[str, Any] = {}
        if others:
            proposed, _ = self.others.predict(others, par.world_view)
            actions = {a: proposed[a] for a in others}
        actions[self.agent] = action
        obs, rewards, terms, truncs, infos = par.step(actions)
        self._obs = obs
        a = self.agent
        return obs[a].copy(), float(rewards[a]), bool(terms[a]), bool(truncs[a]), infos[a]

    def render(self) -> np.ndarray | None:
        """The parallel env's frame (``rgb_array``), window (``human``) or None."""
        return self.parallel.render()

    def close(self) -> None:
        self.parallel.close()
