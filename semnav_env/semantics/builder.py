"""Semantic maps from drawn polygons: a :class:`FloorPlan` (Python or GeoJSON) -> Turtle.

Users draw the drivable areas (and optionally obstacles and virtual boundaries) as polygons; the
builder derives everything else the map model needs and writes Turtle that ``load_map`` accepts.

Derivation rules (all lengths in metres; tolerances are module constants):

* **Snapping.** Each area's outline is snapped (``shapely.snap``) to the vertices of the areas
  within ``LENGTH_TOLERANCE_M`` (1e-6 m) of it, so a door corner drawn on a room's slanted edge
  becomes a vertex of that edge and the two boundaries share the segment exactly. Areas move by
  at most that tolerance. The map stores an outline as drawn unless snapping moved a vertex
  (inserting vertices on an edge changes nothing ``load_map`` sees).
* **Interfaces.** Two areas whose boundaries intersect in more than ``LENGTH_TOLERANCE_M`` of
  line share an edge; they get one interface ``I_<A>_<B>`` (A, B sorted) whose line is that
  segment (a 2-point LINESTRING), with objective ``O_<A>_<B>`` and event ``E_<A>_<B>``. The map
  model needs one straight interface per pair, so a shared boundary that bends or comes in
  several pieces is an error naming both areas.
* **Walls.** Every portion of an area's edge that no other area shares gets a rectangle
  ``wall_thickness_m`` thick on the outside of the edge, extended along the edge by the thickness
  at both ends (which seals convex corners). From it we subtract the union of all areas (a wall
  never covers drivable space, e.g. at the inner corner of an L-shaped room or beside a door)
  and the walls placed so far (areas in name order, edges in ring order), so two rooms a wall's
  thickness apart share one wall instead of two overlapping ones. Multipolygons are split into
  polygons (a polygon with a hole is cut through the hole), pieces below ``SLIVER_AREA_M2``
  (1e-6 m²) are dropped, and so are pieces that touch no area (corner fill beyond another
  wall: nothing can reach them without crossing a wall first). Coordinates are reduced to a
  1e-9 m grid (GEOS keeps the polygons valid; on slanted edges a wall may therefore overlap
  its area by about 1e-9 m times the edge length). The rest are named ``W_<area>_<k>`` (k
  counts that area's walls). One wall per edge portion keeps walls simple, mostly convex
  rectangles, which the MPC takes as one convex piece each (a non-convex wall costs one piece
  per edge).
* **Links.** A wall, obstacle or virtual boundary is linked by ``sn:hasBoundary`` from every
  area within ``TOUCH_TOLERANCE_M`` (1e-6 m) of it. Walls are built exactly on the area edges,
  so real contacts are at distance 0 up to float rounding (about 1e-12 m at warehouse scale)
  and the written coordinates are rounded to 1e-9 m; 1e-6 m is far above both and far below any
  real clearance, so exactly the areas a wall lies on or touches at a corner are linked. An
  obstacle or virtual boundary that touches no area is an error.

Bad plans raise :class:`PlanError` naming the feature(s):

* a malformed feature (checked when the spec is made): a name that is not a plain identifier,
  a polygon with fewer than 3 distinct points, a self-intersecting ring, a non-finite
  coordinate, a speed limit <= 0 or a negative clearance;
* duplicate names (among all features, and against the derived interface/wall names);
* overlapping areas (interior intersection > ``OVERLAP_TOLERANCE_M2`` = 1e-6 m², as ``load_map``);
* a *gap*: two areas closer than ``GAP_TOLERANCE_M`` (0.05 m) that share no edge (touching at a
  point, e.g. diagonal neighbours around a crossing, is fine). Nearly touching areas are almost
  always meant to be joined, and a strip that narrow cannot hold a wall either;
* a *sliver*: an area whose largest inscribed circle is narrower than ``MIN_WIDTH_M`` (0.05 m);
  door areas 0.2 m deep between a room and a corridor pass;
* an area that shares no edge with any other area (unless it is the plan's only area);
* a shared boundary that is not one straight segment (see above).

GeoJSON (:func:`plan_from_geojson`): a FeatureCollection, optional top-level ``name`` and
``wall_thickness_m`` (``crs`` and ``bbox`` are ignored: coordinates are planar metres). Each
Feature has ``properties.name`` (required, unique) and ``properties.kind``: ``"area"``
(default; optional ``speed_limit_mps``, ``clearance_m``, ``keep_out``), ``"obstacle"`` or
``"virtual"``. Areas and obstacles are Polygons without holes; a virtual boundary is a
LineString or a Polygon (closed). Unknown kinds, properties and keys are errors naming the
feature.

Example:
    >>> plan = FloorPlan(name="demo", areas=[
    ...     AreaSpec(name="A", polygon=[(0, 0), (2, 0), (2, 2), (0, 2)]),
    ...     AreaSpec(name="B", polygon=[(2, 0), (4, 0), (4, 2), (2, 2)], speed_limit_mps=0.5)])
    >>> m = build_map(plan)
    >>> sorted(m.world.interfaces), len(m.world.boundaries)
    (['I_A_B'], 6)
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from decimal import Decimal
from numbers import Real
from pathlib import Path
from typing import Any

import shapely
from rdflib import BNode, Graph, Literal, Namespace
from rdflib.namespace import RDF
from shapely.geometry import LineString, MultiLineString, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient
from shapely.ops import split
from shapely.validation import explain_validity

from semnav_env.semantics.loader import OVERLAP_TOLERANCE_M2, linestring_wkt, polygon_wkt
from semnav_env.semantics.maps import load_map_from_graph
from semnav_env.semantics.semantic_map import SemanticMap
from semnav_env.semantics.vocab import GEO, SEMNAV

Point = tuple[float, float]

LENGTH_TOLERANCE_M = 1e-6  # shared-edge length, snapping and straightness (float noise)
TOUCH_TOLERANCE_M = 1e-6  # a boundary this close to an area belongs to it (see module doc)
GAP_TOLERANCE_M = 0.05  # areas closer than this must share an edge
MIN_WIDTH_M = 0.05  # diameter of an area's largest inscribed circle
SLIVER_AREA_M2 = 1e-6  # wall pieces smaller than this are dropped
_ROUND_DIGITS = 9  # wall coordinates are written on a 1e-9 m grid (readable, exact enough)
_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")  # a plain IRI local name / Turtle name
_AREA_PROPERTIES = ("speed_limit_mps", "clearance_m", "keep_out")


# ---------------------------------------------------------------------------------------- errors
class PlanError(ValueError):
    """A floor plan that cannot become a map.

    Attributes:
        message: what is wrong, naming the feature(s) (also ``str(error)``).
        features: the names of the features concerned, in order of first mention.

    Example:
        >>> import pickle
        >>> e = pickle.loads(pickle.dumps(PlanError("area 'A': too thin", ("A",))))
        >>> str(e), e.features
        ("area 'A': too thin", ('A',))
    """

    def __init__(self, message: str, features: Sequence[str] = ()) -> None:
        self.message = str(message)
        self.features = tuple(features)
        # Both in args: BaseException pickles as cls(*args), so the error round-trips.
        super().__init__(self.message, self.features)

    def __str__(self) -> str:
        return self.message


@dataclass
class _Problems:
    """Problems of one stage, reported together (like ``load_map``) in one :class:`PlanError`."""

    where: str
    items: list[tuple[tuple[str, ...], str]] = field(default_factory=list)

    def add(self, features: Sequence[str], text: str) -> None:
        self.items.append((tuple(features), text))

    def raise_if_any(self) -> None:
        if not self.items:
            return
        features = tuple(dict.fromkeys(f for fs, _ in self.items for f in fs))
        if len(self.items) == 1:
            raise PlanError(f"{self.where}: {self.items[0][1]}", features)
        lines = [f"{self.where}: {len(self.items)} problems", *(f"  - {t}" for _, t in self.items)]
        raise PlanError("\n".join(lines), features)


# ------------------------------------------------------------------------------------ the plan
def _check_name(kind: str, name: object) -> str:
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise PlanError(
            f"{kind} {name!r}: a name must be a letter or '_' followed by letters, digits, "
            "'_' or '-' (it becomes the node's IRI)",
            (str(name),),
        )
    return name


def _points(kind: str, name: str, what: str, points: object) -> tuple[Point, ...]:
    """Validate coordinates; drop repeated consecutive points and a closing point."""
    if isinstance(points, (str, bytes)) or not isinstance(points, Sequence):
        raise PlanError(f"{kind} {name!r}: {what} must be a sequence of (x, y) pairs", (name,))
    out: list[Point] = []
    for p in points:
        if (
            isinstance(p, (str, bytes))
            or not isinstance(p, Sequence)
            or len(p) != 2
            or not all(isinstance(v, Real) and not isinstance(v, bool) for v in p)
        ):
            raise PlanError(f"{kind} {name!r}: {what} has a point {p!r}, not (x, y)", (name,))
        x, y = float(p[0]), float(p[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise PlanError(f"{kind} {name!r}: {what} has a non-finite point {p!r}", (name,))
        if not out or out[-1] != (x, y):
            out.append((x, y))
    return tuple(out)


def _ring(kind: str, name: str, points: object) -> tuple[Point, ...]:
    pts = list(_points(kind, name, "polygon", points))
    if len(pts) > 1 and pts[0] == pts[-1]:
        pts.pop()
    if len(pts) < 3:
        raise PlanError(
            f"{kind} {name!r}: polygon has {len(pts)} distinct points, needs at least 3", (name,)
        )
    poly = Polygon(pts)
    if not poly.is_valid:
        raise PlanError(f"{kind} {name!r}: invalid polygon: {explain_validity(poly)}", (name,))
    if poly.area <= 0.0:
        raise PlanError(f"{kind} {name!r}: polygon has zero area", (name,))
    return tuple(pts)


def _optional_number(name: str, what: str, value: object, *, positive: bool) -> float | None:
    if value is None:
        return None
    # Not a real number (or a bool): NaN, so the finiteness check rejects it.
    v = float(value) if isinstance(value, Real) and not isinstance(value, bool) else math.nan
    if not math.isfinite(v) or (v <= 0 if positive else v < 0):
        need = "a finite number > 0" if positive else "a finite number >= 0"
        raise PlanError(f"area {name!r}: {what} must be {need}, got {value!r}", (name,))
    return v


@dataclass(frozen=True, kw_only=True)
class AreaSpec:
    """A drivable area: one polygon ring, any orientation, closed or not.

    Coordinates are stored as float pairs without repeated or closing points; a malformed spec
    raises :class:`PlanError` when it is made.

    Example:
        >>> AreaSpec(name="R1", polygon=[(0, 0), (1, 0), (1, 1), (0, 1), (0, 0)]).polygon
        ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0))
    """

    name: str
    polygon: Sequence[tuple[float, float]]
    speed_limit_mps: float | None = None
    clearance_m: float | None = None
    keep_out: bool = False

    def __post_init__(self) -> None:
        name = _check_name("area", self.name)
        object.__setattr__(self, "polygon", _ring("area", name, self.polygon))
        speed = _optional_number(name, "speed_limit_mps", self.speed_limit_mps, positive=True)
        clearance = _optional_number(name, "clearance_m", self.clearance_m, positive=False)
        object.__setattr__(self, "speed_limit_mps", speed)
        object.__setattr__(self, "clearance_m", clearance)
        if not isinstance(self.keep_out, bool):
            raise PlanError(
                f"area {name!r}: keep_out must be a boolean, got {self.keep_out!r}", (name,)
            )


@dataclass(frozen=True, kw_only=True)
class ObstacleSpec:
    """A physical obstacle (``sn:Obstacle``): a polygon inside or overlapping areas."""

    name: str
    polygon: Sequence[tuple[float, float]]

    def __post_init__(self) -> None:
        name = _check_name("obstacle", self.name)
        object.__setattr__(self, "polygon", _ring("obstacle", name, self.polygon))


@dataclass(frozen=True, kw_only=True)
class VirtualSpec:
    """A virtual boundary (``sn:VirtualBoundary``): a polyline, or a polygon if ``closed``."""

    name: str
    vertices: Sequence[tuple[float, float]]
    closed: bool = False

    def __post_init__(self) -> None:
        name = _check_name("virtual boundary", self.name)
        if not isinstance(self.closed, bool):
            raise PlanError(f"virtual boundary {name!r}: closed must be a boolean", (name,))
        if self.closed:
            vertices = _ring("virtual boundary", name, self.vertices)
        else:
            vertices = _points("virtual boundary", name, "vertices", self.vertices)
            if len(vertices) < 2:
                raise PlanError(
                    f"virtual boundary {name!r}: a line needs at least 2 distinct points", (name,)
                )
        object.__setattr__(self, "vertices", vertices)


@dataclass(frozen=True, kw_only=True)
class FloorPlan:
    """Areas, obstacles and virtual boundaries drawn as polygons; see the module docstring.

    Example:
        >>> FloorPlan(name="p", areas=[AreaSpec(name="A", polygon=[(0, 0), (1, 0), (0, 1)])])
        ... # doctest: +ELLIPSIS
        FloorPlan(name='p', areas=(AreaSpec(name='A', ...),), obstacles=(), virtual=(), ...)
    """

    name: str
    areas: Sequence[AreaSpec]
    obstacles: Sequence[ObstacleSpec] = ()
    virtual: Sequence[VirtualSpec] = ()
    wall_thickness_m: float = 0.2

    def __post_init__(self) -> None:
        _check_name("plan", self.name)
        for attr, cls in (
            ("areas", AreaSpec),
            ("obstacles", ObstacleSpec),
            ("virtual", VirtualSpec),
        ):
            items = tuple(getattr(self, attr))
            bad = [x for x in items if not isinstance(x, cls)]
            if bad:
                raise PlanError(
                    f"plan {self.name!r}: {attr} must hold {cls.__name__}s, got {bad[0]!r}"
                )
            object.__setattr__(self, attr, items)
        if not self.areas:
            raise PlanError(f"plan {self.name!r}: no areas")
        t = self.wall_thickness_m
        if isinstance(t, bool) or not isinstance(t, Real) or not (math.isfinite(t) and t > 0):
            raise PlanError(f"plan {self.name!r}: wall_thickness_m must be > 0, got {t!r}")
        object.__setattr__(self, "wall_thickness_m", float(t))
        seen: dict[str, int] = {}
        for spec in (*self.areas, *self.obstacles, *self.virtual):
            seen[spec.name] = seen.get(spec.name, 0) + 1
        dupes = sorted(n for n, c in seen.items() if c > 1)
        if dupes:
            raise PlanError(
                f"plan {self.name!r}: duplicate names {', '.join(map(repr, dupes))} "
                "(names are unique among areas, obstacles and virtual boundaries)",
                dupes,
            )


# ------------------------------------------------------------------------------------- GeoJSON
_TOP_KEYS = {"type", "features", "name", "wall_thickness_m", "crs", "bbox"}
_FEATURE_KEYS = {"type", "geometry", "properties", "id", "bbox"}


def plan_from_geojson(
    data: Mapping[str, Any] | str | Path, *, name: str | None = None
) -> FloorPlan:
    """Read a floor plan from a GeoJSON FeatureCollection (dict, JSON text or a file path).

    Args:
        data: the FeatureCollection as a dict, as JSON text (a string starting with ``{``) or
            the path of a ``.geojson`` file.
        name: the plan's name; default the collection's ``name``, else the file's stem (other
            characters than letters, digits and ``_`` replaced by ``_``), else ``"plan"``.

    Raises:
        PlanError: naming the source and the feature(s) with every problem found.

    Example:
        >>> plan = plan_from_geojson('''{"type": "FeatureCollection", "features": [
        ...   {"type": "Feature", "properties": {"name": "A"},
        ...    "geometry": {"type": "Polygon", "coordinates": [[[0, 0], [1, 0], [1, 1], [0, 0]]]}}
        ... ]}''')
        >>> plan.name, plan.areas[0].polygon
        ('plan', ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)))
    """
    source, default_name = "<geojson>", "plan"
    if isinstance(data, Path) or (isinstance(data, str) and not data.lstrip().startswith("{")):
        path = Path(data)
        # a file stem like "2nd floor" is not a valid name: make one from it
        source, default_name = str(path), re.sub(r"\W|^(?=\d)", "_", path.stem, flags=re.ASCII)
        try:
            data = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise PlanError(f"{source}: cannot read plan file: {exc.strerror or exc}") from None
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except json.JSONDecodeError as exc:
            raise PlanError(
                f"{source}: not valid JSON: line {exc.lineno}, column {exc.colno}: {exc.msg}"
            ) from None
    if not isinstance(data, Mapping) or data.get("type") != "FeatureCollection":
        raise PlanError(f"{source}: expected a GeoJSON FeatureCollection")
    problems = _Problems(source)
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        problems.add((), f"unknown top-level keys {unknown} (allowed: {sorted(_TOP_KEYS)})")
    features = data.get("features")
    if not isinstance(features, list):
        problems.add((), "'features' must be a list")
        features = []
    plan_name = name if name is not None else data.get("name", default_name)
    areas: list[AreaSpec] = []
    obstacles: list[ObstacleSpec] = []
    virtual: list[VirtualSpec] = []
    for k, feature in enumerate(features):
        try:
            spec = _feature_spec(k, feature)
        except PlanError as exc:
            problems.add(exc.features, exc.message)
            continue
        buckets: dict[type, list[Any]] = {
            AreaSpec: areas,
            ObstacleSpec: obstacles,
            VirtualSpec: virtual,
        }
        buckets[type(spec)].append(spec)
    problems.raise_if_any()
    kwargs: dict[str, Any] = {}
    if "wall_thickness_m" in data:
        kwargs["wall_thickness_m"] = data["wall_thickness_m"]
    try:
        return FloorPlan(
            name=plan_name, areas=areas, obstacles=obstacles, virtual=virtual, **kwargs
        )
    except PlanError as exc:
        raise PlanError(f"{source}: {exc.message}", exc.features) from None


def _feature_spec(k: int, feature: object) -> AreaSpec | ObstacleSpec | VirtualSpec:
    """One Feature -> its spec; a PlanError names the feature by index and name."""
    if not isinstance(feature, Mapping) or feature.get("type") != "Feature":
        raise PlanError(f"feature {k}: not a GeoJSON Feature")
    props = feature.get("properties")
    if not isinstance(props, Mapping):
        raise PlanError(f"feature {k}: has no properties (it needs at least 'name')")
    fname = props.get("name")
    if not isinstance(fname, str) or not fname:
        raise PlanError(f"feature {k}: properties.name is required (a non-empty string)")
    label = f"feature {k} ({fname!r})"
    unknown = sorted(set(feature) - _FEATURE_KEYS)
    if unknown:
        raise PlanError(f"{label}: unknown keys {unknown}", (fname,))
    kind = props.get("kind", "area")
    allowed = {"name", "kind", *(_AREA_PROPERTIES if kind == "area" else ())}
    if kind not in ("area", "obstacle", "virtual"):
        raise PlanError(
            f"{label}: unknown kind {kind!r} (expected 'area', 'obstacle' or 'virtual')", (fname,)
        )
    unknown = sorted(set(props) - allowed)
    if unknown:
        raise PlanError(
            f"{label}: unknown properties {unknown} for kind {kind!r} (allowed: {sorted(allowed)})",
            (fname,),
        )
    geom = feature.get("geometry")
    gtype = geom.get("type") if isinstance(geom, Mapping) else None
    coords: Any = geom.get("coordinates") if isinstance(geom, Mapping) else None
    wanted = ("LineString", "Polygon") if kind == "virtual" else ("Polygon",)
    if gtype not in wanted:
        raise PlanError(
            f"{label}: kind {kind!r} needs a {' or '.join(wanted)} geometry, got {gtype}", (fname,)
        )
    if gtype == "Polygon":
        if not isinstance(coords, list) or not coords:
            raise PlanError(f"{label}: Polygon coordinates must be a list of rings", (fname,))
        if len(coords) > 1:
            raise PlanError(f"{label}: polygons with holes are not supported", (fname,))
        coords = coords[0]
    try:
        if kind == "area":
            return AreaSpec(
                name=fname, polygon=coords, **{p: props[p] for p in props if p in _AREA_PROPERTIES}
            )
        if kind == "obstacle":
            return ObstacleSpec(name=fname, polygon=coords)
        return VirtualSpec(name=fname, vertices=coords, closed=gtype == "Polygon")
    except PlanError as exc:
        raise PlanError(f"{label}: {exc.message}", (fname,)) from None


def plan_to_geojson(plan: FloorPlan) -> dict[str, Any]:
    """The plan as a GeoJSON FeatureCollection dict (``plan_from_geojson`` reads it back equal).

    Example:
        >>> plan = FloorPlan(name="p", areas=[AreaSpec(name="A", polygon=[(0, 0), (1, 0), (0, 1)])])
        >>> plan_from_geojson(plan_to_geojson(plan)) == plan
        True
    """

    def ring(points: Sequence[Point]) -> list[list[float]]:
        return [[x, y] for x, y in [*points, points[0]]]

    features: list[dict[str, Any]] = []
    for a in plan.areas:
        props: dict[str, Any] = {"name": a.name, "kind": "area"}
        if a.speed_limit_mps is not None:
            props["speed_limit_mps"] = a.speed_limit_mps
        if a.clearance_m is not None:
            props["clearance_m"] = a.clearance_m
        if a.keep_out:
            props["keep_out"] = True
        geometry: dict[str, Any] = {"type": "Polygon", "coordinates": [ring(a.polygon)]}
        features.append({"type": "Feature", "properties": props, "geometry": geometry})
    for o in plan.obstacles:
        geometry = {"type": "Polygon", "coordinates": [ring(o.polygon)]}
        props = {"name": o.name, "kind": "obstacle"}
        features.append({"type": "Feature", "properties": props, "geometry": geometry})
    for v in plan.virtual:
        geometry = (
            {"type": "Polygon", "coordinates": [ring(v.vertices)]}
            if v.closed
            else {"type": "LineString", "coordinates": [list(p) for p in v.vertices]}
        )
        props = {"name": v.name, "kind": "virtual"}
        features.append({"type": "Feature", "properties": props, "geometry": geometry})
    return {
        "type": "FeatureCollection",
        "name": plan.name,
        "wall_thickness_m": plan.wall_thickness_m,
        "features": features,
    }


# ---------------------------------------------------------------------------------- derivation
@dataclass(frozen=True)
class _Derived:
    """The plan's geometry after derivation, ready to write."""

    areas: dict[str, Polygon]  # snapped, counter-clockwise
    written: dict[str, Polygon]  # what the map stores: as drawn unless snapping moved it
    interfaces: list[tuple[str, str, LineString]]  # (A, B) sorted, in name order
    walls: list[tuple[str, Polygon, tuple[str, ...]]]  # name, polygon, areas touching it
    obstacles: list[tuple[str, Polygon, tuple[str, ...]]]
    virtual: list[tuple[str, BaseGeometry, tuple[str, ...]]]


def _flat(geom: BaseGeometry) -> Iterator[BaseGeometry]:
    """The simple parts of a geometry (multi-parts and collections flattened, empties dropped)."""
    for part in shapely.get_parts(geom):
        if part.is_empty:
            continue
        if isinstance(part, shapely.GeometryCollection) or part.geom_type.startswith("Multi"):
            yield from _flat(part)
        else:
            yield part


def _simple_polygons(geom: BaseGeometry) -> list[Polygon]:
    """Polygons without holes covering ``geom``'s polygonal parts (the map model has no holes)."""
    out: list[Polygon] = []
    for part in _flat(geom):
        if not isinstance(part, Polygon) or part.area < SLIVER_AREA_M2:
            continue
        if not part.interiors:
            out.append(part)
            continue
        # Cut through the first hole with a vertical line; each side has fewer holes.
        x = Polygon(part.interiors[0]).representative_point().x
        _, miny, _, maxy = part.bounds
        out += _simple_polygons(split(part, LineString([(x, miny - 1.0), (x, maxy + 1.0)])))
    return out


def _clean_polygons(region: BaseGeometry) -> list[Polygon]:
    """Valid hole-free polygons of ``region`` on the 1e-9 m grid the map is written at.

    The overlay of slanted edges leaves float-width spikes and slivers; rounding those naively
    makes self-intersecting rings, so we let GEOS reduce the precision (valid output), then drop
    the collinear vertices it leaves (``simplify`` only removes vertices: still on the grid).
    """
    grid = 10.0**-_ROUND_DIGITS
    out = []
    for poly in _simple_polygons(region):
        for piece in _simple_polygons(shapely.set_precision(poly, grid)):
            piece = piece.simplify(grid)
            if isinstance(piece, Polygon) and piece.is_valid and piece.area >= SLIVER_AREA_M2:
                out.append(piece)
    return out


def _near(tree: shapely.STRtree, geom: BaseGeometry, distance: float) -> list[int]:
    return sorted(tree.query(geom, predicate="dwithin", distance=distance).tolist())


def _snap_areas(plan: FloorPlan, problems: _Problems) -> dict[str, Polygon]:
    polys = {a.name: orient(Polygon(a.polygon), 1.0) for a in plan.areas}
    names = sorted(polys)
    tree = shapely.STRtree([polys[n] for n in names])
    for n in names:  # sequential: each area snaps to its neighbours' current outlines
        near = [names[j] for j in _near(tree, polys[n], LENGTH_TOLERANCE_M) if names[j] != n]
        if not near:
            continue
        snapped = shapely.snap(
            polys[n], shapely.GeometryCollection([polys[m] for m in near]), LENGTH_TOLERANCE_M
        )
        if not isinstance(snapped, Polygon) or not snapped.is_valid or snapped.interiors:
            problems.add(
                (n, *near),
                f"area {n!r} becomes invalid when snapped to {', '.join(map(repr, near))} "
                f"(vertices closer than {LENGTH_TOLERANCE_M} m but not equal?)",
            )
            continue
        polys[n] = orient(snapped, 1.0)
    return polys


def _shared_edge(a: Polygon, b: Polygon) -> tuple[float, BaseGeometry | None]:
    """Length of the boundaries' common line and the merged line (None if it is empty)."""
    lines = [g for g in _flat(a.exterior.intersection(b.exterior)) if isinstance(g, LineString)]
    length = sum(g.length for g in lines)
    if length <= LENGTH_TOLERANCE_M:
        return length, None
    return length, shapely.line_merge(MultiLineString(lines))


def _interfaces(
    polys: dict[str, Polygon], problems: _Problems
) -> list[tuple[str, str, LineString]]:
    names = sorted(polys)
    tree = shapely.STRtree([polys[n] for n in names])
    found: list[tuple[str, str, LineString]] = []
    for i, n in enumerate(names):
        a = polys[n]
        for j in _near(tree, a, GAP_TOLERANCE_M):
            if j <= i:
                continue
            m, b = names[j], polys[names[j]]
            overlap = a.intersection(b).area
            if overlap > OVERLAP_TOLERANCE_M2:
                problems.add((n, m), f"areas {n!r} and {m!r} overlap ({overlap:.6g} m²)")
                continue
            length, merged = _shared_edge(a, b)
            if merged is None:
                gap = a.distance(b)
                if gap > LENGTH_TOLERANCE_M:
                    problems.add(
                        (n, m),
                        f"areas {n!r} and {m!r} are {gap:.6g} m apart but share no edge (a gap "
                        f"under {GAP_TOLERANCE_M} m: join them along an edge or move them apart)",
                    )
                continue  # otherwise they touch at a point only: no interface, no problem
            if not isinstance(merged, LineString):
                problems.add(
                    (n, m),
                    f"areas {n!r} and {m!r} share {len(list(_flat(merged)))} separate boundary "
                    "pieces; the map needs one straight interface per pair (split an area)",
                )
                continue
            ends = sorted([merged.coords[0], merged.coords[-1]])
            chord = LineString(ends)
            if merged.is_ring or chord.hausdorff_distance(merged) > LENGTH_TOLERANCE_M:
                problems.add(
                    (n, m),
                    f"areas {n!r} and {m!r} share a boundary that is not straight "
                    f"({length:.6g} m with a bend); the map needs one straight interface per "
                    "pair (split an area at the bend)",
                )
                continue
            found.append((n, m, chord))
    return found


def _rectangle(u: Point, v: Point, t: float) -> Polygon:
    """The ``t`` thick rectangle right of ``u -> v`` (outside a CCW ring), extended by ``t``."""
    (ux, uy), (vx, vy) = u, v
    length = math.hypot(vx - ux, vy - uy)
    dx, dy = (vx - ux) / length * t, (vy - uy) / length * t
    nx, ny = dy, -dx  # right-hand normal: a CCW ring has its interior on the left
    p0, p1 = (ux - dx, uy - dy), (vx + dx, vy + dy)
    return Polygon([p0, p1, (p1[0] + nx, p1[1] + ny), (p0[0] + nx, p0[1] + ny)])


def _walls(
    polys: dict[str, Polygon], thickness: float
) -> list[tuple[str, Polygon, tuple[str, ...]]]:
    """The walls (name, polygon, areas touching it); see the module docstring."""
    names = sorted(polys)
    tree = shapely.STRtree([polys[n] for n in names])
    all_areas = shapely.union_all([polys[n] for n in names])
    placed: list[Polygon] = []
    walls: list[tuple[str, Polygon, tuple[str, ...]]] = []
    for n in names:
        others = shapely.union_all(
            [polys[names[j]] for j in _near(tree, polys[n], LENGTH_TOLERANCE_M) if names[j] != n]
        )
        ring = list(polys[n].exterior.coords)  # closed, counter-clockwise
        k = 0
        for u, v in itertools.pairwise(ring):
            free = LineString([u, v]).difference(others)
            for part in _flat(free):
                if not isinstance(part, LineString) or part.length <= LENGTH_TOLERANCE_M:
                    continue
                region = _rectangle(part.coords[0], part.coords[-1], thickness)
                region = region.difference(all_areas)
                if placed:
                    hits = shapely.intersects(placed, region)  # vectorised over the walls
                    if hits.any():
                        near_walls = [w for w, hit in zip(placed, hits, strict=True) if hit]
                        region = region.difference(shapely.union_all(near_walls))
                for piece in sorted(_clean_polygons(region), key=lambda p: p.bounds):
                    touched = _touching(tree, names, piece)
                    if not touched:
                        # Corner fill beyond another wall (at an obtuse corner): no robot can
                        # reach it without crossing a wall that touches an area, so leave it out.
                        continue
                    walls.append((f"W_{n}_{k}", piece, touched))
                    placed.append(piece)
                    k += 1
    return walls


def _touching(tree: shapely.STRtree, names: list[str], geom: BaseGeometry) -> tuple[str, ...]:
    return tuple(names[j] for j in _near(tree, geom, TOUCH_TOLERANCE_M))


def _derive(plan: FloorPlan) -> _Derived:
    where = f"plan {plan.name!r}"
    problems = _Problems(where)
    polys = _snap_areas(plan, problems)
    problems.raise_if_any()
    for n in sorted(polys):
        radius = shapely.maximum_inscribed_circle(polys[n]).length
        if 2 * radius < MIN_WIDTH_M:
            problems.add(
                (n,),
                f"area {n!r} is a sliver: its widest inscribed circle is {2 * radius:.3g} m "
                f"across, under the minimum width {MIN_WIDTH_M} m",
            )
    interfaces = _interfaces(polys, problems)
    joined = {a for pair in interfaces for a in pair[:2]}
    if len(polys) > 1:
        for n in sorted(set(polys) - joined):
            problems.add((n,), f"area {n!r} shares no edge with any other area (unreachable)")
    problems.raise_if_any()

    names = sorted(polys)
    tree = shapely.STRtree([polys[n] for n in names])
    walls = _walls(polys, plan.wall_thickness_m)
    obstacles = []
    for o in plan.obstacles:
        geom = Polygon(o.polygon)
        obstacles.append((o.name, geom, _touching(tree, names, geom)))
    virtual: list[tuple[str, BaseGeometry, tuple[str, ...]]] = []
    for v in plan.virtual:
        vgeom: BaseGeometry = Polygon(v.vertices) if v.closed else LineString(v.vertices)
        virtual.append((v.name, vgeom, _touching(tree, names, vgeom)))
    for kind, items in (("obstacle", obstacles), ("virtual boundary", virtual)):
        for bname, _, touched in items:
            if not touched:
                problems.add((bname,), f"{kind} {bname!r} touches no area")

    # Derived names must not clash with the plan's names or each other (I_a_b_c is ambiguous).
    owners: dict[str, list[str]] = {}
    specs: tuple[AreaSpec | ObstacleSpec | VirtualSpec, ...] = (
        *plan.areas,
        *plan.obstacles,
        *plan.virtual,
    )
    for spec in specs:
        owners.setdefault(spec.name, []).append(spec.name)
    for a, b, _ in interfaces:
        for prefix in ("I", "O", "E"):
            owners.setdefault(f"{prefix}_{a}_{b}", []).append(f"{a}|{b}")
    for w, _, _ in walls:
        owners.setdefault(w, []).append(w)
    for node, who in sorted(owners.items()):
        if len(who) > 1:
            problems.add(
                tuple(x for x in who if "|" not in x) or (node,),
                f"the derived name {node!r} is used twice ({', '.join(who)}); rename a feature",
            )
    problems.raise_if_any()
    # Snapping that only inserted vertices on an edge changes nothing load_map sees: keep the
    # outline as drawn so the map reads like the plan.
    written = {}
    for area in plan.areas:
        drawn = orient(Polygon(area.polygon), 1.0)
        written[area.name] = drawn if drawn.equals(polys[area.name]) else polys[area.name]
    return _Derived(polys, written, interfaces, walls, obstacles, virtual)


# ------------------------------------------------------------------------------------- writing
def _round(points: Sequence[Sequence[float]]) -> list[Point]:
    # +0.0 turns -0.0 into 0.0
    return [(round(x, _ROUND_DIGITS) + 0.0, round(y, _ROUND_DIGITS) + 0.0) for x, y in points]


def _ring_of(poly: Polygon, *, exact: bool) -> list[Point]:
    coords = list(orient(poly, 1.0).exterior.coords)[:-1]
    pts = [(float(x), float(y)) for x, y in coords] if exact else _round(coords)
    return [p for i, p in enumerate(pts) if p != pts[i - 1]]  # rounding may repeat a point


def build_graph(plan: FloorPlan) -> Graph:
    """Derive the semantic map of a plan (see the module docstring) as an rdflib graph.

    Node IRIs are ``https://w3id.org/semnav/maps/<plan.name>#<node>``.

    Raises:
        PlanError: naming the feature(s), for a plan that breaks a rule.

    Example:
        >>> plan = FloorPlan(name="p", areas=[AreaSpec(name="A", polygon=[(0, 0), (1, 0), (0, 1)])])
        >>> len(set(build_graph(plan).subjects(RDF.type, SEMNAV.Wall)))
        3
    """
    d = _derive(plan)
    ns = Namespace(f"https://w3id.org/semnav/maps/{plan.name}#")
    g = Graph()
    g.bind("sn", SEMNAV)
    g.bind("geo", GEO)
    g.bind("", ns)

    def node(name: str, cls: Any, wkt: str | None) -> None:
        g.add((ns[name], RDF.type, cls))
        if wkt is not None:
            geom = BNode()  # inlined as [ ... ] by the Turtle serializer: output is deterministic
            g.add((ns[name], GEO.hasGeometry, geom))
            g.add((geom, GEO.asWKT, Literal(wkt, datatype=GEO.wktLiteral)))

    specs = {a.name: a for a in plan.areas}
    for name in sorted(d.areas):
        node(name, SEMNAV.Area, polygon_wkt(_ring_of(d.written[name], exact=True)))
        spec = specs[name]
        # xsd:decimal from the shortest repr: the Turtle reads "0.5", not "5e-01"
        if spec.speed_limit_mps is not None:
            g.add((ns[name], SEMNAV.speedLimit, Literal(Decimal(repr(spec.speed_limit_mps)))))
        if spec.clearance_m is not None:
            g.add((ns[name], SEMNAV.clearance, Literal(Decimal(repr(spec.clearance_m)))))
        if spec.keep_out:
            g.add((ns[name], SEMNAV.keepOut, Literal(True)))
    for a, b, line in d.interfaces:
        suffix = f"{a}_{b}"
        i, o, e = f"I_{suffix}", f"O_{suffix}", f"E_{suffix}"
        node(i, SEMNAV.Interface, linestring_wkt([(float(x), float(y)) for x, y in line.coords]))
        node(o, SEMNAV.Objective, None)
        node(e, SEMNAV.Event, None)
        g.add((ns[i], SEMNAV.hasObjective, ns[o]))
        g.add((ns[i], SEMNAV.hasEvent, ns[e]))
        g.add((ns[a], SEMNAV.hasInterface, ns[i]))
        g.add((ns[b], SEMNAV.hasInterface, ns[i]))
    boundaries = [
        *((w, SEMNAV.Wall, polygon_wkt(_ring_of(p, exact=False)), t) for w, p, t in d.walls),
        *((o, SEMNAV.Obstacle, polygon_wkt(_ring_of(p, exact=True)), t) for o, p, t in d.obstacles),
        *(
            (
                v,
                SEMNAV.VirtualBoundary,
                polygon_wkt(_ring_of(p, exact=True))
                if isinstance(p, Polygon)
                else linestring_wkt([(float(x), float(y)) for x, y in p.coords]),
                t,
            )
            for v, p, t in d.virtual
        ),
    ]
    for name, cls, wkt, touched in boundaries:
        node(name, cls, wkt)
        for area in touched:
            g.add((ns[area], SEMNAV.hasBoundary, ns[name]))
    return g


def build_turtle(plan: FloorPlan) -> str:
    """The plan's semantic map as Turtle that ``load_map`` accepts; deterministic.

    Example:
        >>> plan = FloorPlan(name="p", areas=[AreaSpec(name="A", polygon=[(0, 0), (1, 0), (0, 1)])])
        >>> build_turtle(plan).splitlines()[0]
        "# Generated by semnav_env.semantics.builder from plan 'p' (areas 1, obstacles 0, ..."
    """
    header = (
        f"# Generated by semnav_env.semantics.builder from plan {plan.name!r} "
        f"(areas {len(plan.areas)}, obstacles {len(plan.obstacles)}, "
        f"virtual boundaries {len(plan.virtual)}); edit the plan, not this file.\n"
    )
    return header + build_graph(plan).serialize(format="turtle")


def build_map(plan: FloorPlan, *, source: str | None = None) -> SemanticMap:
    """Build the plan's map and validate it like ``load_map`` does (SHACL and geometry).

    Args:
        plan: the floor plan.
        source: what error messages and ``SemanticMap.source`` call the map (default
            ``<plan NAME>``).

    Raises:
        PlanError: for a plan that breaks a rule. (A ``MapError`` would be a builder bug.)

    Example:
        >>> plan = FloorPlan(name="p", areas=[AreaSpec(name="A", polygon=[(0, 0), (1, 0), (0, 1)])])
        >>> sorted(build_map(plan).world.areas)
        ['A']
    """
    return load_map_from_graph(build_graph(plan), source or f"<plan {plan.name}>")


__all__ = [
    "GAP_TOLERANCE_M",
    "LENGTH_TOLERANCE_M",
    "MIN_WIDTH_M",
    "SLIVER_AREA_M2",
    "TOUCH_TOLERANCE_M",
    "AreaSpec",
    "FloorPlan",
    "ObstacleSpec",
    "PlanError",
    "VirtualSpec",
    "build_graph",
    "build_map",
    "build_turtle",
    "plan_from_geojson",
    "plan_to_geojson",
]
