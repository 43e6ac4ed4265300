"""Reset time and peak memory on generated warehouses of growing size (issue 16).

Run ``python benchmarks/bench_memory.py`` (default sizes 10 20 30 60; ``--sizes 10 30`` for
fewer). For each size N it generates the N x N grid warehouse of
``python -m semnav_env.semantics.generate`` (cached in ``--maps``), writes a two-robot
scenario on it, and in a fresh subprocess per (size, code version) measures:

* ``load_s``: loading and validating the map and building the env (``parallel_env``);
* ``reset_s``: the first ``env.reset(seed=0)`` (it builds the ray-casting table), after a
  warm-up on ``scenario1`` so that no numba compile time is counted;
* ``reset_mib``: tracemalloc's peak of the memory allocated during that reset (numpy arrays
  included), i.e. what the reset itself needs;
* ``peak_rss_mib``: the subprocess's peak resident set size (``ru_maxrss``) after the reset:
  everything, rdflib's graph included, i.e. the figure an out-of-memory killer sees;
* ``step_ms``: the mean of 20 random-action steps.

Baseline: the same measurement of the code at ``--baseline`` (default: the last commit with the
dense ray table), checked out in a ``git worktree`` (``--worktree``; created if missing, never
touching the working tree). The baseline runs under an address-space limit
(``--baseline-limit-gib``) and a time limit (``--baseline-timeout-s``); where it exceeds one, its
row says which (``MemoryError under the 8 GiB limit``, ``timed out after 300 s``). Any other
failure of either version -- a worktree that cannot be made, a crash, an import of the wrong
tree -- stops the script with a non-zero exit: no figure is ever left blank or NaN.
``--no-baseline`` skips it (and says so).

Example:
    python benchmarks/bench_memory.py --sizes 10 20 30 60
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The last commit whose ray-casting table was dense (cells x segments).
BASELINE_REV = "e583256"
# Two robots with the routes of the paper's scenario 1 (every N >= 4 warehouse has them).
_SCENARIO = """name = "bench_memory_{n}"
map = "{map}"
max_cycles = 50

[[agents]]
name = "robot_0"
route = ["H_0_0", "X_1_0", "V_1_0", "X_1_1", "H_1_1", "X_2_1", "V_2_1"]

[[agents]]
name = "robot_1"
route = ["H_1_3", "X_1_3", "V_1_2", "X_1_2", "H_0_2", "X_0_2", "V_0_1"]
"""
_RESOURCE_ERRORS = ("MemoryError", "ArrayMemoryError")


class BenchmarkError(RuntimeError):
    """A measurement that could not be made (the script exits non-zero)."""


def _child(root: Path, scenario: Path) -> None:
    """Measure one (code version, map) in this process; print one JSON line."""
    sys.path.insert(0, str(root))
    import tracemalloc

    import numpy as np

    import semnav_env

    if not Path(semnav_env.__file__).resolve().is_relative_to(root.resolve()):
        raise BenchmarkError(f"imported {semnav_env.__file__}, not the tree at {root}")
    warm = semnav_env.parallel_env("scenario1")  # numba kernels compiled / loaded from cache
    warm.reset(seed=0)
    warm.step({a: np.zeros(2, np.float32) for a in warm.agents})
    t0 = time.perf_counter()
    env = semnav_env.parallel_env(str(scenario))
    load_s = time.perf_counter() - t0
    tracemalloc.start()
    t0 = time.perf_counter()
    env.reset(seed=0)
    reset_s = time.perf_counter() - t0
    _, reset_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rng = np.random.default_rng(0)
    t0, steps = time.perf_counter(), 0
    for _ in range(20):
        if not env.agents:
            break
        env.step({a: rng.uniform([-0.5, -1.0], [1.0, 1.0]).astype(np.float32) for a in env.agents})
        steps += 1
    step_ms = (time.perf_counter() - t0) / max(steps, 1) * 1e3
    rss_kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    print(
        json.dumps(
            {
                "load_s": load_s,
                "reset_s": reset_s,
                "reset_mib": reset_peak / 2**20,
                "peak_rss_mib": rss_kib / 1024,
                "step_ms": step_ms,
            }
        )
    )


def _measure(root: Path, scenario: Path, limit_gib: float | None, timeout_s: float) -> dict | str:
    """The child's figures, or why the version could not run within the limits (a string);
    any other failure raises :class:`BenchmarkError`."""

    def limit() -> None:
        if limit_gib is not None:
            cap = int(limit_gib * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(root), str(scenario)]
    env = dict(os.environ, PYTHONPATH=str(root), NUMBA_NUM_THREADS="1")
    try:
        proc = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            preexec_fn=limit,
            env=env,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout_s:.0f} s"
    if proc.returncode == 0:
        return json.loads(proc.stdout.strip().splitlines()[-1])
    last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
    if limit_gib is not None and any(e in last for e in _RESOURCE_ERRORS):
        return f"MemoryError under the {limit_gib:g} GiB limit"
    if proc.returncode < 0 and limit_gib is not None:
        return f"killed by signal {-proc.returncode} under the {limit_gib:g} GiB limit"
    raise BenchmarkError(f"{root} on {scenario.name} failed (exit {proc.returncode}): {last}")


def _worktree(path: Path, rev: str) -> Path:
    """A checkout of ``rev`` at ``path`` (``git worktree add``; reused if it is at ``rev``)."""

    def git(*args: str, cwd: Path = ROOT) -> str:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=False)
        if out.returncode != 0:
            raise BenchmarkError(f"git {' '.join(args)} failed: {out.stderr.strip()}")
        return out.stdout.strip()

    want = git("rev-parse", f"{rev}^{{commit}}")
    if path.exists():
        have = git("rev-parse", "HEAD", cwd=path)
        if have != want:
            raise BenchmarkError(
                f"{path} is at {have[:10]}, not the baseline {want[:10]}; "
                f"remove it or pass another --worktree"
            )
        return path
    git("worktree", "add", "--detach", str(path), want)
    return path


def _scenario(maps: Path, n: int) -> Path:
    """The N x N warehouse and its two-robot scenario in ``maps`` (generated once)."""
    from semnav_env.semantics.generate import GridWarehouse

    maps.mkdir(parents=True, exist_ok=True)
    ttl = maps / f"warehouse{n}x{n}.ttl"
    if not ttl.exists():
        # The generator CLI's defaults: columns 9 m apart, rows 7 m apart.
        world = GridWarehouse(
            columns_x_m=tuple(1.0 + 9.0 * c for c in range(n)),
            rows_y_m=tuple(1.0 + 7.0 * r for r in range(n)),
        )
        tmp = ttl.with_suffix(".tmp")
        tmp.write_text(world.to_turtle())
        tmp.replace(ttl)
    toml = maps / f"warehouse{n}x{n}.toml"
    toml.write_text(_SCENARIO.format(n=n, map=ttl.name))
    return toml


def _fmt(row: dict | str) -> str:
    if isinstance(row, str):
        return row
    return (
        f"{row['load_s']:6.1f} s load, {row['reset_s']:6.2f} s reset, "
        f"{row['reset_mib']:7.1f} MiB reset, {row['peak_rss_mib']:7.0f} MiB peak RSS, "
        f"{row['step_ms']:5.2f} ms/step"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 30, 60])
    parser.add_argument(
        "--maps", type=Path, default=Path(tempfile.gettempdir()) / "semnav_bench_memory"
    )
    parser.add_argument("--baseline", default=BASELINE_REV, help="git revision of the baseline")
    parser.add_argument(
        "--worktree",
        type=Path,
        default=None,
        help="where the baseline is checked out (default: under --maps)",
    )
    parser.add_argument("--no-baseline", action="store_true", help="measure this tree only")
    parser.add_argument("--baseline-limit-gib", type=float, default=8.0)
    parser.add_argument("--baseline-timeout-s", type=float, default=300.0)
    parser.add_argument("--timeout-s", type=float, default=600.0, help="per run of this tree")
    parser.add_argument("--child", nargs=2, metavar=("ROOT", "SCENARIO"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(Path(args.child[0]), Path(args.child[1]))
        return 0
    if any(n < 4 for n in args.sizes):
        parser.error("--sizes must be >= 4 (the scenario's routes need a 4 x 4 grid)")
    base = None
    if not args.no_baseline:
        base = _worktree(args.worktree or args.maps / f"baseline-{args.baseline}", args.baseline)
    print(f"semnav reset benchmark, python {sys.version.split()[0]}, {os.cpu_count()} cpus")
    print(f"this tree: {ROOT}")
    print(f"baseline:  {base} ({args.baseline})" if base else "baseline:  not run (--no-baseline)")
    results = {}
    for n in args.sizes:
        toml = _scenario(args.maps, n)
        row = {"new": _measure(ROOT, toml, None, args.timeout_s)}
        if isinstance(row["new"], str):
            raise BenchmarkError(f"this tree failed on {n}x{n}: {row['new']}")
        if base is not None:
            row["baseline"] = _measure(base, toml, args.baseline_limit_gib, args.baseline_timeout_s)
        results[n] = row
        print(f"{n:3d}x{n:<3d} new:      {_fmt(row['new'])}", flush=True)
        if base is not None:
            print(f"        baseline: {_fmt(row['baseline'])}", flush=True)
    print(json.dumps({str(k): v for k, v in results.items()}))
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BenchmarkError as err:
        print(f"bench_memory: error: {err}", file=sys.stderr)
        sys.exit(1)
