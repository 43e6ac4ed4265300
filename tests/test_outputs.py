"""Default commands never write over committed files (issue 17).

Every example and default command runs, with small step options, in a copy of the checkout (its
tracked files as they are in the working tree, committed to a fresh git repository), with the
copy as the working directory and first on ``sys.path``; afterwards ``git status --porcelain``
of the copy must be empty (``/out/`` is git-ignored), i.e. no tracked file changed and no new
file appeared outside ``out/``. The default outputs must then be under ``out/``. Most commands
are marked slow (``-m slow`` runs them all).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def _git(cwd: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-c", "user.name=test", "-c", "user.email=test@example.org", *args],
        cwd=cwd,
        check=True,
        capture_output=True,
        text=True,
    ).stdout


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    copy = tmp_path_factory.mktemp("checkout")
    # Tracked and new (not ignored) files: the working tree as it is, not only HEAD.
    files = _git(ROOT, "ls-files", "-z", "--cached", "--others", "--exclude-standard").split("\0")
    for name in filter(None, files):
        src = ROOT / name
        if src.is_file():  # a tracked file deleted in the working tree is not copied
            (copy / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, copy / name)
    _git(copy, "init", "-q")
    _git(copy, "add", "-A")
    _git(copy, "commit", "-q", "-m", "snapshot")
    return copy


def _run(copy: Path, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(
        os.environ,
        PYTHONPATH=str(copy),
        SDL_VIDEODRIVER="dummy",
        MPLBACKEND="Agg",
        PYTHONDONTWRITEBYTECODE="1",
    )
    done = subprocess.run(
        [PY, *argv], cwd=copy, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert done.returncode == 0, f"{argv} failed:\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}"
    status = _git(copy, "status", "--porcelain")
    assert status == "", f"{' '.join(argv)} changed the checkout:\n{status}"
    return done


CLI = "from semnav_bench.cli import main; raise SystemExit(main())"

# (id, argv, files that must exist under the copy afterwards)
COMMANDS = [
    (
        "runtime_speed_limit",
        ["examples/runtime_speed_limit.py", "--max-cycles", "8", "--edit-step", "2"],
        [
            "out/pictures/runtime_speed_limit_before.png",
            "out/pictures/runtime_speed_limit_after.png",
        ],
    ),
    (
        "runtime_keep_out",
        ["examples/runtime_keep_out.py", "--max-cycles", "8", "--edit-step", "2"],
        ["out/pictures/runtime_keep_out_after.png"],
    ),
    (
        "runtime_obstacle",
        [
            "examples/runtime_obstacle.py",
            "--max-cycles",
            "10",
            "--add",
            "2",
            "--move",
            "4",
            "--remove",
            "8",
        ],
        ["out/pictures/runtime_obstacle_after.png"],
    ),
    ("run_configurations", ["examples/run_configurations.py", "--max-cycles", "4"], []),
    ("custom_policy", ["examples/custom_policy.py", "--max-cycles", "10"], []),
    ("sb3_policy", ["examples/sb3_policy.py", "--timesteps", "256", "--max-cycles", "20"], []),
    ("semnav_report", ["-c", CLI, "report", "results/bench"], ["out/results/bench/report.md"]),
    (
        "semnav_bench",
        [
            "-c",
            CLI,
            "bench",
            "--scenarios",
            "scenario1",
            "--configurations",
            "never",
            "--runs",
            "1",
            "--workers",
            "1",
        ],
        ["out/bench/records.jsonl", "out/bench/report.md"],
    ),
    (
        "semnav_run",
        ["-c", CLI, "run", "scenario1", "--coordination", "never"],
        ["out/scenario1_never_seed0.png"],
    ),
    (
        "train_navigation",
        ["-m", "training.navigation", "--smoke"],
        ["out/models/rl_navigation.zip", "out/training/rl_navigation.csv"],
    ),
    (
        "evaluate_navigation",
        [
            "-m",
            "training.navigation",
            "--evaluate",
            "--runs",
            "1",
            "--scenarios",
            "scenario1",
        ],
        ["out/training/rl_navigation_eval.json"],
    ),
    (
        "train_coordination",
        ["-m", "training.coordination", "--smoke"],
        ["out/models/coordination.npz", "out/training/coordination_smoke.csv"],
    ),
    (
        "bench_scale",
        ["benchmarks/bench_scale.py", "--quick", "--strategies", "never"],
        ["out/scale/scale.json"],
    ),
]
# Each command is a fresh interpreter (imports and JIT caches cost 5-10 s), so by default only
# one example and one bench command run; the whole list with -m slow (about 3 minutes).
FAST = {"runtime_obstacle", "semnav_report"}


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        pytest.param(argv, expected, id=name, marks=[] if name in FAST else [pytest.mark.slow])
        for name, argv, expected in COMMANDS
    ],
)
def test_default_command_leaves_committed_files_alone(checkout, argv, expected):
    _run(checkout, *argv)
    for name in expected:
        assert (checkout / name).is_file(), f"{' '.join(argv)} did not write {name}"


@pytest.mark.slow
def test_update_committed_is_the_explicit_way_back(checkout):
    # The flag does write into the committed folder: refreshing is possible, just not default.
    _run_update = [
        PY,
        "examples/runtime_speed_limit.py",
        "--max-cycles",
        "6",
        "--edit-step",
        "2",
        "--update-committed",
    ]
    env = dict(os.environ, PYTHONPATH=str(checkout), SDL_VIDEODRIVER="dummy", MPLBACKEND="Agg")
    subprocess.run(_run_update, cwd=checkout, env=env, check=True, capture_output=True)
    status = _git(checkout, "status", "--porcelain")
    assert "maps/pictures/runtime_speed_limit_after.png" in status
    _git(checkout, "checkout", "--", "maps/pictures")  # the copy's, for the other tests
    assert _git(checkout, "status", "--porcelain") == ""


def test_output_and_update_flag_together_are_an_error():
    from semnav_bench.outputs import choose_output

    with pytest.raises(ValueError, match="not both"):
        choose_output("x", default=Path("out/x"), committed="results/x", update_committed=True)
