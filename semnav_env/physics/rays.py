"""Ray casting and point-segment distances against the walls' and obstacles' segments.

:func:`ray_cast` tests every segment; :class:`_StaticGrid` gives the same numbers from
per-cell candidate lists of the static segments (what the env's range readings use).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from semnav_env.physics.compiled import jit as _jit
from semnav_env.semantics.model import Boundary

_RAY_CELL_M = 0.5  # cell of the ray-casting candidate lists [m]


def boundary_segments(boundary: Boundary) -> list[tuple[float, float, float, float]]:
    """The outline of a boundary as segments ``(x0, y0, x1, y1)`` (closed rings wrap around)."""
    pts = list(boundary.vertices)
    if boundary.closed and len(pts) > 2:
        pts.append(pts[0])
    return [(*pts[i], *pts[i + 1]) for i in range(len(pts) - 1)]


def ray_cast(
    origins: np.ndarray, angles: np.ndarray, segments: np.ndarray, max_range: float
) -> np.ndarray:
    """Ray casting of ``(n, k)`` rays against ``(m, 4)`` segments.

    Gives the same distances as pymunk's ``segment_query_first`` on zero-radius segments
    (tests check it) without ``n * k`` Python-level queries. :meth:`PhysicsWorld.ranges` gets
    the same numbers faster from a precomputed grid of candidate segments.

    Args:
        origins: ``(n, 2)`` ray origins.
        angles: ``(n, k)`` world-frame ray angles, radians.
        segments: ``(m, 4)`` segments ``x0, y0, x1, y1``.
        max_range: Range returned when nothing is hit, metres.

    Returns:
        ``(n, k)`` distances in ``[0, max_range]``.

    Example:
        >>> import numpy as np
        >>> ray_cast(np.zeros((1, 2)), np.array([[0.0, math.pi]]),
        ...          np.array([[2.0, -1.0, 2.0, 1.0]]), 4.0).tolist()
        [[2.0, 4.0]]
    """
    m = segments.shape[0]
    # One "cell" whose candidates are all the segments, and every origin in it.
    return _cast(
        np.asarray(origins, float),
        np.asarray(angles, float),
        _edge_columns(segments),
        np.array([0, m], dtype=np.int64),
        np.arange(m, dtype=np.int32),
        np.zeros(len(origins), dtype=np.int64),
        float(max_range),
    )


def _edge_columns(segments: np.ndarray) -> np.ndarray:
    """``(4, m)`` rows ``x0, y0, x1 - x0, y1 - y0`` of the segments (edge form, computed
    once)."""
    out: np.ndarray = np.array(segments, dtype=float).reshape(-1, 4).T.copy()
    out[2:4] -= out[0:2]
    return out


@_jit
def _cast(
    origins: np.ndarray,
    angles: np.ndarray,
    edges: np.ndarray,
    starts: np.ndarray,
    ids: np.ndarray,
    rows: np.ndarray,
    max_range: float,
) -> np.ndarray:
    """Distances ``(n, k)`` of rays ``angles`` from ``origins``; origin ``i`` tests the
    segments ``ids[starts[c]:starts[c + 1]]`` (columns of ``edges``, :func:`_edge_columns`) of
    its cell row ``c = rows[i]`` (compressed rows: only cells with candidates are stored).

    A hit needs ``t >= 0`` along the ray and ``0 <= u <= 1`` along the segment; NaN (parallel
    rays, 0/0) fails every comparison, so it never hits.
    """
    n, k = angles.shape
    out = np.empty((n, k))
    for i in range(n):
        ox, oy = origins[i, 0], origins[i, 1]
        c = rows[i]
        lo, hi = starts[c], starts[c + 1]
        for r in range(k):
            dx, dy = math.cos(angles[i, r]), math.sin(angles[i, r])
            best = max_range
            for j in range(lo, hi):
                s = ids[j]
                qx, qy = edges[0, s] - ox, edges[1, s] - oy
                ex, ey = edges[2, s], edges[3, s]
                inv = 1.0 / (dx * ey - dy * ex)
                t = (qx * ey - qy * ex) * inv  # along the ray
                u = (qx * dy - qy * dx) * inv  # along the segment
                if t >= 0.0 and u >= 0.0 and u <= 1.0 and t < best:
                    best = t
            out[i, r] = best
    return out


@_jit
def _grid_rows(
    origins: np.ndarray, x0: float, y0: float, h: float, nx: int, ny: int, keys: np.ndarray
) -> np.ndarray:
    """The stored row of each origin's grid cell (binary search of its key ``ix * ny + iy``
    in the sorted ``keys``); ``len(keys)``, an empty row, outside the grid or for a cell that
    holds no candidate."""
    rows = np.empty(origins.shape[0], dtype=np.int64)
    empty = keys.shape[0]
    for i in range(origins.shape[0]):
        fx, fy = (origins[i, 0] - x0) / h, (origins[i, 1] - y0) / h
        rows[i] = empty
        if 0.0 <= fx < nx and 0.0 <= fy < ny:
            key = int(fx) * ny + int(fy)
            c = np.searchsorted(keys, key)
            if c < empty and keys[c] == key:
                rows[i] = c
    return rows


@_jit
def _near_pairs(
    segments: np.ndarray,
    x0: float,
    y0: float,
    h: float,
    nx: int,
    ny: int,
    reach: float,
    keys: np.ndarray,
    ids: np.ndarray,
    fill: bool,
) -> int:
    """The (cell key, segment) pairs of every cell whose centre is within ``reach`` of a
    segment, segment by segment; counts them, and with ``fill`` writes them to ``keys``/``ids``.

    Each segment only visits the cells of its bounding box grown by ``reach`` (rounded out
    by a cell), so the work and the output follow the segments' length, not the map's extent.
    The distance is :func:`_grid_distances`'s, operation for operation.
    """
    q = 0
    for s in range(segments.shape[0]):
        ax, ay, bx, by = segments[s, 0], segments[s, 1], segments[s, 2], segments[s, 3]
        ex, ey = bx - ax, by - ay
        ee = max(ex * ex + ey * ey, 1e-18)
        i0 = max(0, math.floor((min(ax, bx) - reach - x0) / h - 0.5))
        i1 = min(nx - 1, math.ceil((max(ax, bx) + reach - x0) / h - 0.5))
        j0 = max(0, math.floor((min(ay, by) - reach - y0) / h - 0.5))
        j1 = min(ny - 1, math.ceil((max(ay, by) + reach - y0) / h - 0.5))
        for i in range(i0, i1 + 1):
            cx = x0 + (i + 0.5) * h
            wx = cx - ax
            for j in range(j0, j1 + 1):
                wy = (y0 + (j + 0.5) * h) - ay
                u = min(max((wx * ex + wy * ey) / ee, 0.0), 1.0)
                if math.hypot(wx - u * ex, wy - u * ey) <= reach:
                    if fill:
                        keys[q] = i * ny + j
                        ids[q] = s
                    q += 1
    return q


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distances ``(n, m)`` from ``(n, 2)`` points to ``(m, 4)`` segments."""
    a = segments[None, :, 0:2]
    e = segments[None, :, 2:4] - a
    p = points[:, None, :]
    ee = np.maximum((e * e).sum(-1), 1e-18)
    u = np.clip(((p - a) * e).sum(-1) / ee, 0.0, 1.0)
    d = p - (a + u[..., None] * e)
    out: np.ndarray = np.sqrt((d * d).sum(-1))
    return out


def _grid_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """:func:`point_segment_distance` for many points: a loop over the segments keeps the
    temporaries at one column (10x faster than broadcasting the full ``(n, m, 2)`` block)."""
    out = np.empty((points.shape[0], segments.shape[0]))
    px, py = points[:, 0], points[:, 1]
    for j, (x0, y0, x1, y1) in enumerate(segments.tolist()):
        ex, ey = x1 - x0, y1 - y0
        wx, wy = px - x0, py - y0
        u = np.clip((wx * ex + wy * ey) / max(ex * ex + ey * ey, 1e-18), 0.0, 1.0)
        out[:, j] = np.hypot(wx - u * ex, wy - u * ey)
    return out


# Largest grid index range a ray table may span (cells per axis): beyond it cell keys
# ``ix * ny + iy`` could overflow int64. Maps that large are rejected by the loader's extent
# check (MapError) long before this; the guard keeps the kernel's arithmetic defined.
_MAX_GRID_CELLS_PER_AXIS = 2**30


@dataclass(frozen=True)
class _RayTable:
    """Compressed candidate lists of one ray range: the sorted keys ``ix * ny + iy`` of the
    cells that hold any candidate, and per stored cell ``c`` its segments
    ``ids[starts[c]:starts[c + 1]]`` in segment order (one extra empty row at the end stands
    for every other cell and every origin outside the grid)."""

    x0: float
    y0: float
    nx: int
    ny: int
    keys: np.ndarray  # (cells,) int64, sorted
    starts: np.ndarray  # (cells + 2,) int64
    ids: np.ndarray  # (pairs,) int32

    @property
    def nbytes(self) -> int:
        """Memory held by the table's arrays."""
        return self.keys.nbytes + self.starts.nbytes + self.ids.nbytes


class _StaticGrid:
    """Ray-casting lookup tables over the static segments, rebuilt when the geometry changes.

    Per ray range (built on first use), the candidate segments of each grid cell: those within
    the range plus the cell's half-diagonal of its centre -- a superset of what any ray from
    the cell can hit within range, so the ranges equal those cast against every segment.

    Only cells with candidates are stored (:class:`_RayTable`, compressed rows found by binary
    search), and each segment visits only the cells near it. Memory and build time therefore
    grow with the walls' total length (about ``(L + 2 R) 2 R / h^2`` cells per segment of
    length ``L``, ray range ``R``), not with the area of their bounding box: the dense
    ``cells x segments`` table this replaces needed 25 GiB for a 30 x 30 warehouse.
    """

    def __init__(self, segments: np.ndarray) -> None:
        self.segments = segments
        self._edges = _edge_columns(segments)
        self._rays: dict[float, _RayTable] = {}
        if segments.shape[0] == 0:
            self._bbox = None
            return
        xs, ys = segments[:, 0::2], segments[:, 1::2]
        self._bbox = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))

    def _ray_table(self, max_range: float) -> _RayTable:
        table = self._rays.get(max_range)
        if table is None:
            table = self._rays[max_range] = self._build(max_range)
        return table

    def _build(self, max_range: float) -> _RayTable:
        h = _RAY_CELL_M
        # The grid of the bounding box padded by the range (origins farther out see nothing):
        # the same cells, and so the same cell of each origin, as the dense table had.
        assert self._bbox is not None  # ranges() builds tables only for segments
        xmin, ymin, xmax, ymax = self._bbox
        x0, y0 = xmin - max_range, ymin - max_range
        nx = math.ceil((xmax + max_range - x0) / h) + 1
        ny = math.ceil((ymax + max_range - y0) / h) + 1
        if max(nx, ny) > _MAX_GRID_CELLS_PER_AXIS:
            raise ValueError(
                f"walls span {max(xmax - xmin, ymax - ymin):.3g} m, too far for "
                f"the ray-casting grid (at most {_MAX_GRID_CELLS_PER_AXIS * h:.3g} m)"
            )
        reach = max_range + h * math.sqrt(0.5) + 1e-9
        segs = np.ascontiguousarray(self.segments, dtype=float)
        args = (segs, x0, y0, h, nx, ny, reach)
        count = _near_pairs(*args, np.empty(0, np.int64), np.empty(0, np.int32), False)
        keys = np.empty(count, dtype=np.int64)
        ids = np.empty(count, dtype=np.int32)
        _near_pairs(*args, keys, ids, True)
        # Pairs come segment by segment; a stable sort by cell keeps each cell's candidates in
        # segment order, the order the dense table tested them in (equal ranges either way).
        order = np.argsort(keys, kind="stable")
        keys, ids = keys[order], ids[order]
        del order
        first = np.flatnonzero(np.diff(keys)) + 1 if count else np.zeros(0, np.int64)
        starts = np.concatenate(([0], first, [count, count])).astype(np.int64)
        cells = keys[starts[:-2]] if count else np.zeros(0, np.int64)
        return _RayTable(x0, y0, nx, ny, np.ascontiguousarray(cells), starts, ids)

    def ranges(self, origins: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
        """Same as :func:`ray_cast` against all segments, over each origin's cell list."""
        n, k = angles.shape
        if self._bbox is None or n == 0:
            return np.full((n, k), max_range)
        tab = self._ray_table(max_range)
        rows = _grid_rows(origins, tab.x0, tab.y0, _RAY_CELL_M, tab.nx, tab.ny, tab.keys)
        return _cast(origins, angles, self._edges, tab.starts, tab.ids, rows, float(max_range))
