"""Numpy geometry of the MPC's constraints: convex pieces, separating hyperplanes, objectives.

Everything here is plain numpy so it can run every control step outside the solver:

* every relevant boundary (wall, obstacle, virtual boundary) and every inactive interface is cut
  into *convex pieces* (a convex polygon stays one piece; a non-convex polygon or a polyline
  becomes its edges) -- the separating-hyperplane constraint of the paper, eq. (10)-(12), needs
  convex sets;
* :func:`separating_hyperplanes` computes, for each predicted segment of an agent's previous
  (shifted) plan and each piece, the hyperplane with the largest separation. The fast formulation
  fixes these hyperplanes (linear constraints with parameters) instead of optimising ``a, b``;
* :func:`objective_lines` orients the objective lines so that the signed distance ``d`` is
  positive while the line is still ahead (see :mod:`controllers.mpc.formulations`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from semnav_env.semantics.model import Boundary, Interface, Objective, WorldModel

_EPS = 1e-9


def _next(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """``np.roll(a, -1, axis)`` (each vertex's successor) without its per-call overhead, which
    shows at the dozens of calls per control step."""
    n = a.shape[axis]
    return np.concatenate((a.take(range(1, n), axis), a.take([0], axis)), axis)


def _is_convex(ring: np.ndarray) -> bool:
    n = len(ring)
    if n <= 3:
        return True
    d1 = np.roll(ring, -1, axis=0) - ring
    d2 = np.roll(d1, -1, axis=0)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    cross = cross[np.abs(cross) > 1e-12]
    return bool(np.all(cross > 0) or np.all(cross < 0))


def element_pieces(element: Boundary | Interface) -> list[np.ndarray]:
    """Cut a boundary or an (inactive) interface into convex pieces, each an ``(V, 2)`` array.

    Example:
        >>> from semnav_env.semantics.model import Boundary, BoundaryKind
        >>> w = Boundary(name="w", kind=BoundaryKind.WALL, closed=True,
        ...              vertices=((0, 0), (1, 0), (1, 1), (0, 1)))
        >>> [p.shape for p in element_pieces(w)]
        [(4, 2)]
    """
    if isinstance(element, Interface):
        return [np.asarray(element.line, dtype=float)]
    verts = np.asarray(element.vertices, dtype=float)
    if element.closed:
        if len(verts) > 1 and np.allclose(verts[0], verts[-1]):
            verts = verts[:-1]
        if _is_convex(verts):
            return [verts]
        return [np.stack([verts[i], verts[(i + 1) % len(verts)]]) for i in range(len(verts))]
    return [verts[i : i + 2] for i in range(len(verts) - 1)]


def pad_pieces(pieces: Sequence[np.ndarray], n_slots: int, n_vertices: int) -> np.ndarray:
    """Stack pieces into ``(n_slots, n_vertices, 2)``; repeat the last vertex to pad a piece.

    Unused slots are NaN: callers turn them into inert constraints.
    """
    out = np.full((n_slots, n_vertices, 2), np.nan)
    for s, p in enumerate(pieces):
        out[s, : len(p)] = p
        out[s, len(p) :] = p[-1]
    return out


def _closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Closest point to ``p`` on segment ``[a, b]`` (broadcasting over leading axes)."""
    ab = b - a
    den = np.sum(ab * ab, axis=-1, keepdims=True)
    t = np.clip(np.sum((p - a) * ab, axis=-1, keepdims=True) / np.maximum(den, _EPS), 0.0, 1.0)
    return np.asarray(a + t * ab)


def separating_hyperplanes(
    seg_start: np.ndarray, seg_end: np.ndarray, pieces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Best separating hyperplane between each path segment and each convex piece.

    Args:
        seg_start: ``(K, 2)`` start points of the agent's predicted segments.
        seg_end: ``(K, 2)`` end points.
        pieces: ``(S, V, 2)`` convex pieces (NaN slots are ignored: normal 0, support -inf).

    Returns:
        ``(normal (K, S, 2), support (K, S), separation (K, S))``: the unit normal ``n`` points
        from the piece towards the agent, ``support = max_v n·v`` over the piece's vertices, so
        the constraint ``n·p >= support + r`` keeps a disc of radius ``r`` at ``p`` clear of the
        whole piece (paper eq. (10)-(12) with ``a = -n``, ``b = -support``). ``separation`` is
        ``min(n·start, n·end) - support`` (the Euclidean distance when they do not intersect).

    Candidates are the closest-point direction (optimal when separated), the piece's edge
    normals and the segment's normal, both signs (the least-penetrating axis when the guess
    intersects the piece); the candidate with the largest separation wins.

    Example:
        >>> wall = np.array([[[0.0, -1.0], [1.0, -1.0], [1.0, -0.8], [0.0, -0.8]]])
        >>> n, s, sep = separating_hyperplanes(np.zeros((1, 2)), np.array([[1.0, 0.0]]), wall)
        >>> np.round(n[0, 0], 6).tolist(), round(float(sep[0, 0]), 6)
        ([0.0, 1.0], 0.8)
    """
    n, sup, sep = separating_hyperplanes_batch(seg_start[None], seg_end[None], pieces[None])
    return n[0], sup[0], sep[0]


def separating_hyperplanes_batch(
    seg_start: np.ndarray, seg_end: np.ndarray, pieces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`separating_hyperplanes` for ``B`` agents at once (one numpy pass per step).

    Shapes: ``seg_start, seg_end (B, K, 2)``, ``pieces (B, S, V, 2)``, or ``(B, K, S, V, 2)``
    for pieces that differ per segment (moving obstacles) -> ``normal (B, K, S, 2)``,
    ``support (B, K, S)``, ``separation (B, K, S)``.

    A segment clear of a convex piece is best separated along the direction between their
    closest points, by their distance; only the (rare) agents with a segment touching or
    overlapping a piece go through the search over the axis candidates.
    """
    if pieces.ndim == 4:
        pieces = pieces[:, None]  # (B,1,S,V,2): the same for every segment
    normal, sep, overlap = _closest_directions(seg_start, seg_end, pieces)
    support = _support(normal, pieces)
    rows = np.flatnonzero(overlap.any(axis=(1, 2)))
    if rows.size:
        n_ax, sup_ax, sep_ax = _axis_hyperplanes(
            seg_start[rows], seg_end[rows], pieces[rows], normal[rows]
        )
        m = overlap[rows]
        normal[rows] = np.where(m[..., None], n_ax, normal[rows])
        support[rows] = np.where(m, sup_ax, support[rows])
        sep[rows] = np.where(m, sep_ax, sep[rows])
    unused = np.isnan(pieces[:, :, :, 0, 0])  # (B,K|1,S)
    normal = np.where(unused[..., None], 0.0, normal)
    support = np.where(unused, -np.inf, support)
    sep = np.where(unused, np.inf, sep)
    return normal, support, sep


def _support(normal: np.ndarray, pieces: np.ndarray) -> np.ndarray:
    """``max_v n·v`` ``(B, K, S)`` of normals ``(B, K, S, 2)`` over pieces ``(B, K|1, S, V, 2)``
    (NaN slots count as the origin; callers mask them)."""
    verts = np.nan_to_num(pieces)
    return np.asarray(
        (normal[..., 0, None] * verts[..., 0] + normal[..., 1, None] * verts[..., 1]).max(-1)
    )


def _closest_directions(
    seg_start: np.ndarray, seg_end: np.ndarray, pieces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per segment ``(B, K)`` and piece ``(B, K|1, S, V, 2)``: the unit direction
    ``(B, K, S, 2)`` from the piece's closest point towards the segment, their distance
    ``(B, K, S)`` (inf for NaN slots), and whether they overlap ``(B, K, S)``: the segment
    crosses an edge, touches the piece or starts inside a polygon (then the direction means
    nothing).

    Written on x and y components: numpy's reductions over a last axis of 2 cost more than the
    arithmetic here.
    """
    B, K, S = seg_start.shape[0], seg_start.shape[1], pieces.shape[2]
    ax, ay = seg_start[:, :, None, None, 0], seg_start[:, :, None, None, 1]  # (B,K,1,1)
    sx, sy = seg_end[:, :, None, None, 0] - ax, seg_end[:, :, None, None, 1] - ay
    px, py = pieces[..., 0], pieces[..., 1]  # (B,K|1,S,V)
    ex, ey = _next(px) - px, _next(py) - py
    ee = np.maximum(ex * ex + ey * ey, _EPS)
    ss = np.maximum(sx * sx + sy * sy, _EPS)
    wx, wy = ax - px, ay - py  # segment start relative to each vertex, (B,K,S,V)
    # The closest points of two segments are among four point-segment tests; each difference
    # points from the piece towards the segment.
    diffs = []
    for qx, qy in ((wx, wy), (wx + sx, wy + sy)):  # the segment's ends against each edge
        t = np.clip((qx * ex + qy * ey) / ee, 0.0, 1.0)
        diffs.append((qx - t * ex, qy - t * ey))
    for vx, vy in ((-wx, -wy), (ex - wx, ey - wy)):  # each edge's ends against the segment
        t = np.clip((vx * sx + vy * sy) / ss, 0.0, 1.0)
        diffs.append((t * sx - vx, t * sy - vy))
    dx = np.stack([d[0] for d in diffs], axis=-1).reshape(B, K, S, -1)
    dy = np.stack([d[1] for d in diffs], axis=-1).reshape(B, K, S, -1)
    d2 = dx * dx + dy * dy
    d2 = np.where(np.isnan(d2), np.inf, d2)
    idx = np.argmin(d2, axis=-1)[..., None]
    dist = np.sqrt(np.take_along_axis(d2, idx, axis=-1)[..., 0])
    inv = 1.0 / np.maximum(dist, _EPS)
    normal = np.stack(
        (
            np.take_along_axis(dx, idx, axis=-1)[..., 0] * inv,
            np.take_along_axis(dy, idx, axis=-1)[..., 0] * inv,
        ),
        axis=-1,
    )
    touching = dist <= 1e-6
    normal[touching] = 0.0
    with np.errstate(invalid="ignore"):
        # Sides of the segment's ends w.r.t. each edge's line, and of each edge's ends w.r.t.
        # the segment's line: opposite on both means the two cross.
        side_a = ex * wy - ey * wx
        side_b = ex * (wy + sy) - ey * (wx + sx)
        side_v0 = sy * wx - sx * wy
        side_v1 = sy * (wx - ex) - sx * (wy - ey)
        crossing = np.any((side_a * side_b < 0.0) & (side_v0 * side_v1 < 0.0), axis=-1)
        real = ex * ex + ey * ey > _EPS  # padding repeats the last vertex
        inside = np.all((side_a > 0.0) | ~real, axis=-1) | np.all((side_a < 0.0) | ~real, axis=-1)
    polygon = np.sum(real, axis=-1) >= 3
    return normal, dist, touching | crossing | (inside & polygon)


def _axis_hyperplanes(
    seg_start: np.ndarray, seg_end: np.ndarray, pieces: np.ndarray, n_closest: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The best of the closest-point direction, the piece's edge normals and the segment's
    normal, both signs: the least-penetrating axis where a segment overlaps a piece."""
    B, K = seg_start.shape[:2]
    pieces = np.broadcast_to(pieces, (B, K, *pieces.shape[2:]))  # (B,K,S,V,2)
    edges = _next(pieces, axis=3) - pieces
    en = np.stack([edges[..., 1], -edges[..., 0]], axis=-1)
    en = en / np.maximum(np.linalg.norm(en, axis=-1, keepdims=True), _EPS)
    sd = seg_end - seg_start
    sn = np.stack([sd[..., 1], -sd[..., 0]], axis=-1)
    sn = sn / np.maximum(np.linalg.norm(sn, axis=-1, keepdims=True), _EPS)
    sn = np.broadcast_to(sn[:, :, None, None, :], (B, K, pieces.shape[2], 1, 2))
    cand = np.concatenate([n_closest[:, :, :, None, :], en, -en, sn, -sn], axis=3)  # (B,K,S,C,2)
    valid = np.linalg.norm(cand, axis=-1) > 0.5
    support = np.einsum("bksci,bksvi->bkscv", cand, np.nan_to_num(pieces)).max(axis=-1)
    pa = np.einsum("bksci,bki->bksc", cand, seg_start)
    pb = np.einsum("bksci,bki->bksc", cand, seg_end)
    score = np.where(valid, np.minimum(pa, pb) - support, -np.inf)
    best = np.argmax(score, axis=-1)
    normal = np.take_along_axis(cand, best[..., None, None], axis=3)[:, :, :, 0]
    sup = np.take_along_axis(support, best[..., None], axis=3)[..., 0]
    sep = np.take_along_axis(score, best[..., None], axis=3)[..., 0]
    return normal, sup, sep


def pair_hyperplanes(
    rel_start: np.ndarray,
    rel_end: np.ndarray,
    tie_break: np.ndarray | None = None,
    chain_below: float = 0.0,
) -> np.ndarray:
    """Unit normals separating a relative path segment ``p_i - p_j`` from the origin.

    Linearises the agent-agent constraint ``||p_i - p_j|| >= 2 r`` (paper, after eq. (12)) as
    ``n·(p_i - p_j) >= 2 r``, conservative for a unit ``n``.

    Args:
        rel_start: ``(K, 2)`` relative positions at the segment starts.
        rel_end: ``(K, 2)`` at the segment ends.
        tie_break: ``(2,)`` direction used when everything is degenerate.
        chain_below: where the guessed segment passes closer than this to the origin (the
            guesses overlap), keep the previous segment's normal so the side does not flip.

    Returns:
        ``(K, 2)`` unit normals.
    """
    q = _closest_on_segment(np.zeros_like(rel_start), rel_start, rel_end)
    nq = np.linalg.norm(q, axis=-1)
    n = q / np.maximum(nq, _EPS)[:, None]
    if tie_break is None:
        tie_break = np.array([1.0, 0.0])
    s0 = rel_start[0]
    first = s0 / np.linalg.norm(s0) if np.linalg.norm(s0) > 1e-6 else tie_break
    bad = nq < max(chain_below, 1e-6)
    if bad[0]:
        n[0] = first
    for k in range(1, len(n)):
        if bad[k]:
            n[k] = n[k - 1]
    return np.asarray(n)


def points_in_polygon(points: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test: ``points (M, 2)``, ``ring (V, 2)`` -> ``(M,)`` bool."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = ring[:, 0][None], ring[:, 1][None]
    x1, y1 = _next(ring[:, 0])[None], _next(ring[:, 1])[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return np.asarray(np.sum(crosses & (x < xint), axis=1) % 2 == 1)


def objective_line(
    objective: Objective, from_area: str, world: WorldModel
) -> tuple[np.ndarray, float]:
    """Oriented objective line ``(n, c)``: ``d(p) = c - n·p`` is the signed distance of ``p``.

    Sign convention (paper eq. (9) leaves it open): ``n`` is the unit normal pointing from
    ``from_area`` into the next area of the route, so ``d > 0`` while the line is still ahead
    and ``d`` decreases as the agent progresses. With ``Q, q > 0`` the cost ``Q d² + q d``
    then decreases with progress down to its minimum at ``d = -q / (2Q)`` (5 m past the line
    with Table I's values), i.e. the terminal state is always pulled across the line.
    """
    p0, p1 = (np.asarray(p, dtype=float) for p in objective.line)
    t = p1 - p0
    n = np.array([t[1], -t[0]]) / max(float(np.linalg.norm(t)), _EPS)
    interface = world.interfaces[objective.interface]
    to_area = interface.other_area(from_area)
    ahead = np.mean(np.asarray(world.areas[to_area].polygon) @ n) - np.mean(
        np.asarray(world.areas[from_area].polygon) @ n
    )
    if ahead < 0:
        n = -n
    return n, float(n @ p0)


def consistent_hyperplanes(
    positions: np.ndarray,
    pieces: np.ndarray,
    segments: bool = True,
    r_hard: float = 0.0,
    offsets: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Hyperplanes along a guessed path ``positions (N+1, 2)``, one per prediction segment.

    Like :func:`separating_hyperplanes`, but where the guess penetrates a piece the normal of
    the previous segment is kept (starting from the current position, which is outside), and
    likewise where the normal flips to the far side from one segment to the next, so a
    guess that cut through a thin wall or slipped round the end of an interface segment does
    not flip the side the agent must stay on between two consecutive steps (which would make
    the linearised problem infeasible).

    ``offsets (N+1, S, 2)``: where each piece will have moved by the time of each position
    (moving obstacles; 0 at position 0). A segment's hyperplane then supports the piece at
    both of the segment's ends, so both ends are constrained against where the piece is then.

    Returns:
        ``(normal (N, S, 2), support (N, S))``.
    """
    off = None if offsets is None else offsets[None]
    n, sup = consistent_hyperplanes_batch(positions[None], pieces[None], segments, r_hard, off)
    return n[0], sup[0]


def consistent_hyperplanes_batch(
    positions: np.ndarray,
    pieces: np.ndarray,
    segments: bool = True,
    r_hard: float = 0.0,
    offsets: np.ndarray | None = None,
    push_to: np.ndarray | float | None = None,
    braking: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`consistent_hyperplanes` for ``B`` agents at once: ``positions (B, N+1, 2)``,
    ``pieces (B, S, V, 2)``, ``offsets (B, N+1, S, 2)`` or None -> ``normal (B, N, S, 2)``,
    ``support (B, N, S)``.

    ``push_to`` (one distance per agent ``(B,)``, 0: none): an agent whose guess comes closer
    than ``r_hard`` to a static piece has its guessed positions 1..N pushed out to this
    distance (:func:`push_out`) before the hold below, which then acts on it only where a
    segment still penetrates a piece. None: the hold alone. ``braking (B, N+1, 2)``: where each
    agent would be braking to a stand; a pushed agent's static hyperplanes then keep those
    positions on their free side too, where one hyperplane can (:func:`_admit_braking`)."""
    if offsets is None:
        seg_pieces, half = pieces[:, None], None  # (B,1,S,V,2)
    else:
        lo, hi = (offsets[:, :-1], offsets[:, 1:]) if segments else (offsets[:, 1:],) * 2
        # The piece halfway between its poses at the segment's two ends; the support is then
        # widened by half the displacement along the normal, to cover both poses.
        seg_pieces = pieces[:, None] + (0.5 * (lo + hi))[:, :, :, None, :]  # (B,N,S,V,2)
        half = 0.5 * (hi - lo)  # (B,N,S,2)

    def widen(normal: np.ndarray, ks: slice) -> np.ndarray | float:
        if half is None:
            return 0.0  # static pieces: nothing to widen
        return np.asarray(np.abs(np.sum(normal * half[:, ks], axis=-1)))

    def planes(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        start = pos[:, :-1] if segments else pos[:, 1:]
        n, sup, sep = separating_hyperplanes_batch(start, pos[:, 1:], seg_pieces)
        extra = widen(n, slice(None))
        return n, sup + extra, sep - extra

    normal, support, sep = planes(positions)
    # Repair: after a reconfiguration the old plan may cross pieces it did not know about
    # (the semantic horizon moved on). From the first segment that comes closer than r_hard
    # to a piece, hold the guess at that segment's start (still clear), so every hyperplane
    # after it is taken from a point in the free space.
    # Not for moving pieces: a guess that one will come close to is no stale plan, and a guess
    # held in front of it would keep the agent on that side after it has passed.
    moving = None if offsets is None else np.any(offsets != 0.0, axis=(1, 3))  # (B,S)
    near = sep if moving is None else np.where(moving[:, None, :], np.inf, sep)
    close = np.min(near, axis=2) < r_hard  # (B,N)
    held = False
    rows = np.array([], dtype=int)
    if push_to is not None:
        rows = np.flatnonzero(close.any(axis=1) & (np.asarray(push_to) > 0.0))
    if rows.size:
        # A failed plan that cut a corner (a robot turning beside a pillar): held, every later
        # hyperplane is taken at one point and stands across the way round the corner, so the
        # plan cannot leave; pushed out, the hyperplanes follow the corner.
        static = pieces[rows]
        if moving is not None:
            static = np.where(moving[rows][:, :, None, None], np.nan, static)
        positions, held = positions.copy(), True
        positions[rows] = push_out(positions[rows], static, r_hard, np.asarray(push_to)[rows])
        normal, support, sep = planes(positions)
        near = sep if moving is None else np.where(moving[:, None, :], np.inf, sep)
        again = np.min(near, axis=2)
        close = again < r_hard
        close[rows] = again[rows] < 0.0  # a pushed guess is held only where it crosses
        if braking is not None and segments:
            normal[rows], support[rows] = _admit_braking(
                positions[rows], braking[rows], static, normal[rows], support[rows], r_hard
            )
    hold = False
    for i in np.flatnonzero(close.any(axis=1)):
        k = int(np.argmax(close[i]))
        if k > 0 or not segments:
            if not held:
                positions, held = positions.copy(), True
            positions[i, k + 1 :] = positions[i, k]
            hold = True
    if hold:
        normal, support, sep = planes(positions)
    bad = sep < 0.0  # (B,N,S)
    if bad[:, 0].any():
        n0, s0, _ = separating_hyperplanes_batch(
            positions[:, :1], positions[:, :1], seg_pieces[:, :1]
        )
        s0 = s0 + widen(n0, slice(0, 1))
        normal[:, 0] = np.where(bad[:, 0][..., None], n0[:, 0], normal[:, 0])
        support[:, 0] = np.where(bad[:, 0], s0[:, 0], support[:, 0])
    # Penetrating, or on the far side of the piece (normal flipped): the guess crossed. Rare;
    # where no segment does it on the normals as found, the sequential pass changes nothing.
    turned = np.sum(normal[:, 1:] * normal[:, :-1], axis=-1) < 0.0
    if bad[:, 1:].any() or turned.any():
        for k in range(1, normal.shape[1]):
            flip = bad[:, k] | (np.sum(normal[:, k] * normal[:, k - 1], axis=-1) < 0.0)
            if flip.any():
                normal[:, k] = np.where(flip[..., None], normal[:, k - 1], normal[:, k])
                ks = slice(k, k + 1) if seg_pieces.shape[1] > 1 else slice(0, 1)
                nk = normal[:, k : k + 1]
                sup = (_support(nk, seg_pieces[:, ks]) + widen(nk, slice(k, k + 1)))[:, 0]
                support[:, k] = np.where(flip, sup, support[:, k])
    unused = np.isnan(pieces[:, :, 0, 0])[:, None, :]
    support = np.where(unused, -np.inf, support)
    return normal, support


def _admit_braking(
    positions: np.ndarray,
    braking: np.ndarray,
    pieces: np.ndarray,
    normal: np.ndarray,
    support: np.ndarray,
    r_hard: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Segment hyperplanes ``normal (B, N, S, 2)``, ``support (B, N, S)`` of guessed
    ``positions (B, N+1, 2)``, replaced where the braking positions ``(B, N+1, 2)`` at the
    same times lie within ``r_hard`` of their free side: by the hyperplane that keeps braking
    ``r_hard`` clear and leaves the guess the most room, among the closest directions of the
    chords between the four points of the segment and its braking.

    A hyperplane taken from a failed plan the robot cannot follow in time (standing beside a
    door jamb, turned away from its way) can exclude where the robot already stands: the
    linearised problem is then infeasible though stopping is clear. Where braking itself is
    within ``r_hard`` of a piece nothing changes. Static pieces only (NaN slots for the rest).
    """
    a, b = positions[:, :-1], positions[:, 1:]
    c, d = braking[:, :-1], braking[:, 1:]

    def margin(n: np.ndarray, sup: np.ndarray, *ends: np.ndarray) -> np.ndarray:
        return np.asarray(np.min([np.einsum("bksi,bki->bks", n, e) for e in ends], axis=0) - sup)

    todo = margin(normal, support, c, d) < r_hard
    todo &= np.isfinite(support) & ~np.isnan(pieces[:, None, :, 0, 0])
    if not todo.any():
        return normal, support
    best_n, best_sup, best = normal.copy(), support.copy(), np.full(todo.shape, -np.inf)
    for p, q in ((c, d), (a, c), (b, d), (a, d), (c, b)):
        n, _, _ = _closest_directions(p, q, pieces[:, None])
        sup = _support(n, pieces[:, None])
        ok = (margin(n, sup, c, d) >= r_hard) & (np.linalg.norm(n, axis=-1) > 0.5)
        room = np.where(ok, margin(n, sup, a, b), -np.inf)
        better = room > best
        best_n = np.where(better[..., None], n, best_n)
        best_sup = np.where(better, sup, best_sup)
        best = np.maximum(best, room)
    take = todo & np.isfinite(best)
    normal = np.where(take[..., None], best_n, normal)
    support = np.where(take, best_sup, support)
    return normal, support


def push_out(
    positions: np.ndarray, pieces: np.ndarray, r_hard: float, push_to: np.ndarray | float
) -> np.ndarray:
    """Guessed positions ``(B, N+1, 2)`` with each of 1..N that lies closer than ``r_hard`` to
    one of the convex ``pieces (B, S, V, 2)`` (outside it) moved away from the pieces it is
    within ``push_to`` of, to ``push_to`` from them (``push_to``: a distance, or one per agent
    ``(B,)``). Between two pieces nearer together than twice that, the mean of the two pushes
    leaves it midway. Position 0 (the robot) and positions inside a piece stay.

    Example:
        >>> wall = np.array([[[[0.0, -1.0], [4.0, -1.0], [4.0, -0.8], [0.0, -0.8]]]])
        >>> path = np.array([[[0.0, 0.0], [1.0, -0.5], [2.0, 0.0]]])
        >>> push_out(path, wall, 0.4, 0.45).round(3).tolist()
        [[[0.0, 0.0], [1.0, -0.35], [2.0, 0.0]]]
    """
    out = positions.copy()
    to = np.asarray(push_to, dtype=float).reshape(-1, 1, 1)
    for _ in range(3):  # a push off one piece can bring a point within reach of another
        pts = out[:, 1:]
        n, d, over = _closest_directions(pts, pts, pieces[:, None])  # (B,N,S,·)
        trigger = np.any((d < r_hard) & ~over, axis=2, keepdims=True)  # (B,N,1)
        within = (d < to) & ~over & trigger
        if not within.any():
            break
        step = np.where(within[..., None], (to - d)[..., None] * n, 0.0)  # NaN slots: none
        count = np.maximum(np.sum(within, axis=2), 1)[..., None]  # (B,N,1)
        out[:, 1:] += np.sum(step, axis=2) / count
    return out


def piece_distances(points: np.ndarray, pieces: np.ndarray) -> np.ndarray:
    """Euclidean distances ``(B, M, S)`` from points ``(B, M, 2)`` to convex pieces
    ``(B, S, V, 2)``, or ``(B, M, S, V, 2)`` per point (0 inside a polygon; NaN slots are +inf).

    Example:
        >>> box = np.array([[[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]]])
        >>> pts = np.array([[[0.5, 0.5], [2.0, 0.5]]])
        >>> piece_distances(pts, box).round(6).tolist()
        [[[0.0], [1.0]]]
    """
    # On x and y components, like _closest_directions.
    if pieces.ndim == 4:
        pieces = pieces[:, None]
    px, py = pieces[..., 0], pieces[..., 1]  # (B,M|1,S,V)
    ex, ey = _next(px) - px, _next(py) - py
    wx = points[:, :, None, None, 0] - px  # (B,M,S,V)
    wy = points[:, :, None, None, 1] - py
    with np.errstate(invalid="ignore"):
        ee = ex * ex + ey * ey
        t = np.clip((wx * ex + wy * ey) / np.maximum(ee, _EPS), 0.0, 1.0)
        dist = np.sqrt(np.min((wx - t * ex) ** 2 + (wy - t * ey) ** 2, axis=-1))
        cross = ex * wy - ey * wx
        real = ee > _EPS  # padding repeats the last vertex
        pos = np.all((cross >= 0.0) | ~real, axis=-1)
        neg = np.all((cross <= 0.0) | ~real, axis=-1)
    polygon = np.sum(real, axis=-1) >= 3  # (B,1,S): a 2-vertex piece has no inside
    dist = np.where(polygon & (pos | neg), 0.0, dist)
    return np.where(np.isnan(dist), np.inf, dist)


def hard_radius_violation(
    xy: np.ndarray,
    pieces: np.ndarray,
    r_hard: float,
    midpoints: bool = True,
    offsets: np.ndarray | None = None,
    relief: StartRelief | None = None,
) -> float:
    """How far a joint plan comes inside the hard radius, metres (0 when clear).

    ``xy (A, N+1, 2)`` are the predicted positions from the initial one, ``pieces (A, S, V, 2)``
    each agent's constrained pieces, ``offsets (A, N+1, S, 2)`` where they will have moved by
    then (moving obstacles; None: static). Checked at the positions 1..N (and at the midpoints
    of the prediction segments, where the formulation constrains the chords), against the
    pieces (``r_hard``) and between agents (``2 r_hard``), on the true geometry: the linear
    constraints of the fast formulation are conservative, so their slack can be positive where
    the plan is in fact clear. With ``relief``, a piece or robot the plan starts inside the
    hard radius of is measured from the depth it starts at, for as long as the relief lasts.
    """
    pts, depth = _piece_depths(xy, pieces, r_hard, midpoints, offsets, relief)
    worst = float(np.max(depth, initial=0.0))
    hold = np.zeros(pts.shape[1]) if relief is None else relief.hold(xy.shape[1] - 1, midpoints)
    pairs = np.zeros((xy.shape[0],) * 2) if relief is None else relief.pairs
    for i in range(xy.shape[0]):
        for j in range(i + 1, xy.shape[0]):
            gap = np.linalg.norm(pts[i] - pts[j], axis=-1)
            allowed = pairs[i, j] * hold
            worst = max(worst, float(np.max(2.0 * r_hard - gap - allowed)))
    return max(worst, 0.0)


@dataclass(frozen=True)
class StartRelief:
    """How far a set's robots start inside the hard radius, and for how long a plan may stay
    that deep (``constraints.start_relief_s``).

    A robot the physics or its start placed inside r_v of a piece or of another robot (a start
    0.76 m from another, a plan applied a few millimetres inside) cannot be clear at its next
    position: a unicycle does not move sideways, and a standing one must turn first. Measured
    from position 1 on, every such solve is infeasible whatever the plan. Relieved, a plan may
    stay as deep as it starts (never deeper) for the first half of ``release_s``, then must
    come out linearly, clear by ``release_s``.

    ``walls (A, S)``: depth inside r_v of each agent's pieces at its start; ``pairs (A, A)``:
    inside 2 r_v of each other (symmetric); ``step_s``: the prediction step.

    Example:
        >>> wall = np.array([[[[0.0, 0.0], [4.0, 0.0]]]])
        >>> relief = StartRelief.at(np.array([[1.0, 0.38]]), wall, 0.4, None, 4.0, 1.0)
        >>> relief.walls.round(3).tolist(), relief.hold(4, midpoints=False).tolist()
        ([[0.02]], [1.0, 1.0, 0.5, 0.0])
    """

    walls: np.ndarray
    pairs: np.ndarray
    release_s: float
    step_s: float

    @classmethod
    def at(
        cls,
        xy0: np.ndarray,
        pieces: np.ndarray,
        r_hard: float,
        offsets0: np.ndarray | None,
        release_s: float,
        step_s: float,
    ) -> StartRelief:
        """The relief of a set starting at ``xy0 (A, 2)`` (``offsets0 (A, S, 2)``: where the
        pieces are then; None: static)."""
        at = pieces if offsets0 is None else pieces + offsets0[:, :, None, :]
        walls = np.maximum(r_hard - piece_distances(xy0[:, None], at)[:, 0], 0.0)
        gaps = np.linalg.norm(xy0[:, None] - xy0[None], axis=-1)
        pairs = np.maximum(2.0 * r_hard - gaps, 0.0)
        np.fill_diagonal(pairs, 0.0)
        return cls(walls=walls, pairs=pairs, release_s=release_s, step_s=step_s)

    @property
    def depth_m(self) -> float:
        """The deepest start inside the hard radius (0: none)."""
        return float(max(np.max(self.walls, initial=0.0), np.max(self.pairs, initial=0.0)))

    def fraction(self, times_s: np.ndarray) -> np.ndarray:
        """Share of the start depth allowed at ``times_s`` after the start."""
        if self.release_s <= 0.0:
            return np.zeros_like(times_s)
        return np.asarray(np.clip(2.0 * (1.0 - times_s / self.release_s), 0.0, 1.0))

    def hold(self, n_steps: int, midpoints: bool) -> np.ndarray:
        """:meth:`fraction` at the points :func:`hard_radius_violation` checks: positions
        1..N, then the segments' midpoints (each at the earlier end's share)."""
        k = np.arange(1, n_steps + 1, dtype=float)
        times = k * self.step_s
        if midpoints:
            times = np.concatenate([times, (k - 1.0) * self.step_s])
        return self.fraction(times)


def pieces_inside(
    xy: np.ndarray,
    pieces: np.ndarray,
    r_hard: float,
    midpoints: bool = True,
    offsets: np.ndarray | None = None,
    tol: float = 0.0,
    relief: StartRelief | None = None,
) -> np.ndarray:
    """``(A, S)``: the pieces each agent's plan comes inside ``r_hard`` of (by more than
    ``tol``), checked as :func:`hard_radius_violation` does.

    Example:
        >>> wall = np.array([[[[0.0, 1.0], [4.0, 1.0]], [[0.0, 9.0], [4.0, 9.0]]]])
        >>> plan = np.array([[[0.0, 0.0], [1.0, 0.8], [2.0, 0.0]]])
        >>> pieces_inside(plan, wall, 0.4).tolist()
        [[True, False]]
    """
    _, depth = _piece_depths(xy, pieces, r_hard, midpoints, offsets, relief)
    return np.asarray(np.any(depth > tol, axis=1))


def _piece_depths(
    xy: np.ndarray,
    pieces: np.ndarray,
    r_hard: float,
    midpoints: bool,
    offsets: np.ndarray | None,
    relief: StartRelief | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The checked points ``(A, M, 2)`` and how far inside ``r_hard`` of each piece they come,
    ``(A, M, S)``, less the start depth ``relief`` allows there."""
    pts, dist = _plan_distances(xy, pieces, midpoints, offsets)
    depth = r_hard - dist
    if relief is not None:
        hold = relief.hold(xy.shape[1] - 1, midpoints)
        depth = depth - relief.walls[:, None, :] * hold[None, :, None]
    return pts, depth


def _plan_distances(
    xy: np.ndarray, pieces: np.ndarray, midpoints: bool, offsets: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """The checked points ``(A, M, 2)`` of plans ``xy (A, N+1, 2)`` (positions 1..N, then the
    segments' midpoints) and their distances ``(A, M, S)`` to the pieces where they are then."""
    pts = xy[:, 1:]
    if midpoints:
        pts = np.concatenate([pts, 0.5 * (xy[:, 1:] + xy[:, :-1])], axis=1)
    if offsets is not None:
        at = offsets[:, 1:]
        if midpoints:
            at = np.concatenate([at, 0.5 * (offsets[:, 1:] + offsets[:, :-1])], axis=1)
        pieces = pieces[:, None] + at[:, :, :, None, :]  # (A,M,S,V,2): each point's time
    return pts, piece_distances(pts, pieces)


def open_hyperplanes(
    positions: np.ndarray,
    pieces: np.ndarray,
    normal: np.ndarray,
    support: np.ndarray,
    travel: np.ndarray,
    openings: np.ndarray,
    r_min: np.ndarray,
    *,
    cos_ahead: float = 0.5,
    angles_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Turn the hyperplanes of pieces that stand across the way towards the side to pass them.

    A hyperplane fixed from the shifted plan of a robot heading at a piece (an obstacle in its
    lane, the wall beside a door, the wall at the inner corner of an L-shaped room) faces the
    robot square on: it closes the whole free space at that distance, the objective gains
    nothing sideways, and the linearised problem stalls in front of it. Turning the normal
    towards the side to pass on, about the piece's supporting vertex, leaves a slanted
    half-plane along which progress is possible, so the plan slides round the piece.

    A piece stands across the way when its normal (piece -> robot) opposes the direction of
    travel, ``n·f < -cos_ahead``, and the opening the robot heads for (the midpoint of the first
    objective line the piece is not beyond) lies no nearer along ``f`` than the piece's near
    side: the robot has to get past it. It is passed on the side of that opening, measured
    across ``f``; where the opening is in line with the piece, on the side the plan is on. The
    largest angle of ``angles_rad`` whose hyperplane keeps both ends of the segment at least
    ``min(separation, r_min)`` away wins (no turn when none does).

    Args:
        positions: ``(B, N+1, 2)`` guessed positions.
        pieces: ``(B, S, V, 2)`` convex pieces (NaN slots unused).
        normal, support: ``(B, N, S, 2)``, ``(B, N, S)`` from :func:`consistent_hyperplanes_batch`.
        travel: ``(B, 2)`` unit direction of travel (zero: leave the agent's planes as they are).
        openings: ``(B, O, 5)`` rows ``(n_x, n_y, c, m_x, m_y)``: the objective lines in route
            order (``d = c - n·p > 0`` before the line) and their midpoints; NaN rows unused.
        r_min: ``(B,)`` separation a turned hyperplane must keep (the soft radius).

    Returns:
        ``(normal, support)`` with the turned rows replaced.

    Example:
        >>> box = np.array([[[[2.0, 0.0], [3.0, 0.0], [3.0, 0.9], [2.0, 0.9]]]])
        >>> pos = np.array([[[0.0, 0.55], [0.5, 0.55]]])
        >>> n, s = np.array([[[[-1.0, 0.0]]]]), np.array([[[-2.0]]])
        >>> exit_line = np.array([[[1.0, 0.0, 6.0, 6.0, 1.0]]])  # x = 6, midpoint (6, 1)
        >>> n2, _ = open_hyperplanes(pos, box, n, s, np.array([[1.0, 0.0]]), exit_line,
        ...                          np.array([0.45]))
        >>> bool(n2[0, 0, 0, 1] > 0.5)  # turned towards the opening's side (+y, over the box)
        True
    """
    if angles_rad is None:
        angles_rad = np.deg2rad(np.arange(10.0, 81.0, 10.0))
    normal, support = normal.copy(), support.copy()
    ahead = np.einsum("bksi,bi->bks", normal, travel) < -cos_ahead  # (B,N,S)
    ahead &= np.isfinite(support) & ~np.isnan(pieces[:, None, :, 0, 0])
    if not ahead.any():
        return normal, support
    b_idx, k_idx, s_idx = np.nonzero(ahead)
    lat = np.stack([travel[b_idx, 1], -travel[b_idx, 0]], axis=-1)  # (M,2): right of travel
    pv = np.nan_to_num(pieces[b_idx, s_idx])  # (M,V,2)
    centre = pv.mean(axis=1)
    # The opening the robot heads for past this piece: the first line it is not beyond.
    op = openings[b_idx]  # (M,O,5)
    before = op[..., 2] - np.einsum("moi,mi->mo", op[..., :2], centre) >= 0.0
    before &= ~np.isnan(op[..., 0])
    last = np.sum(~np.isnan(op[..., 0]), axis=1) - 1
    first = np.where(before.any(axis=1), np.argmax(before, axis=1), np.maximum(last, 0))
    mid = op[np.arange(len(b_idx)), first, 3:5]
    # Only a piece the robot must get past to reach the opening is turned: the opening lies
    # no nearer along f than the piece's near side. The far wall of a turn is not passed.
    near_side = np.einsum("mvi,mi->mv", pv, travel[b_idx]).min(axis=1)
    past = np.sum(mid * travel[b_idx], axis=-1) >= near_side - 0.05
    b_idx, k_idx, s_idx = b_idx[past], k_idx[past], s_idx[past]
    lat, pv, centre, mid = lat[past], pv[past], centre[past], mid[past]
    across = np.sum((mid - centre) * lat, axis=-1)
    own = np.sum((positions[b_idx, k_idx] - centre) * lat, axis=-1)
    side = np.where(np.abs(across) > 0.05, np.sign(across), np.where(own >= 0.0, 1.0, -1.0))
    n0 = normal[b_idx, k_idx, s_idx]  # (M,2)
    # Turn the normal (piece -> robot) towards the passing side: counter-clockwise where that
    # side's direction lies counter-clockwise of it (cross(n, l) > 0 for the right side).
    sgn = side * np.where(n0[:, 0] * lat[:, 1] - n0[:, 1] * lat[:, 0] >= 0.0, 1.0, -1.0)
    start, end = positions[b_idx, k_idx], positions[b_idx, k_idx + 1]  # (M,2)
    sep0 = np.minimum(np.sum(n0 * start, -1), np.sum(n0 * end, -1)) - support[b_idx, k_idx, s_idx]
    need = np.minimum(sep0, r_min[b_idx])
    best_n, best_s = n0.copy(), support[b_idx, k_idx, s_idx].copy()
    for ang in angles_rad:  # ascending: a larger feasible angle replaces a smaller one
        c, s = np.cos(ang * sgn), np.sin(ang * sgn)
        nr = np.stack([c * n0[:, 0] - s * n0[:, 1], s * n0[:, 0] + c * n0[:, 1]], axis=-1)
        sup = np.einsum("mi,mvi->mv", nr, pv).max(axis=-1)
        sep = np.minimum(np.sum(nr * start, -1), np.sum(nr * end, -1)) - sup
        ok = sep >= need - 1e-9
        best_n[ok], best_s[ok] = nr[ok], sup[ok]
    normal[b_idx, k_idx, s_idx] = best_n
    support[b_idx, k_idx, s_idx] = best_s
    return normal, support
