"""The benchmark report: the paper's Tables II–VI with its figures beside ours, plots, and
the provenance (machine, commit, command, packages) of the runs it summarises."""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections import Counter, defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from semnav_bench.metrics import (
    DEADLOCK_PROGRESS_M,
    DEADLOCK_WINDOW_STEPS,
    CellMetrics,
    RobustnessCell,
    Stat,
    cell_metrics,
    robustness_cell,
)
from semnav_bench.rollout import EpisodeRecord
from semnav_bench.sweep import POLICY_CONFIGURATIONS, parse_configuration

if TYPE_CHECKING:
    from semnav_bench.layouts import Manifest


# The paper's Tables II–VI (Intel i5-13500, do-mpc + IPOPT/MA27).
# (scenario, configuration) -> infeasible runs, collision runs, T_task [steps] (min, avg, max),
# T_mpc [ms] (min, avg, max), T_conf [s] (min, avg, max), sets (count, size).
PAPER: dict[tuple[str, str], dict[str, tuple]] = {
    ("scenario1", "always"): {
        "fail": (0, 0),
        "task": (74, 95.2, 143),
        "mpc": (29, 66, 195),
        "conf": (0.18, 0.25, 0.35),
        "sets": (1.0, 2.0),
    },
    ("scenario1", "dynamic"): {
        "fail": (0, 0),
        "task": (78, 96.0, 138),
        "mpc": (14, 29, 93),
        "conf": (0.10, 0.14, 0.28),
        "sets": (2.0, 1.0),
    },
    ("scenario1", "never"): {
        "fail": (0, 0),
        "task": (78, 96.0, 138),
        "mpc": (14, 29, 89),
        "conf": (0.10, 0.14, 0.37),
        "sets": (2.0, 1.0),
    },
    ("scenario2", "always"): {
        "fail": (2, 0),
        "task": (84, 121.1, 161),
        "mpc": (26, 54, 345),
        "conf": (0.18, 0.25, 0.37),
        "sets": (1.0, 2.0),
    },
    ("scenario2", "dynamic"): {
        "fail": (1, 0),
        "task": (84, 114.0, 142),
        "mpc": (13, 34, 250),
        "conf": (0.10, 0.20, 0.37),
        "sets": (1.6, 1.4),
    },
    ("scenario2", "never"): {
        "fail": (1, 17),
        "task": (78, 102.8, 121),
        "mpc": (14, 24, 243),
        "conf": (0.10, 0.15, 0.35),
        "sets": (2.0, 1.0),
    },
    ("scenario3", "always"): {
        "fail": (0, 0),
        "task": (98, 133, 167),
        "mpc": (68, 157, 656),
        "conf": (0.36, 0.50, 0.76),
        "sets": (1.0, 4.0),
    },
    ("scenario3", "dynamic"): {
        "fail": (0, 0),
        "task": (97, 128.5, 155),
        "mpc": (15, 50, 326),
        "conf": (0.10, 0.19, 0.60),
        "sets": (3.2, 1.3),
    },
    ("scenario3", "never"): {
        "fail": (0, 25),
        "task": (84, 124.7, 162),
        "mpc": (17, 30, 124),
        "conf": (0.10, 0.15, 0.91),
        "sets": (4.0, 1.0),
    },
    ("scenario4", "always"): {
        "fail": (0, 5),
        "task": (74, 101.7, 140),
        "mpc": (62, 145, 781),
        "conf": (0.35, 0.53, 0.80),
        "sets": (1.0, 4.0),
    },
    ("scenario4", "dynamic"): {
        "fail": (0, 6),
        "task": (74, 101.4, 140),
        "mpc": (15, 82, 768),
        "conf": (0.10, 0.35, 0.76),
        "sets": (3.0, 1.9),
    },
    ("scenario4", "never"): {
        "fail": (0, 25),
        "task": (81, 93.6, 116),
        "mpc": (14, 25, 107),
        "conf": (0.10, 0.15, 0.48),
        "sets": (4.0, 1.0),
    },
}


def _triple(values: Sequence[float] | None, digits: int = 1) -> str:
    if values is None:
        return "–"
    return ", ".join(f"{v:.{digits}f}" for v in values)


def _cells(records: Sequence[EpisodeRecord]) -> dict[tuple[str, str], CellMetrics]:
    grouped: dict[tuple[str, str], list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        grouped[(r.scenario, r.configuration)].append(r)
    return {key: cell_metrics(rs) for key, rs in grouped.items()}


def markdown_tables(records: Sequence[EpisodeRecord]) -> str:
    """Tables II–VI in the paper's layout: one row per scenario, one column per coordination,
    each cell ours per formulation (``fast · paper``, as the column head names them) and the
    paper's figure in brackets; coordinations the paper does not have show ours alone."""
    cells = _cells(records)
    scenarios = sorted({s for s, _ in cells})
    # coordination -> its configurations, the default formulation first
    columns: dict[str, list[str]] = defaultdict(list)
    for c in dict.fromkeys(c for _, c in sorted(cells, key=_config_order)):
        columns[parse_configuration(c)[0]].append(c)

    def head(coordination: str) -> str:
        configs = columns[coordination]
        if len(configs) == 1:
            return configs[0]
        return f"{coordination}: " + " · ".join(parse_configuration(c)[1] for c in configs)

    def paper(s: str, c: str, field: str):
        return PAPER.get((s, c), {}).get(field)

    def table(title: str, fmt_ours, fmt_paper) -> str:
        line = "| scenario | " + " | ".join(head(c) for c in columns) + " |"
        rule = "|---|" + "---|" * len(columns)
        rows = []
        for s in scenarios:
            row = []
            for coordination, configs in columns.items():
                ours = " · ".join(fmt_ours(m) if (m := cells.get((s, c))) else "–" for c in configs)
                p = fmt_paper(s, coordination)
                row.append(f"{ours} ({p})" if p else ours)
            rows.append(f"| {s} | " + " | ".join(row) + " |")
        return "\n".join([f"**{title}**", "", line, rule, *rows, ""])

    def stat(x: Stat, scale: float = 1.0, digits: int = 1) -> str:
        return x.fmt(scale, digits)

    out = [
        table(
            "Table II: failed runs, infeasible / collision, of "
            + "/".join(sorted({str(m.runs) for m in cells.values()}))
            + " runs",
            lambda m: f"{m.infeasible_runs}/{m.collision_runs}",
            lambda s, c: "/".join(map(str, paper(s, c, "fail"))) if paper(s, c, "fail") else "",
        ),
        table(
            "Table III: task completion time of the last agent [control steps], min, avg, max "
            "over completed runs",
            lambda m: stat(m.task_time_steps),
            lambda s, c: _triple(paper(s, c, "task")),
        ),
        table(
            "Table IV: MPC solve time per step (max over sets) [ms], min, avg, max",
            lambda m: stat(m.solve_time_s, 1e3),
            lambda s, c: _triple(paper(s, c, "mpc"), 0),
        ),
        table(
            "Table V: configuration time at reconfiguration steps [ms], min, avg, max "
            "(the paper's in brackets, converted from s)",
            lambda m: stat(m.config_time_s, 1e3, 2),
            lambda s, c: (
                _triple([v * 1e3 for v in paper(s, c, "conf")], 0) if paper(s, c, "conf") else ""
            ),
        ),
        table(
            "Table VI: average number of coordinating sets / average set size",
            lambda m: f"{m.set_count:.1f}/{m.set_size:.1f}" if not math.isnan(m.set_count) else "–",
            lambda s, c: (
                "/".join(f"{v:.1f}" for v in paper(s, c, "sets")) if paper(s, c, "sets") else ""
            ),
        ),
        table(
            "Beyond the paper: what coordinating costs in communication, pairs of robots in one "
            "set (exchanging plans) per step, min, avg, max (– in records written before it was "
            "recorded)",
            lambda m: stat(m.coordinated_pairs),
            lambda s, c: "",
        ),
        table(
            "Beyond the paper: completed runs; failed solves per step (status infeasible: the "
            "plan comes inside r_v, or solver failed: the fallback plan is applied); median and "
            "max solve time per step, "
            "max over sets / sum over sets [ms]; smallest gap between footprints agent–agent / "
            "agent–wall [m] (negative: overlap)",
            _extra,
            lambda s, c: "",
        ),
    ]
    return "\n".join(out)


def _extra(m: CellMetrics) -> str:
    from semnav_env.robot import RobotParams

    r = RobotParams().footprint_radius_m
    aa = "–" if math.isinf(m.min_agent_distance_m) else f"{m.min_agent_distance_m - 2 * r:.2f}"
    aw = "–" if math.isinf(m.min_wall_clearance_m) else f"{m.min_wall_clearance_m - r:.2f}"
    med = f"{m.solve_time_s.median * 1e3:.1f}/{m.solve_time_sum_s.median * 1e3:.1f}"
    mx = f"{m.solve_time_s.max * 1e3:.0f}/{m.solve_time_sum_s.max * 1e3:.0f}"
    return (
        f"{m.completed_runs}/{m.runs}; {100 * m.failed_solve_fraction:.1f}%; {med}; {mx}; "
        f"{aa} / {aw}"
    )


def _config_order(key: tuple[str, str]) -> tuple[int, str]:
    order = {"always": 0, "dynamic": 1, "never": 2, "distance": 3, "learned": 4, "rl": 5}
    coordination = key[1].split("/")[0]
    return (order.get(coordination, 9), key[1])


def write_plots(records: Sequence[EpisodeRecord], out: Path) -> list[Path]:
    """Trajectory overlay per scenario (paper, Fig. 4: one run of dynamic), solve and
    configuration time distributions, sets over time. Returns the files written."""
    from matplotlib.figure import Figure

    from semnav_env.plot import save_map_png
    from semnav_env.semantics import load_map, load_scenario

    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    by_scenario: dict[str, list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        by_scenario[r.scenario].append(r)

    for scenario_name, rs in sorted(by_scenario.items()):
        scenario = load_scenario(scenario_name)
        # A scenario file is named by its stem: its path in the file name made folders.
        world = load_map(scenario.map_path).world
        example = min(
            (r for r in rs if r.configuration == "dynamic"),
            key=lambda r: r.seed,
            default=min(rs, key=lambda r: r.seed),
        )
        written.append(
            save_map_png(
                world,
                out / f"trajectories_{Path(scenario_name).stem}.png",
                routes=scenario.routes,
                trajectories={a: np.asarray(p) for a, p in example.trajectories.items()},
                title=f"{scenario_name}: {example.configuration}, seed {example.seed}",
            )
        )

    configurations = sorted(
        {r.configuration for r in records}, key=lambda c: _config_order(("", c))
    )
    scenarios = sorted(by_scenario)
    for name, attr, scale, label in (
        ("solve_time", "solve_time_max_s", 1e3, "MPC solve time per step,\nmax over sets [ms]"),
        ("config_time", "config_time_s", 1e3, "configuration time at\nreconfiguration [ms]"),
    ):
        fig = Figure(figsize=(3.2 * len(scenarios), 3.4), dpi=120)
        # One y-scale for all panels, so scenarios compare at a glance.
        axes = fig.subplots(1, len(scenarios), squeeze=False, sharey=True)[0]
        for ax, s in zip(axes, scenarios, strict=True):
            data = [
                [
                    v * scale
                    for r in by_scenario[s]
                    if r.configuration == c
                    for v in getattr(r, attr)
                ]
                or [math.nan]
                for c in configurations
            ]
            ax.boxplot(data, tick_labels=configurations, showfliers=True)
            ax.set_title(s)
            ax.set_yscale("log")
            ax.tick_params(axis="x", labelrotation=30)
        axes[0].set_ylabel(label)
        fig.tight_layout()
        path = out / f"{name}.png"
        fig.savefig(path)
        written.append(path)

    fig = Figure(figsize=(3.2 * len(scenarios), 3.2), dpi=120)
    axes = fig.subplots(1, len(scenarios), squeeze=False, sharey=True)[0]
    styles = ("-", "--", ":", "-.")
    # Configurations often have the same set count for long stretches (never and dynamic in
    # scenario 1): each line is nudged by a small vertical offset and drawn in its own dash
    # style, so no line hides another; the ticks stay on the integer counts.
    offsets = np.linspace(-0.12, 0.12, len(configurations)) if len(configurations) > 1 else [0.0]
    for ax, s in zip(axes, scenarios, strict=True):
        for k, c in enumerate(configurations):
            rs = sorted((r for r in by_scenario[s] if r.configuration == c), key=lambda r: r.seed)
            if rs and rs[0].set_count:
                ax.step(
                    range(1, len(rs[0].set_count) + 1),
                    np.asarray(rs[0].set_count, dtype=float) + offsets[k],
                    where="post",
                    ls=styles[k % len(styles)],
                    lw=1.4,
                    label=f"{c} (seed {rs[0].seed})",
                )
        ax.set_title(s)
        ax.set_xlabel("control step")
        ax.yaxis.get_major_locator().set_params(integer=True)
    axes[0].set_ylabel("coordinating sets\n(lines offset ±0.12 to stay visible)")
    # One legend for all panels; a configuration may have lines in some scenarios only.
    lines = {
        label: h for ax in axes for h, label in zip(*ax.get_legend_handles_labels(), strict=True)
    }
    if lines:
        axes[-1].legend(list(lines.values()), list(lines), fontsize=7)
    fig.tight_layout()
    path = out / "sets_over_time.png"
    fig.savefig(path)
    written.append(path)
    return written


def write_report(
    records: Sequence[EpisodeRecord], out: Path, *, command: str = "", earlier: str | None = None
) -> Path:
    """Write ``report.md`` (tables, provenance, plots) into ``out`` and return its path.

    ``earlier``: the text of the results folder's previous report, quoted where records carry
    no provenance (see :func:`_provenance_lines`).
    """
    out = Path(out)
    plots = write_plots(records, out / "plots")
    machines = {r.provenance.get("machine") for r in records if r.provenance} - {None}
    where = (
        "the machine above"
        if len(machines) == 1
        else "the machines above"
        if machines
        else "the machine that ran them (not in the records)"
    )
    lines = [
        "# semnav benchmark report",
        "",
        f"Generated {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC"
        + (f" by `{command}`" if command else "")
        + ".",
        "",
        "Provenance of the runs (stored in each record when it ran, not the machine that "
        "writes this report):",
        "",
        *_provenance_lines(records, earlier),
        "",
        "Each cell: ours (the paper's figure in brackets, Intel i5-13500, do-mpc + IPOPT/MA27).",
        f"Solve times of ours are wall-clock on {where}, with as many runs in parallel "
        "as the sweep's workers.",
        "",
        markdown_tables(records),
        "## Plots",
        "",
        *[f"![{p.stem}](plots/{p.name})" for p in plots],
        "",
    ]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


# -- the robustness suite over layout families -------------------------------------------------

LAYOUTS_REPORT = "report_layouts.md"


def _family_cells(
    records: Sequence[EpisodeRecord], manifest: Manifest
) -> dict[tuple[str, str], list[EpisodeRecord]]:
    """Records of the manifest's layouts by (family, configuration); others are left out."""
    cells: dict[tuple[str, str], list[EpisodeRecord]] = defaultdict(list)
    for r in records:
        entry = manifest.entry_of(r.scenario)
        if entry is not None and entry.seed == r.seed:
            cells[(entry.family, r.configuration)].append(r)
    return cells


def _configurations(
    cells: dict[tuple[str, str], list[EpisodeRecord]], manifest: Manifest
) -> list[str]:
    """The manifest's configurations, then any others that have records, by name."""
    planned = list(manifest.configurations)
    return planned + sorted({c for _, c in cells} - set(planned))


def layouts_table(records: Sequence[EpisodeRecord], manifest: Manifest) -> str:
    """The robustness table: a row per family, two columns per configuration (run counts; solve
    time percentiles and failed-solve steps)."""
    cells = _family_cells(records, manifest)
    configurations = _configurations(cells, manifest)
    head = "| family | " + " | ".join(f"{c}: runs | {c}: solve [ms]" for c in configurations) + " |"
    rule = "|---|" + "---|---|" * len(configurations)
    rows = []
    for family in manifest.families:
        row = []
        for c in configurations:
            rs = cells.get((family, c), [])
            if not rs:
                row += ["–", "–"]
                continue
            m = robustness_cell(rs)
            # Only the MPC reports set-solve statuses; elsewhere "0 failed" would mean nothing.
            mpc = c not in POLICY_CONFIGURATIONS
            row += [_runs_cell(m, mpc), _solve_cell(m, mpc)]
        rows.append(f"| {family} | " + " | ".join(row) + " |")
    return "\n".join([head, rule, *rows])


def coordination_table(records: Sequence[EpisodeRecord], manifest: Manifest) -> str:
    """What coordinating costs, a row per family and MPC configuration: solve time per step
    (mean of the max over sets, mean of the sum over sets), pairs of robots in one set
    (exchanging plans) per step, and the last robot's task time over the completed runs."""
    cells = _family_cells(records, manifest)
    configurations = _configurations(cells, manifest)
    mpc = [c for c in configurations if c not in POLICY_CONFIGURATIONS]
    rows = [
        "| family | configuration | solve per step, max over sets, mean [ms] | sum over sets, "
        "mean [ms] | coordinating pairs per step, mean | task time, mean [steps] (completed "
        "runs) |",
        "|---|---|---|---|---|---|",
    ]
    for family in manifest.families:
        for c in mpc:
            rs = cells.get((family, c), [])
            if not rs:
                continue
            m = cell_metrics(rs)
            rows.append(
                f"| {family} | {c} | {_mean(m.solve_time_s, 1e3)} | "
                f"{_mean(m.solve_time_sum_s, 1e3)} | {_mean(m.coordinated_pairs, digits=2)} | "
                f"{_mean(m.task_time_steps)} ({m.completed_runs} of {m.runs}) |"
            )
    return "\n".join(rows)


def _mean(x: Stat, scale: float = 1.0, digits: int = 1) -> str:
    return "–" if x.n == 0 else f"{x.avg * scale:.{digits}f}"


def _runs_cell(m: RobustnessCell, mpc: bool) -> str:
    failed = str(m.failed_solve_runs) if mpc else "–"
    return f"{m.completed_runs}/{m.deadlock_runs}/{m.collision_runs}/{failed} of {m.runs}"


def _solve_cell(m: RobustnessCell, mpc: bool) -> str:
    if not m.solve_steps:
        return "–"
    times = m.solve_time_s.fmt(1e3)
    if not mpc:
        return times
    return (
        f"{times}; {m.failed_solve_steps}/{m.solve_steps}; {m.restored_steps} restored; "
        f"{m.inside_steps} started inside"
    )


NOT_RECORDED = "not recorded"

# What the report states of each run's provenance, from its record (rollout.EpisodeRecord).
_PROVENANCE_FIELDS = {
    "Machine": lambda p: p.get("machine"),
    "Host": lambda p: p.get("host"),
    "Commit": lambda p: p.get("commit"),
    "Command": lambda p: f"`{p['command']}`" if p.get("command") else None,
    "MPC config changes": lambda p: (
        f"`{json.dumps(p['mpc_config'], sort_keys=True)}`"
        if p.get("mpc_config")
        else ("none" if p else None)
    ),
    "Packages": lambda p: (
        ", ".join(f"{k} {v}" for k, v in sorted(p.get("packages", {}).items())) or None
    ),
}


def provenance_summary(records: Sequence[EpisodeRecord]) -> dict[str, Counter]:
    """Per field (machine, host, commit, command, packages), how many runs had each value
    (:data:`NOT_RECORDED` for records without it, e.g. written before records carried it)."""
    return {
        label: Counter((key(r.provenance or {}) or NOT_RECORDED) for r in records)
        for label, key in _PROVENANCE_FIELDS.items()
    }


def _provenance_lines(records: Sequence[EpisodeRecord], earlier: str | None = None) -> list[str]:
    """Distinct machines, hosts, commits, commands and package sets of the runs, each with its
    count when the runs differ (a resumed sweep or a Ray cluster can mix them). Records without
    provenance are said to predate it; ``earlier`` (the text of the report the sweep itself
    wrote into the results folder) is quoted for them as that report's word, not the records'."""
    lines = []
    bare = sum(1 for r in records if not r.provenance)
    if bare:
        which = "All" if bare == len(records) else f"{bare} of the"
        lines.append(
            f"- {which} {_n(len(records), 'record')} predate the provenance fields: where, from "
            "which commit and by which command they ran is not in them, and this report does "
            "not guess it."
        )
        quoted = _sweep_header(earlier) if earlier else None
        if quoted:
            lines.append(f"- {SWEEP_HEADER}: {quoted} (that report's word, not the records')")
        if bare == len(records):
            return lines
    for label, counts in provenance_summary(records).items():
        if len(counts) == 1:
            value = next(iter(counts))
            lines.append(
                f"- {label}: {value}"
                + (" (in none of the records)" if value == NOT_RECORDED else "")
            )
        else:
            lines.append(f"- {label}: **differs between the runs**:")
            lines += [f"  - {value} ({_n(n, 'run')})" for value, n in counts.most_common()]
    return lines


#: How a report quotes the header of the report the sweep wrote when it ran (records without
#: provenance); it is read back from such a quote too, so regenerating keeps it.
SWEEP_HEADER = "The report the sweep wrote when it ran says"


def _sweep_header(text: str) -> str | None:
    """From a report's text: its own quote of the sweep's header, or -- if the sweep itself wrote
    it (``by `semnav bench ...` ``) -- its "Generated" and "Machine" lines. None otherwise (a
    report that ``semnav report`` wrote stated the machine that wrote it, not the runs')."""
    generated = machine = None
    for line in text.splitlines():
        if line.startswith(f"- {SWEEP_HEADER}: "):
            quote = line.removeprefix(f"- {SWEEP_HEADER}: ")
            return quote.removesuffix(" (that report's word, not the records')")
        if line.startswith("Generated ") and " by `semnav bench" in line:
            generated = line.rstrip(".")
        elif line.startswith("Machine: "):
            machine = line.rstrip(".")
    if generated and machine:
        return f'"{generated}"; "{machine}"'
    return None


def write_layout_plots(
    records: Sequence[EpisodeRecord], manifest: Manifest, results: Path, out: Path | None = None
) -> list[Path]:
    """One run per family over its map: the lowest-seed layout, ``dynamic`` if it ran, else the
    first configuration of the plan that did. Into ``out/plots`` (default: ``results``)."""
    from semnav_env.plot import save_map_png
    from semnav_env.semantics import load_map, load_scenario

    out = Path(results if out is None else out) / "plots"
    out.mkdir(parents=True, exist_ok=True)
    cells = _family_cells(records, manifest)
    order = {c: k for k, c in enumerate(("dynamic", *manifest.configurations))}
    written = []
    for family in manifest.families:
        runs = [r for (f, _), rs in cells.items() if f == family for r in rs]
        if not runs:
            continue
        example = min(runs, key=lambda r: (r.seed, order.get(r.configuration, len(order))))
        entry = manifest.entry_of(example.scenario)
        scenario = load_scenario(manifest.scenario_path(results, entry))
        world = load_map(scenario.map_path).world
        written.append(
            save_map_png(
                world,
                out / f"trajectories_{family}.png",
                routes=scenario.routes,
                trajectories={a: np.asarray(p) for a, p in example.trajectories.items()},
                title=f"{family} (seed {example.seed}): {example.configuration}",
            )
        )
    return written


def _n(count: int, noun: str) -> str:
    plural = noun[:-1] + "ies" if noun.endswith("y") and not noun.endswith("ey") else noun + "s"
    return f"{count} {noun if count == 1 else plural}"


def write_layouts_report(
    records: Sequence[EpisodeRecord], results: Path, manifest: Manifest, *, out: Path | None = None
) -> Path:
    """Write ``report_layouts.md`` (table, skipped pairs, provenance, plots) into ``out``
    (default: ``results``, the suite's folder with its layouts and records)."""
    results = Path(results)
    out = results if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plots = write_layout_plots(records, manifest, results, out)
    cells = _family_cells(records, manifest)
    reported = [r for rs in cells.values() for r in rs]
    # Matched on file names: the folder may have moved since the runs.
    planned = {(Path(j.scenario).name, j.configuration, j.seed) for j in manifest.jobs(results)}
    done = sum((Path(r.scenario).name, r.configuration, r.seed) in planned for r in reported)
    skipped = manifest.skipped()
    robots = Counter((e.family, e.robots) for e in manifest.layouts)
    lines = [
        "# semnav robustness benchmark: layout families",
        "",
        f"Generated {_dt.datetime.now(_dt.UTC):%Y-%m-%d %H:%M} UTC from "
        f"{done} of {len(planned)} planned runs: {_n(len(manifest.families), 'family')} x "
        f"{_n(manifest.seeds, 'layout seed')} x "
        f"{_n(len(manifest.configurations), 'configuration')} "
        f"({', '.join(manifest.configurations)}); run k of a family uses layout seed k and "
        "episode seed k.",
        "",
        "Robots per layout: "
        + "; ".join(
            family
            + " "
            + ", ".join(
                f"{n} ({_n(k, 'layout')})" for (f, n), k in sorted(robots.items()) if f == family
            )
            for family in manifest.families
        )
        + ".",
        "",
        "Runs: **completed** (every robot reached its goal) / **deadlock** (a robot that never "
        f"reached its goal had {DEADLOCK_WINDOW_STEPS} consecutive control steps in which it "
        f"got no more than {DEADLOCK_PROGRESS_M} m closer to its goal along its route) / "
        "**collision** (any contact, robot–robot or robot–boundary) / **failed-solve** (any "
        "set-solve infeasible or solver_failed; – without an MPC) of N runs. Solve: the "
        "planner's time per control step, p50/p99/max in ms pooled over the steps of the cell's "
        "runs (MPC: the slowest of its set-solves, then steps with a failed set-solve / steps "
        "with a solve, steps with a set-solve whose plan came inside r_v and was solved "
        "again from a clear guess, `recovery.restore_patience`, and steps with a set-solve "
        "that started inside r_v, `constraints.start_relief_s`; orca, hrvo: the slowest "
        "robot's navground computation).",
        "",
        layouts_table(records, manifest),
        "",
        "What coordinating costs (MPC configurations):",
        "",
        coordination_table(records, manifest),
        "",
    ]
    if skipped:
        lines += [
            f"Not run ({_n(len(skipped), 'pair')}): "
            + "; ".join(
                f"{s.configuration} on {s.family} seed {s.seed} ({s.reason})" for s in skipped
            )
            + ".",
            "",
        ]
    if reported:
        lines += [
            "Provenance of the runs (stored in each record):",
            "",
            *_provenance_lines(reported),
            "",
        ]
    lines += ["## One run per family", "", *[f"![{p.stem}](plots/{p.name})" for p in plots], ""]
    path = out / LAYOUTS_REPORT
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
