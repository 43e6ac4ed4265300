"""The robustness suite: generated layout families x configurations, through the sweep machinery.

``semnav bench --suite layouts`` writes each family's layout for seeds ``0..K-1`` into
``<results>/maps/`` (``semnav_env.semantics.layouts``, deterministic per family and seed), with a
manifest ``maps/layouts.json`` naming each file's family, seed, robot count and content hash.
Then every (layout, configuration) pair runs once, with the layout's seed as the episode seed,
as ordinary sweep jobs (``sweep.run_sweep``: the same records.jsonl, resume, workers, backends).
The job's scenario is the layout's TOML path, so a Ray cluster needs ``<results>`` on storage
every node sees.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from semnav_bench.sweep import Job, load_records, validate_configuration

LAYOUT_CONFIGURATIONS = ("dynamic", "always", "orca", "hrvo")
DEFAULT_RESULTS = "out/bench_layouts"
MAPS_DIR = "maps"
MANIFEST_FILE = "layouts.json"
# One joint problem over all robots grows with the fleet: beyond this many robots ``always`` is
# left out (and the report says where).
ALWAYS_MAX_ROBOTS = 6


def families() -> tuple[str, ...]:
    """The layout families of ``semnav_env.semantics.layouts``, in its order."""
    from semnav_env.semantics import layouts

    return tuple(layouts.FAMILIES)


@dataclass(frozen=True, kw_only=True)
class LayoutEntry:
    """One generated layout: its family and seed, files under ``maps/``, robots, content hash."""

    family: str
    seed: int
    scenario_file: str  # the scenario TOML's name inside maps/
    robots: int
    sha256: str  # of the scenario file and its map file, to notice a changed generator


@dataclass(frozen=True, kw_only=True)
class Skipped:
    """A (layout, configuration) pair the suite leaves out, and why."""

    family: str
    seed: int
    configuration: str
    reason: str


@dataclass(frozen=True, kw_only=True)
class Manifest:
    """What a layouts results folder holds: the suite's plan and the layouts it generated."""

    families: tuple[str, ...]
    seeds: int
    configurations: tuple[str, ...]
    robots: int | None  # robot count forced on every layout, None: each family's own
    layouts: tuple[LayoutEntry, ...]

    def scenario_path(self, results: Path, entry: LayoutEntry) -> Path:
        return Path(results) / MAPS_DIR / entry.scenario_file

    def entry_of(self, scenario: str) -> LayoutEntry | None:
        """The layout a record's scenario (a TOML path) names, matched on the file name so that a
        moved results folder still reports."""
        name = Path(scenario).name
        return next((e for e in self.layouts if e.scenario_file == name), None)

    def skipped(self) -> list[Skipped]:
        """Pairs of the plan not run: ``always`` on layouts with more than
        :data:`ALWAYS_MAX_ROBOTS` robots."""
        return [
            Skipped(
                family=e.family,
                seed=e.seed,
                configuration=c,
                reason=f"{e.robots} robots > {ALWAYS_MAX_ROBOTS}",
            )
            for e in self.layouts
            for c in self.configurations
            if c.split("/")[0] == "always" and e.robots > ALWAYS_MAX_ROBOTS
        ]

    def jobs(self, results: Path, mpc_config: str = "") -> list[Job]:
        """Every (layout, configuration) pair not skipped; the episode seed is the layout's;
        ``mpc_config``: the MPC's config changes (``sweep.mpc_config_json``)."""
        skipped = {(s.family, s.seed, s.configuration) for s in self.skipped()}
        return [
            Job(
                scenario=str(self.scenario_path(results, e)),
                configuration=c,
                seed=e.seed,
                mpc_config=mpc_config,
            )
            for e in self.layouts
            for c in self.configurations
            if (e.family, e.seed, c) not in skipped
        ]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Manifest:
        return cls(
            families=tuple(d["families"]),
            seeds=int(d["seeds"]),
            configurations=tuple(d["configurations"]),
            robots=d.get("robots"),
            layouts=tuple(LayoutEntry(**e) for e in d["layouts"]),
        )


def load_manifest(results: Path) -> Manifest | None:
    """The manifest of a layouts results folder, or None (a paper sweep's folder)."""
    path = Path(results) / MAPS_DIR / MANIFEST_FILE
    if not path.exists():
        return None
    return Manifest.from_dict(json.loads(path.read_text(encoding="utf-8")))


def prepare(
    results: Path,
    *,
    family_names: Sequence[str] | None = None,
    seeds: int = 10,
    configurations: Sequence[str] = LAYOUT_CONFIGURATIONS,
    robots: int | None = None,
) -> Manifest:
    """Generate the layouts into ``<results>/maps/`` and write the manifest; return it.

    Regenerating is deterministic, so a resumed suite rewrites identical files. If a layout's
    content differs from the manifest's hash while records of it exist (the generator changed
    since they were run), nothing is overwritten and ``ValueError`` says so: mixing runs on two
    different maps under one name would corrupt the table.

    Raises:
        ValueError: an unknown family or configuration, ``seeds < 1``, a changed layout.
    """
    from semnav_env.semantics import layouts, load_scenario

    known = families()
    names = tuple(family_names) if family_names else known
    unknown = [f for f in names if f not in known]
    if unknown:
        raise ValueError(f"unknown layout families {unknown}; use some of {known}")
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    for configuration in configurations:
        validate_configuration(configuration)

    results = Path(results)
    maps = results / MAPS_DIR
    previous = load_manifest(results)
    recorded = {Path(r.scenario).name for r in load_records(results)}
    entries: list[LayoutEntry] = []
    # Written to a scratch folder first, checked against the manifest, then moved into maps/.
    results.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=results, prefix=".maps-") as scratch:
        scratch_dir = Path(scratch)
        for family in names:
            for seed in range(seeds):
                layout = layouts.generate_layout(family, seed, robots=robots)
                toml = Path(layouts.write_layout(layout, scratch_dir))
                scenario = load_scenario(toml)
                entries.append(
                    LayoutEntry(
                        family=family,
                        seed=seed,
                        scenario_file=toml.name,
                        robots=len(scenario.routes),
                        sha256=_digest(toml, Path(scenario.map_path)),
                    )
                )
        files = [e.scenario_file for e in entries]
        duplicates = sorted({f for f in files if files.count(f) > 1})
        if duplicates:
            raise ValueError(f"layouts of different (family, seed) share file names {duplicates}")
        if previous is not None:
            before = {e.scenario_file: e for e in previous.layouts}
            changed = [
                e.scenario_file
                for e in entries
                if e.scenario_file in before
                and e.scenario_file in recorded
                and before[e.scenario_file].sha256 != e.sha256
            ]
            if changed:
                raise ValueError(
                    f"{results}: layouts {changed} differ from the ones their recorded runs used "
                    "(the generator changed?); use a new --results folder or remove those records"
                )
        maps.mkdir(parents=True, exist_ok=True)
        for path in scratch_dir.iterdir():
            shutil.copy2(path, maps / path.name)
    for entry in entries:
        # The scenario must name its map relative to itself, or the copy points into scratch.
        map_path = Path(load_scenario(maps / entry.scenario_file).map_path)
        if not map_path.is_file() or map_path.resolve().parent != maps.resolve():
            raise ValueError(f"{maps / entry.scenario_file}: its map {map_path} is not beside it")
    manifest = Manifest(
        families=names,
        seeds=seeds,
        configurations=tuple(configurations),
        robots=robots,
        layouts=tuple(entries),
    )
    (maps / MANIFEST_FILE).write_text(
        json.dumps(manifest.to_dict(), indent=1) + "\n", encoding="utf-8"
    )
    return manifest


def _digest(*paths: Path) -> str:
    h = hashlib.sha256()
    for path in paths:
        h.update(path.read_bytes())
    return h.hexdigest()
