"""benchmarks/bench_env.py: baselines are the installed ones, and a missing one is an error."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_env.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("bench_env", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_env"] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop("bench_env", None)


@pytest.mark.parametrize("missing", ["mpe2", "vmas"])
def test_a_missing_baseline_fails_loudly(bench, monkeypatch, capsys, missing):
    monkeypatch.setitem(sys.modules, missing, None)  # import raises ImportError
    with pytest.raises(bench.MissingBaseline, match=f"{missing} is not installed"):
        bench.run(["--seconds", "0.01", "--baselines", missing])
    assert bench.main(["--seconds", "0.01", "--baselines", missing]) == 2
    err = capsys.readouterr().err
    assert f"pip install {missing}" in err and "nan" not in err


def test_every_row_is_a_real_number(bench):
    pytest.importorskip("mpe2")
    pytest.importorskip("vmas")
    (results,) = bench.run(["--seconds", "0.05", "--vmas-batch", "1", "4"])
    assert [r.env.split()[0] for r in results] == ["semnav", "MPE2", "VMAS", "VMAS"]
    assert [r.batch for r in results] == [1, 1, 1, 4]
    assert all(r.agents == 4 for r in results)  # the same agent count everywhere
    assert all(math.isfinite(r.agent_steps_per_s) and r.agent_steps_per_s > 0 for r in results)
    assert "simple_spread_v4" in bench.table(results)
