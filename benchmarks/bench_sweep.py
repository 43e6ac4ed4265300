"""The paper's sweep cells, old tree against new, interleaved run by run (issue 14's
no-regression target).

``python benchmarks/bench_sweep.py --trees OLD NEW [--scenarios scenario3 scenario4]
[--configurations dynamic always] [--runs 25]`` keeps one child process per tree
(``PYTHONPATH=<tree>``) and, for every scenario, configuration and seed, runs the episode in
both, back to back, alternating which goes first, so that the two runs of a pair share the
machine's load. Per cell it prints, for each tree, the runs that did not complete, the runs with
a failed solve and with a collision, and the median solve per step (the max over sets, all
steps of all runs pooled); then new/old of that median and the median and range of the per-run
ratios. Make the trees with ``git worktree add --detach DIR COMMIT``.

A scenario may be a path with ``{seed}`` in it, filled with each run's seed: a generated layout
family, run ``k`` on layout seed ``k`` as in ``semnav bench --suite layouts``
(``--scenarios 'results/layouts/maps/junctions_s{seed}.toml' --configurations dynamic``).

Timings are wall clock on whatever machine runs it; compare the ratio, not the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import IO, Any


def _episode(scenario: str, configuration: str, seed: int) -> dict[str, Any]:
    from semnav_bench.metrics import collided
    from semnav_bench.rollout import EpisodeRecord
    from semnav_bench.sweep import Job, run_job

    record = EpisodeRecord.from_dict(
        run_job(Job(scenario=scenario, configuration=configuration, seed=seed))
    )
    return {
        "completed": len(record.completion_step) == len(record.agents),
        "collided": collided(record),
        "failed_solves": len(record.solver_failures),
        "solve_ms": [1e3 * t for t in record.solve_time_max_s],
    }


def _child() -> None:
    """Serve jobs, one JSON line in, one out, until stdin closes."""
    for line in sys.stdin:
        job = json.loads(line)
        print(json.dumps(_episode(job["scenario"], job["configuration"], job["seed"])), flush=True)


class _Tree:
    def __init__(self, root: Path) -> None:
        self.root = root
        env = {**os.environ, "PYTHONPATH": str(root.resolve())}
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--child"],
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def run(self, scenario: str, configuration: str, seed: int) -> dict[str, Any]:
        stdin, stdout = self.proc.stdin, self.proc.stdout
        assert stdin is not None and stdout is not None
        job = {"scenario": scenario, "configuration": configuration, "seed": seed}
        stdin.write(json.dumps(job) + "\n")
        stdin.flush()
        line = stdout.readline()
        if not line:
            raise SystemExit(f"{self.root}: the run {job} failed (see the error above)")
        return dict(json.loads(line))

    def close(self) -> None:
        stdin: IO[str] | None = self.proc.stdin
        if stdin is not None:
            stdin.close()
        self.proc.wait()


def _summary(runs: list[dict[str, Any]]) -> tuple[str, float]:
    solve = [t for r in runs for t in r["solve_ms"]]
    if not solve:
        raise SystemExit("no solve times recorded: nothing to compare")
    med = statistics.median(solve)
    text = (
        f"incomplete {sum(not r['completed'] for r in runs)}, "
        f"failed-solve runs {sum(r['failed_solves'] > 0 for r in runs)}, "
        f"collision runs {sum(r['collided'] for r in runs)}, median solve {med:.2f} ms"
    )
    return text, med


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trees", nargs=2, metavar=("OLD", "NEW"), type=Path)
    parser.add_argument("--scenarios", nargs="+", default=["scenario3", "scenario4"])
    parser.add_argument("--configurations", nargs="+", default=["dynamic", "always"])
    parser.add_argument("--runs", type=int, default=25)
    parser.add_argument("--seed", type=int, default=0, help="seed of the first run")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child()
        return 0
    if args.trees is None:
        parser.error("--trees OLD NEW is required")
    for tree in args.trees:
        if not (tree / "semnav_env").is_dir():
            parser.error(f"--trees: {tree} is not a semnav source tree (no semnav_env/)")
    trees = [_Tree(t) for t in args.trees]
    try:
        for scenario in args.scenarios:
            for configuration in args.configurations:
                runs: list[list[dict[str, Any]]] = [[], []]
                for k in range(args.runs):
                    order = (0, 1) if k % 2 == 0 else (1, 0)
                    for i in order:
                        seed = args.seed + k
                        name = scenario.format(seed=seed)
                        runs[i].append(trees[i].run(name, configuration, seed))
                (old_text, old), (new_text, new) = (_summary(r) for r in runs)
                ratios = [
                    statistics.median(b["solve_ms"]) / statistics.median(a["solve_ms"])
                    for a, b in zip(*runs, strict=True)
                    if a["solve_ms"] and b["solve_ms"]
                ]
                print(f"{scenario} {configuration}, {args.runs} runs")
                print(f"  old {args.trees[0]}: {old_text}")
                print(f"  new {args.trees[1]}: {new_text}")
                print(
                    f"  new/old median solve {new / old:.3f}; per run median "
                    f"{statistics.median(ratios):.3f}, range {min(ratios):.3f}..{max(ratios):.3f}",
                    flush=True,
                )
    finally:
        for tree in trees:
            tree.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
