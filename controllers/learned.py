"""Learned coordination ("with whom to coordinate", after Serra-Gómez et al. 2020).

A small network shared by all pairs of agents looks at each pair's features and says whether the
two should be in one coordinating set (one joint MPC, sharing plans); the pairs it accepts are
closed transitively into a partition (the same closure as Algorithm 2). Because the decision is
per pair with shared weights, the strategy runs on any fleet size.

Pair features (:data:`PAIR_FEATURES`, symmetric in the two agents, scaled to O(1)):

=====================  ======================================================================
``valid``              1 for a real pair (0 marks padding in training)
``distance``           centre distance / 10 m
``closing_speed``      -d|p_i - p_j|/dt / 2 m/s (positive when approaching)
``time_to_cpa``        time to the closest point of approach at constant velocity / 20 s
                       (1 when not approaching)
``distance_at_cpa``    predicted distance at that point / 10 m
``overlap_1``          route windows ``P[m .. m+1]`` share an area (Algorithm 2, N_hA = 1)
``overlap_2``          route windows ``P[m .. m+2]`` share an area
``t_shared_min/max``   for each agent: distance to the first area both look-ahead windows
                       (``P[m .. m+3]``) share, over v_max, / 20 s (1: none); min and max
``t_shared_gap``       \\|difference\\| of the two (do they arrive at the same time?)
``speed_min/max``      the two speeds / v_max
``heading_cos``        cos of the heading difference (-1 head-on)
``coordinated``        1 if the pair was in one set at the previous step (hysteresis)
=====================  ======================================================================

The network is a PPO policy trained with the semantic MPC in the loop
(``python -m training.coordination``); its policy head is exported to
``controllers/models/coordination.npz`` and evaluated here in NumPy, so the strategy costs
microseconds per step and needs no torch.

Importing :mod:`controllers` imports this module, which registers ``learned`` (cheap: the weights
are read at the first :func:`make_learned`).

Example:
    >>> from controllers.coordination import make_strategy
    >>> strat = make_strategy("learned")
    >>> strat.name, strat.per_step
    ('learned', True)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from controllers.coordination import Partition, closure, register_strategy
from semnav_env.api import WorldView

MODEL_DIR = Path(__file__).with_name("models")
DEFAULT_WEIGHTS = MODEL_DIR / "coordination.npz"

PAIR_FEATURES = (
    "valid",
    "distance",
    "closing_speed",
    "time_to_cpa",
    "distance_at_cpa",
    "overlap_1",
    "overlap_2",
    "t_shared_min",
    "t_shared_max",
    "t_shared_gap",
    "speed_min",
    "speed_max",
    "heading_cos",
    "coordinated",
)
N_FEATURES = len(PAIR_FEATURES)

_DIST_SCALE_M = 10.0
_SPEED_SCALE_MPS = 2.0
_TIME_SCALE_S = 20.0
_LOOKAHEAD_AREAS = 3


def agent_pairs(agents: Sequence[str]) -> list[tuple[str, str]]:
    """All unordered pairs of ``agents``, in sorted order.

    Example:
        >>> agent_pairs(["b", "a", "c"])
        [('a', 'b'), ('a', 'c'), ('b', 'c')]
    """
    names = sorted(agents)
    return [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]


class _AreaDistance:
    """Point-to-area distances for one world snapshot (rebuilt when the graph changes)."""

    def __init__(self, world: Any) -> None:
        import shapely

        self.version = int(getattr(world, "version", 0))
        self._polys = {name: shapely.Polygon(a.polygon) for name, a in world.areas.items()}
        self._shapely = shapely

    def __call__(self, xy: np.ndarray, area: str) -> float:
        return float(self._polys[area].distance(self._shapely.Point(float(xy[0]), float(xy[1]))))


class PairFeatures:
    """Computes :data:`PAIR_FEATURES` for every pair of active agents from a world view.

    Example:
        >>> import semnav_env
        >>> env = semnav_env.parallel_env("scenario3")
        >>> _ = env.reset(seed=0)
        >>> pairs, x = PairFeatures()(env.world_view, coordinated=set())
        >>> len(pairs), x.shape
        (6, (6, 14))
    """

    def __init__(self) -> None:
        self._areas: _AreaDistance | None = None

    def __call__(
        self, view: WorldView, *, coordinated: set[tuple[str, str]]
    ) -> tuple[list[tuple[str, str]], np.ndarray]:
        world = view.world
        if self._areas is None or self._areas.version != int(getattr(world, "version", 0)):
            self._areas = _AreaDistance(world)
        robot = getattr(view, "robot", None)
        v_max = float(getattr(robot, "v_max_mps", 1.0))
        pairs = agent_pairs(view.agents)
        states = view.states()
        routes = {a: tuple(view.route(a)) for a in view.agents}
        modes = {a: int(view.mode(a)) for a in view.agents}
        x = np.zeros((len(pairs), N_FEATURES), dtype=np.float32)
        for k, (a, b) in enumerate(pairs):
            x[k] = self._pair(a, b, states, routes, modes, v_max, (a, b) in coordinated)
        return pairs, x

    def _pair(
        self,
        a: str,
        b: str,
        states: Mapping[str, np.ndarray],
        routes: Mapping[str, tuple[str, ...]],
        modes: Mapping[str, int],
        v_max: float,
        coordinated: bool,
    ) -> np.ndarray:
        sa, sb = np.asarray(states[a], float), np.asarray(states[b], float)
        dp = sb[:2] - sa[:2]
        va = sa[3] * np.array([math.cos(sa[2]), math.sin(sa[2])])
        vb = sb[3] * np.array([math.cos(sb[2]), math.sin(sb[2])])
        dv = vb - va
        d = float(np.hypot(*dp))
        closing = -float(dp @ dv) / max(d, 1e-6)
        dv2 = float(dv @ dv)
        t_cpa = -float(dp @ dv) / dv2 if dv2 > 1e-9 else -1.0
        if t_cpa > 0:
            d_cpa = float(np.hypot(*(dp + t_cpa * dv)))
            t_feat = min(t_cpa / _TIME_SCALE_S, 1.0)
        else:
            d_cpa, t_feat = d, 1.0
        ra, rb = routes[a], routes[b]
        ma, mb = modes[a], modes[b]

        def window(route: tuple[str, ...], m: int, h: int) -> set[str]:
            return set(route[m : m + h + 1])

        ov1 = bool(window(ra, ma, 1) & window(rb, mb, 1))
        ov2 = bool(window(ra, ma, 2) & window(rb, mb, 2))
        ahead_b = window(rb, mb, _LOOKAHEAD_AREAS)
        ahead_a = window(ra, ma, _LOOKAHEAD_AREAS)
        ta = self._time_to_shared(sa[:2], ra[ma : ma + _LOOKAHEAD_AREAS + 1], ahead_b, v_max)
        tb = self._time_to_shared(sb[:2], rb[mb : mb + _LOOKAHEAD_AREAS + 1], ahead_a, v_max)
        t_min, t_max = min(ta, tb), max(ta, tb)
        gap = abs(ta - tb) if max(ta, tb) < 1.0 else 1.0
        sp = sorted((sa[3] / v_max, sb[3] / v_max))
        return np.array(
            [
                1.0,
                min(d / _DIST_SCALE_M, 3.0),
                float(np.clip(closing / _SPEED_SCALE_MPS, -1.0, 1.0)),
                t_feat,
                min(d_cpa / _DIST_SCALE_M, 3.0),
                float(ov1),
                float(ov2),
                t_min,
                t_max,
                gap,
                sp[0],
                sp[1],
                math.cos(sa[2] - sb[2]),
                float(coordinated),
            ],
            dtype=np.float32,
        )

    def _time_to_shared(
        self, xy: np.ndarray, ahead: Sequence[str], other: set[str], v_max: float
    ) -> float:
        assert self._areas is not None
        for j, area in enumerate(ahead):
            if area in other:
                dist = 0.0 if j == 0 else self._areas(xy, area)
                return min(dist / max(v_max, 1e-6) / _TIME_SCALE_S, 1.0)
        return 1.0


class PairNetwork:
    """The exported policy head: tanh MLP, pair features -> logits (no, yes).

    Args:
        weights: arrays ``W0, b0, W1, b1, ..., Wout, bout`` (``W`` as ``(out, in)``, torch's
            layout) and ``feature_names``.

    Example:
        >>> rng = np.random.default_rng(0)
        >>> net = PairNetwork({"W0": rng.normal(size=(4, N_FEATURES)), "b0": np.zeros(4),
        ...                    "Wout": rng.normal(size=(2, 4)), "bout": np.zeros(2)})
        >>> net.logits(np.zeros((3, N_FEATURES))).shape
        (3, 2)
    """

    def __init__(self, weights: Mapping[str, np.ndarray]) -> None:
        names = weights.get("feature_names")
        if names is not None and tuple(str(n) for n in names) != PAIR_FEATURES:
            raise ValueError(
                f"coordination weights were trained on features {tuple(names)}, "
                f"this code computes {PAIR_FEATURES}: retrain (python -m "
                "training.coordination)"
            )
        self.hidden: list[tuple[np.ndarray, np.ndarray]] = []
        k = 0
        while f"W{k}" in weights:
            self.hidden.append(
                (np.asarray(weights[f"W{k}"], float), np.asarray(weights[f"b{k}"], float))
            )
            k += 1
        self.out = (np.asarray(weights["Wout"], float), np.asarray(weights["bout"], float))

    def logits(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, float)
        for w, b in self.hidden:
            h = np.tanh(h @ w.T + b)
        w, b = self.out
        return h @ w.T + b

    @classmethod
    def load(cls, path: str | Path) -> PairNetwork:
        with np.load(path, allow_pickle=False) as data:
            return cls({k: data[k] for k in data.files})


class LearnedCoordination:
    """The ``learned`` strategy: a shared pair network decides who coordinates.

    Per step (``per_step = True``, the MPC re-evaluates it every control step): features of
    every pair of active agents -> the network's greedy choice (coordinate iff
    ``logit_yes - logit_no > 0``) -> transitive closure -> a partition of ``view.agents``.
    Deterministic: no sampling; the only state is the previous step's pairs (a feature),
    cleared when a new episode starts (``view.step_count`` goes back).

    Args:
        weights: path of the ``.npz`` policy head (default: the shipped model) or a
            :class:`PairNetwork`.

    Example:
        >>> import semnav_env
        >>> env = semnav_env.parallel_env("scenario4")
        >>> _ = env.reset(seed=0)
        >>> sets = LearnedCoordination()(env.world_view)
        >>> sorted(a for s in sets for a in s) == sorted(env.agents)
        True
    """

    name, per_step, shares_grants = "learned", True, True

    def __init__(self, weights: str | Path | PairNetwork | None = None) -> None:
        if isinstance(weights, PairNetwork):
            self.network = weights
        else:
            path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
            if not path.exists():
                raise FileNotFoundError(
                    f"{path}: no trained coordination model; train one with "
                    "`python -m training.coordination`"
                )
            self.network = PairNetwork.load(path)
        self.features = PairFeatures()
        self._coordinated: set[tuple[str, str]] = set()
        self._last_step = -1

    def decide(self, view: WorldView) -> tuple[list[tuple[str, str]], np.ndarray, np.ndarray]:
        """Pairs, their features and the network's ``yes - no`` logit margins (for analysis)."""
        step = int(getattr(view, "step_count", self._last_step + 1))
        if step <= self._last_step:  # a new episode
            self._coordinated = set()
        self._last_step = step
        pairs, x = self.features(view, coordinated=self._coordinated)
        if not pairs:
            return pairs, x, np.zeros(0)
        z = self.network.logits(x)
        return pairs, x, z[:, 1] - z[:, 0]

    def __call__(self, view: WorldView) -> Partition:
        pairs, _x, margin = self.decide(view)
        chosen = [p for p, m in zip(pairs, margin, strict=True) if m > 0.0]
        partition = closure(tuple(view.agents), chosen)
        # Hysteresis feature: pairs that ended up in one set (closure included).
        self._coordinated = {p for p in pairs if any(p[0] in s and p[1] in s for s in partition)}
        return partition


def make_learned(weights: str | Path | None = None) -> LearnedCoordination:
    """Factory registered as ``learned`` (``make_strategy("learned", weights=...)``)."""
    return LearnedCoordination(weights)


register_strategy("learned", make_learned)
