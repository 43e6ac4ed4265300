"""The ``semnav`` command: run a scenario with the semantic MPC, draw maps, run the benchmark.

Examples::

    semnav run scenario3 --coordination dynamic          # metrics + out/scenario3_dynamic.png
    semnav run scenario4 --coordination always --video   # also an MP4 of the episode
    semnav run scenario3 --record episode.rrd             # a Rerun recording: rerun episode.rrd
    semnav draw scenario2 -o scenario2.png                # the map with the scenario's routes
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def _draw(args: argparse.Namespace) -> int:
    from semnav_env.plot import save_map_png
    from semnav_env.semantics import load_map, load_scenario

    if args.target.endswith(".ttl"):
        world, routes, title = load_map(args.target).world, (), Path(args.target).stem
    else:
        scenario = load_scenario(args.target)
        world, routes = load_map(scenario.map_path).world, scenario.routes
        title = f"{scenario.name}: {scenario.description}"
    out = save_map_png(world, args.output, routes=routes, title=_wrap(title))
    print(f"wrote {out}")
    return 0


def _run(args: argparse.Namespace) -> int:
    out_dir = _output_folder(args.out)  # before the episode: a bad --out must not lose it
    recorder = _recorder(args.record) if args.record else None  # idem: rerun-sdk, the path
    try:
        _run_episode(args, out_dir, recorder)
    finally:
        if recorder is not None:  # an interrupted or failed episode keeps what was recorded
            recorder.close()
    if recorder is not None:
        print(f"wrote {recorder.path} (view it: rerun {recorder.path})")
    return 0


def _mpc_config(text: str | None) -> Any:
    """``semnav run --config``: changes to the default ``MPCConfig`` as a JSON object of its
    groups, e.g. ``{"recovery": {"restore_patience": null}}``; None: the defaults."""
    if text is None:
        return None
    from controllers import MPCConfig
    from semnav_bench.sweep import mpc_config_json

    try:
        changes = mpc_config_json(text)
    except ValueError as exc:
        raise ValueError(f"--config: {exc}") from None
    return MPCConfig.from_dict(json.loads(changes) if changes else {})


def _run_episode(args: argparse.Namespace, out_dir: Path, recorder: Any) -> None:
    from tqdm import tqdm

    import semnav_env
    from controllers import SemanticMPC
    from semnav_bench.metrics import summarise_episode
    from semnav_bench.rollout import run_episode
    from semnav_env.plot import save_map_png
    from semnav_env.render import Overlay, save_video

    config = _mpc_config(args.config)  # before the episode: a bad --config must not cost one
    render_mode = "rgb_array" if args.video else None
    env = semnav_env.parallel_env(args.scenario, render_mode=render_mode)
    policy = SemanticMPC(
        coordination=args.coordination, formulation=args.formulation, config=config
    )
    frames: list = []
    with tqdm(
        total=env.unwrapped.max_cycles,
        desc=f"{args.scenario} {args.coordination}",
        unit="step",
        file=sys.stderr,
    ) as bar:

        def on_step(step: int, telemetry: dict) -> None:
            bar.update(1)
            if recorder is not None:
                recorder.step(step, telemetry)
            if args.video:
                env.set_overlay(
                    Overlay(
                        predicted=telemetry.get("predicted", {}),
                        sets=tuple(telemetry.get("sets", ())),
                    )
                )
                frames.append(env.render())

        record = run_episode(
            env,
            policy,
            seed=args.seed,
            scenario=args.scenario,
            configuration=args.coordination,
            on_step=on_step,
            on_reset=recorder.start if recorder is not None else None,
        )
        # The total was max_cycles, an upper bound: an episode that ended early would show a
        # bar stopped at 20% as if aborted. It ends at the episode's end, at 100%.
        bar.total = bar.n
        bar.set_postfix_str("done" if record.completed else "truncated")
        bar.refresh()
    env.close()

    summary = summarise_episode(record)
    for key, value in summary.items():
        print(f"{key:>28}: {value}")
    # A scenario given as a path names the files by its stem: the path itself joined onto
    # out_dir would put them beside the scenario file (an absolute path replaces out_dir).
    stem = f"{Path(args.scenario).stem}_{args.coordination}_seed{args.seed}"
    view_world = env.world_view.world
    png = save_map_png(
        view_world,
        out_dir / f"{stem}.png",
        routes=env.world_view.scenario.routes,
        trajectories={a: p for a, p in record.trajectories.items()},
        title=f"{args.scenario}, {args.coordination}, seed {args.seed}",
    )
    print(f"wrote {png}")
    from semnav_bench.provenance import provenance

    # The record says where it came from, as the sweep's records do.
    record.provenance = {**provenance(), "command": "semnav " + shlex.join(args.argv)}
    (out_dir / f"{stem}.json").write_text(json.dumps(record.to_dict()), encoding="utf-8")
    if args.video:
        video = save_video(frames, out_dir / f"{stem}.mp4", fps=env.metadata["render_fps"])
        print(f"wrote {video}")


def _recorder(path: str):
    """The episode recorder for ``--record PATH``, or a ValueError / ImportError saying why
    not (checked before the episode runs)."""
    from semnav_bench.replay import EpisodeRecorder, require_rerun

    require_rerun()
    target = Path(path)
    if target.suffix != ".rrd":
        raise ValueError(f"--record {path}: a Rerun recording is an .rrd file")
    if target.is_dir():
        raise ValueError(f"--record {path}: is a folder")
    folder = target.parent
    if not folder.is_dir():
        raise ValueError(f"--record {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ValueError(f"--record {path}: the folder {folder} is not writable")
    return EpisodeRecorder(target)


def _output_folder(path: str) -> Path:
    """``path`` as a writable folder (created if missing), or a ValueError saying why not."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {path}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(
            f"--out {path}: cannot create the folder ({exc.strerror or exc})"
        ) from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise ValueError(f"--out {path}: the folder is not writable")
    return out


# Options of one suite that the other does not take (argparse defaults are None to tell).
_SUITE_ONLY = {"paper": ("scenarios", "runs", "seed"), "layouts": ("families", "seeds", "robots")}


def _bench(args: argparse.Namespace) -> int:
    import time

    from tqdm import tqdm

    from semnav_bench import layouts
    from semnav_bench.outputs import OUT, choose_output
    from semnav_bench.report import write_layouts_report, write_report
    from semnav_bench.sweep import (
        PAPER_CONFIGURATIONS,
        PAPER_SCENARIOS,
        mpc_config_json,
        plan,
        run_sweep,
    )

    other = "layouts" if args.suite == "paper" else "paper"
    given = [f"--{name}" for name in _SUITE_ONLY[other] if getattr(args, name) is not None]
    if given:
        raise ValueError(f"{', '.join(given)}: not an option of --suite {args.suite}")
    command = "semnav " + shlex.join(args.argv)
    changes = mpc_config_json(args.config)
    if args.suite == "layouts":
        results = Path(args.results or layouts.DEFAULT_RESULTS)
        manifest = layouts.prepare(
            results,
            family_names=args.families,
            seeds=10 if args.seeds is None else args.seeds,
            configurations=args.configurations or layouts.LAYOUT_CONFIGURATIONS,
            robots=args.robots,
        )
        jobs = manifest.jobs(results, changes)
        for skipped in manifest.skipped():
            print(
                f"skipping {skipped.configuration} on {skipped.family} seed {skipped.seed} "
                f"({skipped.reason})",
                file=sys.stderr,
            )
    else:
        results = choose_output(
            args.results,
            default=OUT / "bench",
            committed="results/bench",
            update_committed=args.update_committed,
        )
        jobs = plan(
            args.scenarios or PAPER_SCENARIOS,
            args.configurations or PAPER_CONFIGURATIONS,
            25 if args.runs is None else args.runs,
            base_seed=args.seed or 0,
            mpc_config=changes,
        )
    start = time.perf_counter()
    with tqdm(total=len(jobs), desc="sweep", unit="run", file=sys.stderr) as bar:
        records = run_sweep(
            jobs,
            results,
            backend=args.backend,
            workers=args.workers,
            ray_address=args.ray_address,
            on_record=lambda _record: bar.update(1),
            command=command,
        )
        bar.update(len(jobs) - bar.n)
    print(
        f"{len(records)} runs in {results / 'records.jsonl'} "
        f"(this invocation: {time.perf_counter() - start:.0f} s)"
    )
    if args.suite == "layouts":
        report = write_layouts_report(records, results, manifest)
    else:
        report = write_report(records, results, command=command)
    print(f"wrote {report}")
    return 0


def _report(args: argparse.Namespace) -> int:
    from semnav_bench.layouts import load_manifest
    from semnav_bench.outputs import report_folder
    from semnav_bench.report import write_layouts_report, write_report
    from semnav_bench.sweep import load_records

    results = Path(args.results)
    records = load_records(results)
    if not records:
        raise FileNotFoundError(f"no records in {args.results}/records.jsonl")
    out = report_folder(results, args.out, update_committed=args.update_committed)
    if out != results and args.out is None:
        print(
            f"{results} holds committed files: writing to {out} "
            "(--update-committed writes back into it)",
            file=sys.stderr,
        )
    command = "semnav " + shlex.join(args.argv)
    manifest = load_manifest(results)  # a layouts suite's folder has one
    if manifest is not None:
        print(f"wrote {write_layouts_report(records, results, manifest, out=out)}")
    else:
        earlier = results / "report.md"  # quoted for records without provenance
        text = earlier.read_text(encoding="utf-8") if earlier.is_file() else None
        print(f"wrote {write_report(records, out, command=command, earlier=text)}")
    return 0


def _map_build(args: argparse.Namespace) -> int:
    from semnav_env.semantics import BoundaryKind, load_map
    from semnav_env.semantics.builder import build_turtle, plan_from_geojson

    plan = plan_from_geojson(Path(args.plan))  # PlanError (a ValueError) names the feature
    out = Path(args.output) if args.output else Path(args.plan).with_suffix(".ttl")
    out.write_text(build_turtle(plan), encoding="utf-8")
    world = load_map(out).world  # validate what was written, exactly as users will load it
    kinds = [b.kind for b in world.boundaries.values()]
    print(
        f"wrote {out}: {len(world.areas)} areas, {len(world.interfaces)} interfaces, "
        f"{kinds.count(BoundaryKind.WALL)} walls, {kinds.count(BoundaryKind.OBSTACLE)} "
        f"obstacles, {kinds.count(BoundaryKind.VIRTUAL)} virtual boundaries"
    )
    return 0


def _wrap(text: str, width: int = 70) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width))


def build_parser() -> argparse.ArgumentParser:
    from semnav_bench.outputs import add_update_flag

    parser = argparse.ArgumentParser(prog="semnav", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run one episode with the semantic MPC")
    run.add_argument("scenario", help="built-in name (scenario1..scenario4) or a scenario file")
    run.add_argument(
        "--coordination",
        default="dynamic",
        help="never, always, dynamic, distance or learned (default: dynamic)",
    )
    run.add_argument("--formulation", default="fast", help="fast (default) or paper")
    run.add_argument(
        "--config",
        metavar="JSON",
        default=None,
        help='MPCConfig changes as JSON, e.g. \'{"solver": {"qp_budget": 6}}\' '
        "(controllers/mpc/params.py)",
    )
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--out", default="out", help="folder for the PNG, JSON record and video")
    run.add_argument("--video", action="store_true", help="also write an MP4 of the episode")
    run.add_argument(
        "--record",
        metavar="FILE.rrd",
        default=None,
        help="also record the episode for the Rerun viewer (the replay extra); rerun FILE.rrd",
    )
    run.set_defaults(func=_run)

    bench = sub.add_parser(
        "bench",
        help="sweep scenarios x configurations x runs, then report",
        description="--suite paper (default): the paper's scenarios x configurations x seeded "
        "runs, report.md. --suite layouts: generated layouts of each family for seeds "
        "0..K-1 x configurations, one run per pair with the layout's seed, report_layouts.md.",
    )
    bench.add_argument("--suite", choices=("paper", "layouts"), default="paper")
    bench.add_argument(
        "--scenarios", nargs="+", default=None, help="paper suite (default: scenario1..scenario4)"
    )
    bench.add_argument(
        "--configurations",
        nargs="+",
        default=None,
        help="coordination[/formulation], rl, orca or hrvo (default: always "
        "dynamic never; layouts suite: dynamic always orca hrvo)",
    )
    bench.add_argument(
        "--runs", type=int, default=None, help="paper suite: seeded runs per cell (default 25)"
    )
    bench.add_argument(
        "--seed", type=int, default=None, help="paper suite: seed of the first run (default 0)"
    )
    bench.add_argument(
        "--families", nargs="+", default=None, help="layouts suite: layout families (default: all)"
    )
    bench.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="layouts suite: layouts per family, seeds 0..K-1 (default 10)",
    )
    bench.add_argument(
        "--robots",
        type=int,
        default=None,
        help="layouts suite: robots in every layout (default: each family's)",
    )
    bench.add_argument(
        "--results",
        default=None,
        help="folder for records and report (default: out/bench; layouts suite: out/bench_layouts)",
    )
    add_update_flag(bench, "sweep (results/bench: records, report, plots)")
    bench.add_argument(
        "--config",
        default=None,
        help="changes to the MPC's MPCConfig as a JSON object of its groups, e.g. "
        '\'{"traffic": {"approach_m": 0}}\' (stored in each record; a results folder '
        "holds the runs of one config)",
    )
    bench.add_argument("--backend", choices=("process", "ray"), default="process")
    bench.add_argument("--workers", type=int, default=None, help="parallel runs (default: cores)")
    bench.add_argument("--ray-address", default=None, help="attach to this Ray cluster")
    bench.set_defaults(func=_bench)

    report = sub.add_parser(
        "report",
        help="rewrite the report of a results folder",
        description="Reads RESULTS/records.jsonl and writes the report with its plots into "
        "RESULTS, unless git tracks files there (committed results): then into out/RESULTS, "
        "or --out DIR, or back into RESULTS with --update-committed.",
    )
    report.add_argument("results")
    report.add_argument("--out", default=None, help="folder for the report and plots")
    add_update_flag(report, "report (write back into a committed RESULTS folder)")
    report.set_defaults(func=_report)

    draw = sub.add_parser("draw", help="draw a map, or a scenario's map with its routes, to PNG")
    draw.add_argument("target", help="scenario name or file, or a .ttl map")
    draw.add_argument("-o", "--output", required=True, help="PNG file to write")
    draw.set_defaults(func=_draw)

    map_ = sub.add_parser("map", help="make semantic maps")
    map_sub = map_.add_subparsers(dest="map_command", required=True)
    build = map_sub.add_parser("build", help="build a Turtle map from a GeoJSON floor plan")
    build.add_argument("plan", help="GeoJSON FeatureCollection of areas (see maps/README.md)")
    build.add_argument("-o", "--output", help="the .ttl file to write (default: PLAN.ttl)")
    build.set_defaults(func=_map_build)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except (ValueError, KeyError, FileNotFoundError, ImportError) as exc:
        print(f"semnav: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        # A sweep has recorded every finished run by now; running it again resumes.
        print(
            "semnav: interrupted"
            + (
                "; every finished run is recorded, run the same command again to resume"
                if args.command == "bench"
                else ""
            ),
            file=sys.stderr,
        )
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
