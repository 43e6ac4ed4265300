"""Collection set-up for the doctest paths (``--doctest-modules`` imports every module).

Modules that exist only for an optional dependency are left out where it is not installed, so
that the base-dependency leg of CI (``.ci/run``) collects the rest; their tests skip on their
own (``pytest.importorskip``, naming the extra).
"""

from __future__ import annotations

import importlib.util

collect_ignore: list[str] = []
if importlib.util.find_spec("do_mpc") is None:  # the test extra's do-mpc reference solver
    collect_ignore.append("controllers/mpc/dompc_reference.py")
