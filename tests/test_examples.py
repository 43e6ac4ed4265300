"""The example scripts run (each is a ``main()`` that returns what it printed as data)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_run_configurations_runs_every_configuration():
    summaries = _load("run_configurations").main(["--scenario", "scenario2", "--max-cycles", "12"])
    assert set(summaries) == {"never", "always", "dynamic", "distance"}
    # Always puts both agents in one set; never keeps them apart.
    assert summaries["always"]["sets (avg count / size)"] == "1.00 / 2.00"
    assert summaries["never"]["sets (avg count / size)"] == "2.00 / 1.00"


def test_custom_policy_drives_through_the_same_loop():
    summary = _load("custom_policy").main(["--scenario", "scenario1"])
    assert summary["T_mpc [ms] min/avg/max"] == "–"  # no MPC telemetry from a heuristic
    done, total = map(int, summary["completed agents"].split("/"))
    assert total == 2 and done >= 1  # pure pursuit reaches goals in the open grid


@pytest.mark.slow
def test_sb3_policy_trains_and_evaluates():
    summary = _load("sb3_policy").main(["--timesteps", "512", "--max-cycles", "40"])
    assert (summary["scenario"], summary["configuration"], summary["seed"]) == (
        "scenario1",
        "ppo",
        0,
    )
    done, total = map(int, summary["completed agents"].split("/"))
    assert total == 2 and 0 <= done <= total
    # The episode ran to its end through the policy loop: completed within the 40 cycles, or
    # not every agent completed (then there is no task time).
    steps = summary["task time [steps]"]
    assert (done == total and 1 <= steps <= 40) or (done < total and steps is None)
    assert summary["T_mpc [ms] min/avg/max"] == "–"  # a network, not an MPC
    assert summary["failed set-solves"] == 0
