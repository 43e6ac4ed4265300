"""Collection set-up for the doctest paths (``--doctest-modules`` imports every module).

Modules that exist only for an optional dependency are left out where it is not installed, so
that the base-dependency leg of CI (``.ci/run``) collects the rest; their tests skip on their
own (``pytest.importorskip``, naming the extra).
"""

from __future__ import annotations

import importlib.util

import pytest

collect_ignore: list[str] = []
if importlib.util.find_spec("do_mpc") is None:  # the test extra's do-mpc reference solver
    collect_ignore.append("controllers/mpc/dompc_reference.py")

# Doctests that run an optional dependency: (doctest name, the module it needs, its extra).
_DOCTEST_NEEDS = {
    "semnav_env.render.save_video": ("imageio", "video"),
    "training.navigation.make_vec_env": ("supersuit", "rl"),
    "training.navigation.sb3_vec_env": ("supersuit", "rl"),
}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        need = _DOCTEST_NEEDS.get(item.name)
        if need is not None and importlib.util.find_spec(need[0]) is None:
            item.add_marker(pytest.mark.skip(reason=f"needs {need[0]} (the {need[1]} extra)"))
