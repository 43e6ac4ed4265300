"""The numba settings every compiled kernel of the physics shares."""

from __future__ import annotations

import numba

# The per-step numeric kernels are compiled (numba; cached on disk, so only the first run of a
# fresh checkout pays the compile). No fastmath: the IEEE operations are the ones plain Python
# and numpy do, so results are the same bit for bit. error_model="numpy": a float division by
# zero gives inf/NaN as in numpy (ray casting relies on it) instead of raising.
jit = numba.njit(cache=True, error_model="numpy")
