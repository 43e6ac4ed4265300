"""semnav: PettingZoo multi-robot navigation over semantic graph (RDF) world models.

Factories (PettingZoo style): :func:`parallel_env` (the native ``ParallelEnv``), :func:`env`
(AEC, through PettingZoo's conversion, with its order-enforcing wrappers) and :func:`raw_env`
(AEC without wrappers). Options are the keyword-only fields of :class:`EnvConfig`.

Example:
    >>> import numpy as np, semnav_env
    >>> env = semnav_env.parallel_env("scenario3", max_cycles=50)
    >>> obs, infos = env.reset(seed=1)
    >>> sorted(obs) == sorted(env.agents)
    True
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pettingzoo import AECEnv
from pettingzoo.utils import conversions, wrappers

from semnav_env.env import ENV_OPTIONS, EnvConfig, SemnavParallelEnv
from semnav_env.observations import ObservationConfig, ObservationLayout
from semnav_env.rewards import RewardWeights
from semnav_env.robot import RobotParams, Timing
from semnav_env.semantics.model import Scenario
from semnav_env.single_agent import Brake, SingleAgentEnv
from semnav_env.world_view import WorldView

__version__ = "0.1.0"  # the package version (pyproject reads it here); see CHANGELOG.md

_DEFAULT = EnvConfig()


def parallel_env(
    scenario: str | Path | Scenario = "scenario1",
    *,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    collision_mode: Literal["record", "terminate"] = "record",
    physics_substeps: int = _DEFAULT.physics_substeps,
    observation: ObservationConfig | None = None,
    reward_weights: RewardWeights | None = None,
    robot: RobotParams | None = None,
    start_heading_noise_rad: float = _DEFAULT.start_heading_noise_rad,
    start_clearance_m: float = _DEFAULT.start_clearance_m,
    start_max_tries: int = _DEFAULT.start_max_tries,
    render_size_px: int = _DEFAULT.render_size_px,
) -> SemnavParallelEnv:
    """The semnav ``ParallelEnv`` for a scenario.

    Args:
        scenario: A built-in name (``"scenario1"`` .. ``"scenario4"``), a scenario file, or a
            loaded ``Scenario``.
        render_mode: None, ``"human"`` or ``"rgb_array"``.
        max_cycles: Truncation in control steps (None: the scenario's).
        collision_mode: ``"record"`` or ``"terminate"`` (an agent's episode ends on contact).
        physics_substeps: pymunk substeps per 0.25 s control period.
        observation: Observation settings (rays, neighbours).
        reward_weights: Weights of the reward terms.
        robot: Robot limits (Table I by default).
        start_heading_noise_rad: Heading perturbation at reset (uniform, +-).
        start_clearance_m: Extra clearance of start poses.
        start_max_tries: Rejection-sampling draws per agent.
        render_size_px: Frame width in pixels.

    Raises:
        ValueError: an invalid option, or an unknown scenario name (``ScenarioError``).

    Example:
        >>> import semnav_env
        >>> env = semnav_env.parallel_env("scenario2", collision_mode="terminate")
        >>> env.possible_agents
        ['robot_0', 'robot_1']
    """
    config = EnvConfig(
        render_mode=render_mode,
        max_cycles=max_cycles,
        collision_mode=collision_mode,
        physics_substeps=physics_substeps,
        observation=observation if observation is not None else ObservationConfig(),
        reward_weights=reward_weights if reward_weights is not None else RewardWeights(),
        robot=robot if robot is not None else RobotParams(),
        start_heading_noise_rad=start_heading_noise_rad,
        start_clearance_m=start_clearance_m,
        start_max_tries=start_max_tries,
        render_size_px=render_size_px,
    )
    return SemnavParallelEnv(scenario, config)


def raw_env(scenario: str | Path | Scenario = "scenario1", **options: Any) -> AECEnv:
    """The AEC env through PettingZoo's ``parallel_to_aec_wrapper`` (no order enforcing).

    ``options`` are :func:`parallel_env`'s keyword options, which check them (a misspelled option
    is a ``TypeError`` there, never silently dropped).

    Example:
        >>> import semnav_env
        >>> aec = semnav_env.raw_env("scenario1", max_cycles=3)
        >>> aec.reset(seed=0); aec.agent_selection
        'robot_0'
    """
    return conversions.parallel_to_aec_wrapper(parallel_env(scenario, **options))


def env(scenario: str | Path | Scenario = "scenario1", **options: Any) -> AECEnv:
    """The AEC env with PettingZoo's order-enforcing wrapper.

    ``options`` as for :func:`parallel_env`. Out-of-bound finite actions are clipped, as in the
    parallel env (so no ``AssertOutOfBoundsWrapper``).

    Example:
        >>> import semnav_env
        >>> aec = semnav_env.env("scenario1", max_cycles=3)
        >>> aec.reset(seed=0); aec.num_agents
        2
    """
    return wrappers.OrderEnforcingWrapper(raw_env(scenario, **options))


def single_agent_env(
    scenario: str | Path | Scenario = "scenario1",
    *,
    agent: str | None = None,
    others: Any = None,
    **options: Any,
) -> SingleAgentEnv:
    """A Gymnasium env in which ``agent`` learns and the other agents follow ``others``.

    Args:
        scenario: As for :func:`parallel_env`.
        agent: The learning agent (None: the first of ``possible_agents``).
        others: The other agents' policy (``controllers.policy.Policy``), a callable
            ``observations -> actions``, or None for :class:`~semnav_env.single_agent.Brake`.
        **options: :func:`parallel_env`'s keyword options, checked there.

    Example:
        >>> import semnav_env
        >>> env = semnav_env.single_agent_env("scenario3", agent="robot_2", max_cycles=50)
        >>> env.agent, env.observation_space.shape
        ('robot_2', (49,))
    """
    return SingleAgentEnv(parallel_env(scenario, **options), agent=agent, others=others)


def _register() -> None:
    """Register ``semnav_v0`` in PettingZoo's registry where the installed version has one."""
    try:
        from pettingzoo import register
        from pettingzoo.env_registry.registration import parallel_registry
    except ImportError:  # older PettingZoo: no registry
        return
    if "semnav_v0" in parallel_registry:
        return
    register("parallel", "semnav_v0", entry_point="semnav_env:parallel_env")
    register("aec", "semnav_v0", entry_point="semnav_env:env")


_register()

__all__ = [
    "ENV_OPTIONS",
    "Brake",
    "EnvConfig",
    "ObservationConfig",
    "ObservationLayout",
    "RewardWeights",
    "RobotParams",
    "SemnavParallelEnv",
    "SingleAgentEnv",
    "Timing",
    "WorldView",
    "env",
    "parallel_env",
    "raw_env",
    "single_agent_env",
]
