"""Packaging: licence, type marker, version, changelog, and what the wheel ships (issue 17)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

import semnav_env

ROOT = Path(__file__).resolve().parents[1]


def test_licence_file_matches_pyproject():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT"
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")


def test_one_minimum_python_for_the_package_the_linter_and_the_type_checker():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    minimum = config["project"]["requires-python"].removeprefix(">=").strip()
    assert tuple(map(int, minimum.split("."))) >= (3, 11)  # enum.StrEnum, tomllib
    assert config["tool"]["ruff"]["target-version"] == "py" + minimum.replace(".", "")
    assert config["tool"]["mypy"]["python_version"] == minimum


@pytest.mark.parametrize("package", ["semnav_env", "semnav_bench", "controllers"])
def test_packages_are_typed(package):
    assert (ROOT / package / "py.typed").is_file()


def test_version_is_the_distribution_version_and_in_the_changelog():
    assert semnav_env.__version__ == metadata.version("semnav")
    assert f"## [{semnav_env.__version__}]" in (ROOT / "CHANGELOG.md").read_text()


def test_readme_names_the_registry_id_and_the_single_agent_env():
    readme = (ROOT / "README.md").read_text()
    assert "semnav_v0" in readme and "single_agent_env" in readme


@pytest.mark.slow
def test_wheel_ships_maps_not_pictures_and_runs_from_its_files(tmp_path):
    """Build the wheel (pip, build isolation: about 10 s), then import from its unpacked files."""
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "-q",
            "-w",
            str(tmp_path / "dist"),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.skip(f"could not build the wheel here: {done.stderr[-500:]}")
    (wheel,) = (tmp_path / "dist").glob("semnav-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert not [n for n in names if n.endswith(".png")], "README pictures in the wheel"
    for name in (
        "semnav_env/maps/warehouse.ttl",
        "semnav_env/maps/scenario3.toml",
        "semnav_env/py.typed",
        "controllers/models/rl_navigation.zip",
    ):
        assert name in names
    assert any(n.endswith("dist-info/licenses/LICENSE") for n in names)
    unpacked = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(unpacked)
    code = (
        f"import semnav_env; assert semnav_env.__file__.startswith({str(unpacked)!r}); "
        "e = semnav_env.parallel_env('scenario3'); e.reset(seed=0); print(e.state().shape)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(unpacked)),
        check=True,
    )
    assert out.stdout.strip() == "(37,)"
