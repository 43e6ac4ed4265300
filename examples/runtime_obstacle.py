"""Run-time semantics: add, move and remove an obstacle in the graph during an episode (issue 7).

Scenario 1 runs twice with the semantic MPC (dynamic coordination): once as is, once with a
crate (an ``sn:Obstacle`` of corridor ``V_1_0``, on robot_0's route) added at step ``--add``
on the corridor's east side, moved at step ``--move`` (before robot_0 gets there) to the west
side, and removed at step ``--remove`` after robot_0 has gone by. Each edit changes the
pymunk shapes at once and, at the next control step, the MPC's constraint set (it
reconfigures on the new graph version). Writes ``out/pictures/runtime_obstacle_before.png``
and ``..._after.png`` (the after picture shows the map while the moved crate stood, with the
whole trajectories; ``--out DIR`` elsewhere, ``--update-committed`` refreshes the README's
copies in ``maps/pictures``)::

    python examples/runtime_obstacle.py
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
EAST = [(10.3, 3.6), (11.0, 3.6), (11.0, 4.2), (10.3, 4.2)]
WEST = [(9.0, 3.6), (9.7, 3.6), (9.7, 4.2), (9.0, 4.2)]


def _run(edits: dict[int, str], max_cycles: int, seed: int, config: MPCConfig) -> dict[str, Any]:
    env = semnav_env.parallel_env("scenario1", max_cycles=max_cycles)
    mpc = SemanticMPC(coordination="dynamic", config=config)
    out: dict[str, Any] = {"edits": [], "world_with_crate": None}
    pending: list[dict[str, Any]] = []

    def on_step(step: int, tel: dict) -> None:
        view = env.world_view
        for e in pending:  # the control step right after an edit
            sources = mpc.setup("robot_0").piece_sources if "robot_0" in view.agents else []
            e.update(config_time_s=tel["config_time_s"], crate_in_mpc=("crate" in sources))
        pending.clear()
        what = edits.get(step)
        if what == "add":
            env.add_boundary("crate", BoundaryKind.OBSTACLE, EAST, areas=[AREA], closed=True)
        elif what == "move":
            env.move_boundary("crate", WEST)
        elif what == "remove":
            out["world_with_crate"] = view.world
            env.remove_boundary("crate")
        if what is not None:
            e = {"step": step, "edit": what, "crate_in_physics": "crate" in env.physics._static}
            out["edits"].append(e)
            pending.append(e)

    record = run_episode(
        env, mpc, seed=seed, scenario="scenario1", configuration="dynamic", on_step=on_step
    )
    out.update(
        world=out.pop("world_with_crate") or env.world_view.world,
        trajectories={a: np.asarray(p) for a, p in record.trajectories.items()},
        completion_step=dict(record.completion_step),
        collisions=len(record.collisions),
    )
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run before/after, write the two pictures, return their figures.

    Example:
        >>> data = main()  # doctest: +SKIP
        >>> [e["crate_in_mpc"] for e in data["after"]["edits"]]  # doctest: +SKIP
        [True, True, False]
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--add", type=int, default=3)
    p.add_argument("--move", type=int, default=8)
    p.add_argument("--remove", type=int, default=60)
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
    edits = {args.add: "add", args.move: "move", args.remove: "remove"}
    data: dict[str, Any] = {}
    for label, plan in (("before", {}), ("after", edits)):
        run = _run(plan, args.max_cycles, args.seed, config)
        title = (
            "scenario 1, no edit"
            if not plan
            else f"scenario 1, crate added (step {args.add}), moved ({args.move}), "
            f"removed ({args.remove})"
        )
        save_map_png(
            run.pop("world"),
            args.out / f"runtime_obstacle_{label}.png",
            routes=routes,
            trajectories=run.pop("trajectories"),
            title=title,
        )
        data[label] = run
        print(label, run)
    return data


if __name__ == "__main__":
    main()
