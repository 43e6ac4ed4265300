"""Where a run came from: machine, commit, package versions (stored in every episode record).

A results folder can hold runs from several invocations (a resumed sweep, Ray workers on other
hosts), so each record carries its own provenance instead of the report guessing it afterwards.
"""

from __future__ import annotations

import functools
import os
import platform
import socket
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

# Distributions whose versions move the benchmark's figures (solver, physics, numerics, planners).
PACKAGES = (
    "semnav",
    "casadi",
    "piqp",
    "numpy",
    "numba",
    "pymunk",
    "shapely",
    "rdflib",
    "pettingzoo",
    "navground",
)


def machine_description() -> str:
    """CPU, cores, memory, OS and solver versions of the machine the figures came from."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory = ""
    try:
        pages = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        memory = f", {pages / 2**30:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        pass
    import casadi

    return (
        f"{cpu}, {os.cpu_count()} cores{memory}; {platform.system()} {platform.release()}; "
        f"Python {platform.python_version()}, CasADi {casadi.__version__}"
    )


def git_commit() -> str:
    """The checkout's commit, with ``+dirty`` when tracked files differ from it ("unknown" outside
    a git checkout). Dirty matters: the figures may come from uncommitted code."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if status else "")


def package_versions() -> dict[str, str]:
    """Installed versions of :data:`PACKAGES` (absent ones left out)."""
    versions = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return versions


@functools.lru_cache(maxsize=1)
def provenance() -> dict[str, Any]:
    """Host, machine, commit and package versions of this process (cached: one worker process
    runs many jobs, and the commit is read once per process, not per run)."""
    return {
        "host": socket.gethostname(),
        "machine": machine_description(),
        "commit": git_commit(),
        "packages": package_versions(),
    }
