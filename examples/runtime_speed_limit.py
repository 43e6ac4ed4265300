"""Run-time semantics: lower an area's speed limit during an episode (issue 7, part 1).

Scenario 1 runs twice with the semantic MPC (dynamic coordination): once as is, once with the
speed limit of corridor ``V_1_0`` (on robot_0's route) set to 0.3 m/s by a graph edit at step
``--edit-step``. Nothing is restarted: the env caps ``v`` in that area from the next step on and
the MPC, seeing the new graph version, reconfigures at its next step and reads the limit into its
speed bound (``AgentSetup.horizon_speed``). Writes ``out/pictures/runtime_speed_limit_before.png``
and ``..._after.png`` (trajectories over the map; ``--out DIR`` elsewhere,
``--update-committed`` refreshes the README's copies in ``maps/pictures``) and returns the
figures::

    python examples/runtime_speed_limit.py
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

PICTURES = Path(__file__).resolve().parents[1] / "maps" / "pictures"
AREA, LIMIT = "V_1_0", 0.3


def _run(edit_step: int | None, max_cycles: int, seed: int, config: MPCConfig) -> dict[str, Any]:
    env = semnav_env.parallel_env("scenario1", max_cycles=max_cycles)
    mpc = SemanticMPC(coordination="dynamic", config=config)
    out: dict[str, Any] = {"speeds_in_area": [], "config_after_edit_s": None}

    def on_step(step: int, tel: dict) -> None:
        view = env.world_view
        if edit_step is not None and step == edit_step + 1:
            out["config_after_edit_s"] = tel["config_time_s"]  # the step right after the edit
            if "robot_0" in view.agents:
                out["mpc_horizon_speed"] = mpc.setup("robot_0").horizon_speed
        if "robot_0" in view.agents and view.area("robot_0") == AREA:
            out["speeds_in_area"].append(float(view.state("robot_0")[3]))
        if step == edit_step:
            env.set_area_label(AREA, speed_limit_mps=LIMIT)  # the run-time edit

    record = run_episode(
        env, mpc, seed=seed, scenario="scenario1", configuration="dynamic", on_step=on_step
    )
    out.update(
        world=env.world_view.world,
        trajectories={a: np.asarray(p) for a, p in record.trajectories.items()},
        completion_step=dict(record.completion_step),
        collisions=len(record.collisions),
        # From the second step in the area on: the env caps v by the area at the start of a step.
        max_speed_in_area=max(out["speeds_in_area"][1:], default=None),
    )
    return out


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run before/after, write the two pictures, return their figures.

    Example:
        >>> data = main(["--max-cycles", "200"])  # doctest: +SKIP
        >>> data["after"]["max_speed_in_area"] <= 0.3 + 1e-9  # doctest: +SKIP
        True
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--edit-step", type=int, default=5)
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
    env = semnav_env.parallel_env("scenario1")
    routes = env.scenario.routes
    data: dict[str, Any] = {}
    for label, edit in (("before", None), ("after", args.edit_step)):
        run = _run(edit, args.max_cycles, args.seed, config)
        title = (
            "scenario 1, no edit"
            if edit is None
            else f"scenario 1, {AREA} speed limit {LIMIT} m/s from step {edit}"
        )
        save_map_png(
            run.pop("world"),
            args.out / f"runtime_speed_limit_{label}.png",
            routes=routes,
            trajectories=run.pop("trajectories"),
            title=title,
        )
        run.pop("speeds_in_area")
        data[label] = run
        print(label, {k: v for k, v in run.items()})
    return data


if __name__ == "__main__":
    main()
