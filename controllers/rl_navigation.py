"""End-to-end RL navigation: a parameter-shared PPO policy that drives every agent from its own
observation, run through the policy protocol (:class:`controllers.policy.SB3Policy`).

The network does not see the env's raw observation: :func:`nav_features` turns it into a
frame-invariant, scaled feature vector (world x, y and heading are dropped, so what is learned
on one route transfers to others; distances are scaled to O(1), because PPO's MLP does not
normalise its inputs). Training (``python -m training.navigation``) and inference use
the same function, so the shipped model needs no normalisation statistics beside it.

Example:
    >>> import semnav_env
    >>> from controllers.rl_navigation import make_rl_policy
    >>> from semnav_bench.rollout import run_episode
    >>> env = semnav_env.parallel_env("scenario1")
    >>> record = run_episode(env, make_rl_policy(), seed=0, scenario="scenario1",
    ...                      configuration="rl")  # doctest: +SKIP
    >>> record.completed  # doctest: +SKIP
    True
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from controllers.policy import SB3Policy
from semnav_env.observations import ObservationConfig, ObservationLayout

MODEL_DIR = Path(__file__).with_name("models")
DEFAULT_MODEL = MODEL_DIR / "rl_navigation.zip"

# Scales [m] and [m/s] that bring each observation part to O(1).
_POS_SCALE_M = 5.0
_TOGO_SCALE_M = 20.0
_NEIGH_POS_SCALE_M = 6.0
_NEIGH_VEL_SCALE_MPS = 2.0
_CLIP = 5.0


def feature_size(config: ObservationConfig | None = None) -> int:
    """Length of :func:`nav_features`' output for an observation configuration.

    Example:
        >>> feature_size()
        47
    """
    cfg = config or ObservationConfig()
    # v, v_cap | areas left, distance to go | active (4) + midpoint polar (3) | next (5)
    # | rays | neighbours
    return 2 + 2 + 7 + 5 + cfg.n_rays + 5 * cfg.n_neighbours


def feature_space(config: ObservationConfig | None = None) -> spaces.Box:
    """The Box of :func:`nav_features` (what the PPO model was trained on)."""
    n = feature_size(config)
    return spaces.Box(low=-_CLIP, high=_CLIP, shape=(n,), dtype=np.float32)


def nav_features(obs: np.ndarray, config: ObservationConfig | None = None) -> np.ndarray:
    """Scaled, frame-invariant features of one observation or a batch ``(n, obs_size)``.

    An all-zero observation (SuperSuit's ``black_death`` for a finished agent) maps to all
    zeros apart from the bearing term, which stays finite.

    Example:
        >>> from semnav_env.observations import ObservationLayout
        >>> obs = np.zeros(ObservationLayout(ObservationConfig()).size, np.float32)
        >>> nav_features(obs).shape
        (47,)
    """
    cfg = config or ObservationConfig()
    layout = ObservationLayout(cfg)
    x = np.asarray(obs, dtype=np.float64)
    single = x.ndim == 1
    x = x.reshape(-1, layout.size)
    sl = layout.slices
    own = x[:, sl["own_state"]]
    prog = x[:, sl["route_progress"]]
    act = x[:, sl["active_interface"]]
    nxt = x[:, sl["next_interface"]]
    rays = x[:, sl["ranges"]]
    nb = x[:, sl["neighbours"]].reshape(len(x), cfg.n_neighbours, 5)
    mid = 0.5 * (act[:, 0:2] + act[:, 2:4])
    dist = np.hypot(mid[:, 0], mid[:, 1])
    bearing = np.arctan2(mid[:, 1], mid[:, 0])
    parts = [
        own[:, 4:6],  # v, v_cap (already in [0, 1] m/s)
        prog[:, 1:2] / 5.0,  # areas left
        prog[:, 2:3] / _TOGO_SCALE_M,
        act / _POS_SCALE_M,
        # Polar form of the active interface's midpoint: the steering cue, made explicit.
        dist[:, None] / _POS_SCALE_M,
        np.cos(bearing)[:, None],
        np.sin(bearing)[:, None],
        np.concatenate((nxt[:, :4] / _POS_SCALE_M, nxt[:, 4:5]), axis=1),
        rays / cfg.ray_range_m,
        np.concatenate(
            (nb[..., 0:2] / _NEIGH_POS_SCALE_M, nb[..., 2:4] / _NEIGH_VEL_SCALE_MPS, nb[..., 4:5]),
            axis=-1,
        ).reshape(len(x), -1),
    ]
    out = np.clip(np.concatenate(parts, axis=1), -_CLIP, _CLIP).astype(np.float32)
    return out[0] if single else out


class _FeatureModel:
    """An SB3 model behind :func:`nav_features` (what :class:`SB3Policy` calls)."""

    def __init__(self, model: Any, config: ObservationConfig) -> None:
        self.model = model
        self.config = config

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, Any]:
        return self.model.predict(nav_features(obs, self.config), deterministic=deterministic)


class RLNavigationPolicy(SB3Policy):
    """The shipped PPO navigation model as a :class:`controllers.policy.Policy`.

    Deterministic by default (the mean action), so a seeded episode is reproducible. Its
    telemetry is empty: there is no solver, no coordinating set.

    Args:
        model: a loaded SB3 model trained on :func:`nav_features`.
        observation: the env's observation settings (the default layout unless changed).
        deterministic: mean action (True) or a sample.
    """

    def __init__(
        self,
        model: Any,
        *,
        observation: ObservationConfig | None = None,
        deterministic: bool = True,
    ) -> None:
        self.observation = observation or ObservationConfig()
        super().__init__(_FeatureModel(model, self.observation), deterministic=deterministic)


def load_model(path: str | Path | None = None) -> Any:
    """Load a PPO navigation model (default: ``controllers/models/rl_navigation.zip``)."""
    import torch
    from stable_baselines3 import PPO

    # One thread: the bench runs one episode per core.
    torch.set_num_threads(1)
    path = Path(path) if path is not None else DEFAULT_MODEL
    if not path.exists():
        raise FileNotFoundError(
            f"{path}: no trained navigation model; train one with `python -m training.navigation`"
        )
    return PPO.load(path, device="cpu")


def make_rl_policy(
    path: str | Path | None = None, *, deterministic: bool = True
) -> RLNavigationPolicy:
    """The RL navigation baseline as a Policy (the bench's ``rl`` configuration).

    Example:
        >>> policy = make_rl_policy()  # doctest: +SKIP
        >>> actions, telemetry = policy.predict(observations, env.world_view)  # doctest: +SKIP
    """
    return RLNavigationPolicy(load_model(path), deterministic=deterministic)
