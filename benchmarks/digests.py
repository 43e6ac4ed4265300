"""Behaviour digests: one hash per env trajectory and per MPC closed loop, to prove a refactor
changed nothing.

``python benchmarks/digests.py`` prints a JSON object ``{case: sha256}``:

* ``env/<scenario>``: the env stepped with seeded random actions (every observation, reward,
  termination and the robots' poses, byte for byte);
* ``mpc/<scenario>/<configuration>``: the semantic MPC in closed loop (every action it applied and
  every pose), for the paper's scenarios and one generated layout per family (``--families``);
* ``env/moving`` and ``mpc/moving/<configuration>``: the same with moving obstacles (a cart
  looping through scenario 1's first hall; a cart coming head-on down a warehouse corridor).

``--out PATH`` also writes the JSON there (default ``out/digests.json``); ``--against PATH``
compares with an earlier output and exits 1 naming every case that differs, or that either side
lacks. Typical use: run it on the old commit (a ``git worktree``), then on the new one, with
``--against``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import semnav_env
from semnav_bench.sweep import make_policy

SCENARIOS = ("scenario1", "scenario2", "scenario3", "scenario4")
CONFIGURATIONS = ("dynamic", "always")
FAMILIES = ("office", "obstacles", "ring", "queue")


class _Hash:
    def __init__(self) -> None:
        self._h = hashlib.sha256()

    def add(self, value: Any) -> None:
        if isinstance(value, dict):
            for key in sorted(value):
                self._h.update(str(key).encode())
                self.add(value[key])
        elif isinstance(value, (list, tuple)):
            for item in value:
                self.add(item)
        elif isinstance(value, np.ndarray):
            self._h.update(np.ascontiguousarray(value, dtype=np.float64).tobytes())
        elif isinstance(value, (bool, int, float, np.floating, np.integer)):
            self._h.update(np.float64(value).tobytes())
        elif value is None:
            self._h.update(b"\0")
        else:
            self._h.update(str(value).encode())

    def hex(self) -> str:
        return self._h.hexdigest()


def _poses(env: Any) -> dict[str, np.ndarray]:
    view = env.world_view
    return view.states()


BOX = ((-0.25, -0.25), (0.25, -0.25), (0.25, 0.25), (-0.25, 0.25))


def _with_cart(env: Any, scenario: str) -> Any:
    """The moving-obstacle cases: a cart added before reset (tests/test_moving_obstacles.py)."""
    if scenario == "scenario1":
        env.add_moving_obstacle(
            "cart", BOX, [(4.0, 1.0), (8.0, 1.0)], 0.8, areas=["H_0_0"], motion="loop"
        )
    else:
        env.add_moving_obstacle(
            "cart", BOX, [(9.4, 6.5), (9.4, 2.5)], 0.3, areas=["X_1_0", "V_1_0"]
        )
    return env


def _corridor_scenario(scratch: Path) -> str:
    """One robot up the warehouse's corridor V_1_0 (the head-on cart's scenario)."""
    from semnav_env.semantics import maps_dir

    path = scratch / "moving.toml"
    route = '["H_0_0", "X_1_0", "V_1_0", "X_1_1"]'
    path.write_text(
        f'name = "moving"\nmap = "{(maps_dir() / "warehouse.ttl").as_posix()}"\n'
        f'max_cycles = 120\n[[agents]]\nname = "robot_0"\nroute = {route}\n',
        encoding="utf-8",
    )
    return str(path)


def env_digest(scenario: str, *, steps: int, seed: int = 0, moving: bool = False) -> str:
    env = semnav_env.parallel_env(scenario)
    if moving:
        _with_cart(env, "scenario1")
    h = _Hash()
    try:
        observations, _ = env.reset(seed=seed)
        h.add(observations)
        rng = np.random.default_rng(seed)
        for _ in range(steps):
            if not env.agents:
                break
            actions = {}
            for agent in env.agents:
                space = env.action_space(agent)
                actions[agent] = rng.uniform(space.low, space.high).astype(space.dtype)
            observations, rewards, terminations, truncations, _ = env.step(actions)
            h.add([observations, rewards, terminations, truncations, _poses(env)])
    finally:
        env.close()
    return h.hex()


def mpc_digest(
    scenario: str, configuration: str, *, steps: int, seed: int = 0, moving: bool = False
) -> str:
    env = semnav_env.parallel_env(scenario)
    if moving:
        _with_cart(env, scenario)
    policy = make_policy(configuration)
    h = _Hash()
    try:
        observations, _ = env.reset(seed=seed)
        view = env.world_view
        policy.reset(view)
        for _ in range(steps):
            if not env.agents:
                break
            live = {a: observations[a] for a in env.agents}
            actions, _telemetry = policy.predict(live, view)
            observations, _, _, _, _ = env.step(actions)
            h.add([actions, _poses(env)])
    finally:
        env.close()
    return h.hex()


def digests(
    *, families: Iterable[str], env_steps: int, mpc_steps: int, scratch: Path
) -> dict[str, str]:
    from semnav_env.semantics import layouts

    out: dict[str, str] = {}
    for scenario in SCENARIOS:
        out[f"env/{scenario}"] = env_digest(scenario, steps=env_steps)
    out["env/moving"] = env_digest("scenario1", steps=env_steps, moving=True)
    corridor = _corridor_scenario(scratch)
    for configuration in CONFIGURATIONS:
        out[f"mpc/moving/{configuration}"] = mpc_digest(
            corridor, configuration, steps=mpc_steps, moving=True
        )
    cases = [(s, s) for s in SCENARIOS]
    for family in families:
        toml = layouts.write_layout(layouts.generate_layout(family, 0), scratch / family)
        cases.append((f"{family}0", str(toml)))
    for label, scenario in cases:
        for configuration in CONFIGURATIONS:
            out[f"mpc/{label}/{configuration}"] = mpc_digest(
                scenario, configuration, steps=mpc_steps
            )
            print(f"  {label}/{configuration}", file=sys.stderr, flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--families", nargs="*", default=list(FAMILIES))
    parser.add_argument("--env-steps", type=int, default=200)
    parser.add_argument("--mpc-steps", type=int, default=60)
    parser.add_argument("--out", type=Path, default=Path("out/digests.json"))
    parser.add_argument("--against", type=Path, help="an earlier output to compare with")
    args = parser.parse_args(argv)
    if args.against is not None and not args.against.is_file():
        parser.error(f"--against {args.against}: no such file")
    with tempfile.TemporaryDirectory() as scratch:
        result = digests(
            families=args.families,
            env_steps=args.env_steps,
            mpc_steps=args.mpc_steps,
            scratch=Path(scratch),
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    print(json.dumps(result, indent=1, sort_keys=True))
    if args.against is None:
        return 0
    before = json.loads(args.against.read_text())
    cases = before.keys() | result.keys()
    missing = sorted(k for k in cases if k not in result or k not in before)
    differ = sorted(k for k in cases if k not in missing and before[k] != result[k])
    for key in differ:
        print(f"DIFFERS {key}: {before[key]} -> {result[key]}", file=sys.stderr)
    for key in missing:
        print(f"NOT IN BOTH {key}", file=sys.stderr)
    print(
        f"{len(cases) - len(differ) - len(missing)} of {len(cases)} cases identical, "
        f"{len(differ)} differ, {len(missing)} run on one side only",
        file=sys.stderr,
    )
    differ += missing
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
