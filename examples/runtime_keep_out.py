"""Run-time semantics: add a keep-out virtual boundary during an episode (issue 7, part 1).

Scenario 1 runs twice with the semantic MPC (dynamic coordination): once as is, once with a
keep-out zone (an ``sn:VirtualBoundary`` polygon over the west part of corridor ``V_1_0``, on
robot_0's route) added to the graph at step ``--edit-step``. Nothing is restarted: at its next
step the MPC sees the new graph version, reconfigures, and Algorithm 1 hands the zone to every
agent whose semantic horizon covers ``V_1_0`` as one more separating-hyperplane constraint, so
robot_0 keeps to the corridor's east side. Virtual boundaries are not physical: the zone
is a rule, not a wall. Writes ``out/pictures/runtime_keep_out_before.png`` and
``..._after.png`` (``--out DIR`` elsewhere; ``--update-committed`` refreshes the README's copies
in ``maps/pictures``)::

    python examples/runtime_keep_out.py
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import semnav_env
from controllers import MPCConfig, SemanticMPC
from semnav_bench.outputs import OUT, add_update_flag, choose_output
from semnav_bench.rollout import run_episode
from semnav_env.plot import save_map_png
from semnav_env.semantics import BoundaryKind

PICTURES = Path(__file__).resolve().parents[1] / "maps" / "pictures"
AREA = "V_1_0"  # x 9..11 m, y 2..7 m
ZONE = [(9.0, 3.0), (9.8, 3.0), (9.8, 6.0), (9.0, 6.0)]


def _run(edit_step: int | None, max_cycles: int, seed: int, config: MPCConfig) -> dict[str, Any]:
    env = semnav_env.parallel_env("scenario1", max_cycles=max_cycles)
    mpc = SemanticMPC(coordination="dynamic", config=config)
    out: dict[str, Any] = {"config_after_edit_s": None, "min_x_beside_zone": None}

    def on_step(step: int, tel: dict) -> None:
        view = env.world_view
        if edit_step is not None and step == edit_step + 1:
            out["config_after_edit_s"] = tel["config_time_s"]
        if "robot_0" in view.agents:
            x, y = view.state("robot_0")[:2]
            if ZONE[0][1] <= y <= ZONE[2][1]:  # beside the zone: how far west did it go?
                old = out["min_x_beside_zone"]
                out["min_x_beside_zone"] = float(x) if old is None else min(old, float(x))
            if "keep_out" in mpc.setup("robot_0").piece_sources:
                out.setdefault("first_step_in_mpc_constraints", step)
        if step == edit_step:
            env.add_boundary("keep_out", BoundaryKind.VIRTUAL, ZONE, areas=[AREA], closed=True)

    record = run_episode(
        env, mpc, seed=seed, scenario="scenario1", configuration="dynamic", on_step=on_step
    )
    out.update(
        world=env.world_view.world,
        trajectories={a: np.asarray(p) for a, p in record.trajectories.items()},
        completion_step=dict(record.completion_step),
        collisions=len(record.collisions),
    )
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run before/after, write the two pictures, return their figures.

    Example:
        >>> data = main()  # doctest: +SKIP
        >>> data["after"]["min_x_beside_zone"] > 9.8  # doctest: +SKIP
        True
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--edit-step", type=int, default=3)
    p.add_argument("--max-cycles", type=int, default=250)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", type=Path, default=None, help="folder for the two pictures (default: out/pictures)"
    )
    add_update_flag(p, "pictures (maps/pictures, shown in the README)")
    args = p.parse_args(argv)
    args.out = choose_output(
        args.out,
        default=OUT / "pictures",
        committed=PICTURES,
        update_committed=args.update_committed,
    )
    config = MPCConfig()
    routes = semnav_env.parallel_env("scenario1").scenario.routes
    data: dict[str, Any] = {}
    for label, edit in (("before", None), ("after", args.edit_step)):
        run = _run(edit, args.max_cycles, args.seed, config)
        title = (
            "scenario 1, no edit"
            if edit is None
            else f"scenario 1, keep-out zone in {AREA} added at step {edit}"
        )
        save_map_png(
            run.pop("world"),
            args.out / f"runtime_keep_out_{label}.png",
            routes=routes,
            trajectories=run.pop("trajectories"),
            title=title,
        )
        data[label] = run
        print(label, run)
    return data


if __name__ == "__main__":
    main()
