"""Plug in your own policy: a pure-pursuit heuristic driven only by the observation vectors.

Any object with ``reset(view)`` and ``predict(observations, view) -> (actions, telemetry)`` runs
through the same loop (and ``semnav bench``) as the semantic MPC.

    python examples/custom_policy.py --scenario scenario1
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence

import numpy as np

import semnav_env
from semnav_bench.metrics import summarise_episode
from semnav_bench.rollout import run_episode


class PurePursuit:
    """Steer at the midpoint of the active interface (given in the agent's frame), slow in turns.

    It knows nothing of walls or other agents: a baseline for what the MPC's constraints buy.
    """

    def __init__(self, cruise_mps: float = 0.7, gain: float = 1.5) -> None:
        self.cruise_mps = cruise_mps
        self.gain = gain
        self._layout = None
        self._robot = None

    def reset(self, view) -> None:
        self._robot = view.robot
        self._layout = view.observation_layout  # names the slices of the observation vector

    def predict(self, observations: Mapping[str, np.ndarray], view):
        actions = {}
        for agent, obs in observations.items():
            parts = self._layout.split(obs)
            mid = parts["active_interface"].reshape(2, 2).mean(axis=0)  # agent frame: x ahead
            bearing = float(np.arctan2(mid[1], mid[0]))
            v = float(parts["own_state"][4])
            target_v = self.cruise_mps * max(0.0, np.cos(bearing))
            a = np.clip(2.0 * (target_v - v), self._robot.a_min_mps2, self._robot.a_max_mps2)
            omega = np.clip(
                self.gain * bearing, self._robot.omega_min_radps, self._robot.omega_max_radps
            )
            actions[agent] = np.array([a, omega], dtype=np.float32)
        return actions, {}


def main(argv: Sequence[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="scenario1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-cycles", type=int, default=None)
    args = parser.parse_args(argv)
    env = semnav_env.parallel_env(args.scenario, max_cycles=args.max_cycles)
    record = run_episode(
        env, PurePursuit(), seed=args.seed, scenario=args.scenario, configuration="pure-pursuit"
    )
    summary = summarise_episode(record)
    for key, value in summary.items():
        print(f"{key:>28}: {value}")
    return summary


if __name__ == "__main__":
    main()
