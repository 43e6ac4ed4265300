"""Turtle -> validated semantic map.

Loading runs in stages, each collecting every problem it finds before it raises one
:class:`MapError` that lists them (the first ``MAX_REPORTED``), each naming its node:

1. parse the Turtle (a syntax error names the line);
2. vocabulary: every IRI in our namespace must be a term of the closed ``SEMNAV`` namespace;
3. structure: the SHACL shapes in ``shapes.ttl`` (pyshacl), e.g. an Interface joined by exactly
   two areas, geometry present and typed ``geo:wktLiteral``;
4. derivation of the typed :class:`WorldModel` (WKT parsing, polygon validity, the WKT type each
   class needs, unique node names);
5. geometry across nodes (shapely): each interface line lies on the shared edge of its two areas,
   no two areas overlap (STRtree, so it scales to hundreds of areas), and no boundary reaches
   more than ``BOUNDARY_MARGIN_M`` beyond the areas' bounding box.

Stages 3-5 only run if the earlier ones passed, because their messages would mostly repeat the
earlier problem (a missing geometry is also an unparsable one).

The derivation (stage 4) is also what :class:`SemanticMap` re-runs after every run-time edit, so
it reads the graph directly (no SPARQL: it touches every node, and triple pattern lookups are the
fastest rdflib offers) and memoises parsed WKT strings.
"""

from __future__ import annotations

import difflib
import functools
import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from importlib import resources
from types import SimpleNamespace

import shapely
from rdflib import RDF, BNode, Graph, Literal, URIRef
from rdflib.namespace import SH
from rdflib.term import Node
from shapely.geometry import LineString, Polygon
from shapely.validation import explain_validity

from semnav_env.semantics.errors import MapError, Problem
from semnav_env.semantics.model import (
    Area,
    Boundary,
    BoundaryKind,
    Event,
    Interface,
    Objective,
    Point,
    WorldModel,
)
from semnav_env.semantics.vocab import GEO, SEMNAV, SEMNAV_IRI

EDGE_TOLERANCE_M = 1e-3  # an interface line may sit this far off its areas' shared edge
OVERLAP_TOLERANCE_M2 = 1e-6  # interior intersection of two areas allowed (float noise)
# How far a boundary may reach beyond the bounding box of all areas. Walls line the areas they
# bound (a wall's thickness, a few cm to a few dm, lies outside them); anything much farther
# is unreachable by every robot and almost always a typo (90000 for 9), which would also make
# every map-sized structure (plots, observation bounds) absurdly large.
BOUNDARY_MARGIN_M = 10.0
# The largest sn:speedLimit a map may give [m/s]. A limit binds only below a robot's own top
# speed (1 m/s by default); far above every mobile robot's (36 km/h here) it can only be a typo.
MAX_SPEED_LIMIT_MPS = 10.0

TERMS: frozenset[str] = frozenset(SEMNAV_IRI + n for n in SEMNAV.__annotations__)

BOUNDARY_CLASSES: Mapping[URIRef, BoundaryKind] = {
    SEMNAV.Wall: BoundaryKind.WALL,
    SEMNAV.Obstacle: BoundaryKind.OBSTACLE,
    SEMNAV.VirtualBoundary: BoundaryKind.VIRTUAL,
}
# The classes a node may have at most one of (sn:Boundary is the abstract superclass of the kinds).
LEAF_CLASSES = (
    SEMNAV.Area,
    SEMNAV.Interface,
    SEMNAV.Wall,
    SEMNAV.Obstacle,
    SEMNAV.VirtualBoundary,
    SEMNAV.Objective,
    SEMNAV.Event,
)


# --------------------------------------------------------------------------------------- names
def local_name(node: Node) -> str:
    """The node's name: its IRI's local part (after '#', else after the last '/').

    Example:
        >>> local_name(URIRef("https://w3id.org/semnav/maps/example#S0"))
        'S0'
    """
    s = str(node)
    for sep in ("#", "/"):
        if sep in s:
            tail = s.rsplit(sep, 1)[1]
            if tail:
                return tail
    return s


def _short(iri: str) -> str:
    return "sn:" + iri[len(SEMNAV_IRI) :] if iri.startswith(SEMNAV_IRI) else iri


# ----------------------------------------------------------------------------------------- WKT
_WKT_RE = re.compile(r"^\s*([A-Za-z]+)\s*(?:(?:Z|M|ZM)\s*)?\((.*)\)\s*$", re.DOTALL)
_CRS_RE = re.compile(r"^\s*<[^>]*>\s*")  # GeoSPARQL allows a leading CRS IRI
_RING_RE = re.compile(r"\(([^()]*)\)")


class WktError(ValueError):
    """A WKT literal that does not describe the geometry a node needs."""


def _points(text: str) -> list[Point]:
    pts: list[Point] = []
    for pair in text.split(","):
        nums = pair.split()
        if len(nums) != 2:
            raise WktError(f"expected 'x y' coordinate pairs, got {pair.strip()!r}")
        try:
            x, y = float(nums[0]), float(nums[1])
        except ValueError:
            raise WktError(f"not a number in {pair.strip()!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise WktError(f"non-finite coordinate in {pair.strip()!r}")
        pts.append((x, y))
    return pts


def _dedupe(pts: list[Point]) -> list[Point]:
    out: list[Point] = []
    for p in pts:
        if not out or p != out[-1]:
            out.append(p)
    return out


@functools.lru_cache(maxsize=8192)
def parse_wkt(wkt: str) -> tuple[str, tuple[Point, ...]]:
    """Parse a 2-D POLYGON (one ring, no holes) or LINESTRING.

    Returns ``(kind, points)``: kind ``"POLYGON"`` with a counter-clockwise ring, not closed, or
    ``"LINESTRING"``. Raises :class:`WktError` with a readable reason. Memoised (pure function of
    an immutable string) so re-deriving the world after an edit only parses the edited element.

    Example:
        >>> parse_wkt("POLYGON ((0 0, 0 1, 1 1, 1 0, 0 0))")
        ('POLYGON', ((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)))
    """
    m = _WKT_RE.match(_CRS_RE.sub("", wkt, count=1))
    if m is None:
        raise WktError(f"unparsable WKT {wkt[:60]!r}")
    kind, body = m.group(1).upper(), m.group(2)
    if kind == "LINESTRING":
        if "(" in body:
            raise WktError(f"unparsable LINESTRING {wkt[:60]!r}")
        pts = _dedupe(_points(body))
        if len(pts) < 2:
            raise WktError("LINESTRING has fewer than 2 distinct points")
        return kind, tuple(pts)
    if kind == "POLYGON":
        rings = _RING_RE.findall(body)
        if not rings or _RING_RE.sub("", body).replace(",", "").strip():
            raise WktError(f"unparsable POLYGON {wkt[:60]!r}")
        if len(rings) > 1:
            raise WktError("POLYGON with holes is not supported (give one exterior ring)")
        pts = _dedupe(_points(rings[0]))
        if len(pts) > 1 and pts[0] == pts[-1]:
            pts.pop()  # stored not closed
        if len(pts) < 3:
            raise WktError(f"POLYGON has fewer than 3 distinct points ({len(pts)})")
        poly = Polygon(pts)
        if not poly.is_valid:
            raise WktError(f"invalid POLYGON: {explain_validity(poly)}")
        if poly.area <= 0.0:
            raise WktError("POLYGON has zero area")
        if not poly.exterior.is_ccw:
            pts = [pts[0], *reversed(pts[1:])]
        return kind, tuple(pts)
    raise WktError(f"geometry is a {kind}; only POLYGON and LINESTRING are used")


def polygon_wkt(points: Iterable[Point]) -> str:
    """WKT of a closed ring through ``points`` (which are not closed)."""
    pts = list(points)
    return "POLYGON ((" + ", ".join(f"{x!r} {y!r}" for x, y in [*pts, pts[0]]) + "))"


def linestring_wkt(points: Iterable[Point]) -> str:
    """WKT of a polyline through ``points``."""
    return "LINESTRING (" + ", ".join(f"{x!r} {y!r}" for x, y in points) + ")"


# ------------------------------------------------------------------------------------- parsing
def parse_turtle(data: str, source: str) -> Graph:
    """Parse Turtle text; a syntax error becomes a :class:`MapError` naming the line."""
    graph = Graph()
    try:
        graph.parse(data=data, format="turtle")
    except SyntaxError as exc:  # rdflib's BadSyntax is a SyntaxError subclass
        line = getattr(exc, "lines", None)
        why = getattr(exc, "_why", None) or str(exc).splitlines()[0]
        where = f"line {line + 1}: " if isinstance(line, int) else ""
        raise MapError(source, [Problem("", f"not valid Turtle: {where}{why}")]) from None
    except Exception as exc:  # rdflib raises assorted errors (bad IRIs, bad prefixes)
        raise MapError(source, [Problem("", f"not valid Turtle: {exc}")]) from None
    return graph


def check_terms(graph: Graph) -> list[Problem]:
    """Every IRI in the semnav namespace must be a term of the closed vocabulary."""
    problems: dict[tuple[str, str], Problem] = {}
    for s, p, o in graph:
        for position, term in (("subject", s), ("predicate", p), ("object", o)):
            if isinstance(term, URIRef) and str(term).startswith(SEMNAV_IRI):
                if str(term) in TERMS:
                    continue
                name = str(term)[len(SEMNAV_IRI) :]
                close = difflib.get_close_matches(name, SEMNAV.__annotations__, n=1)
                hint = f" (did you mean sn:{close[0]}?)" if close else ""
                node = local_name(s) if position != "subject" else local_name(term)
                msg = f"unknown term sn:{name} used as {position}{hint}"
                problems.setdefault((node, msg), Problem(node, msg))
    return sorted(problems.values(), key=lambda p: (p.node, p.message))


@functools.cache
def _shapes_graph() -> Graph:
    text = resources.files("semnav_env.semantics").joinpath("shapes.ttl").read_text("utf-8")
    return Graph().parse(data=text, format="turtle")


def _path_text(graph: Graph, path: Node | None) -> str:
    if path is None:
        return ""
    if isinstance(path, URIRef):
        return _short(str(path)).replace(str(GEO), "geo:")
    inverse = graph.value(path, SH.inversePath)
    if inverse is not None:
        return "^" + _path_text(graph, inverse)
    items = list(graph.items(path))  # an RDF list: a sequence path
    if items:
        return "/".join(_path_text(graph, i) for i in items)
    return "?"


def check_shapes(graph: Graph) -> list[Problem]:
    """Run the SHACL shapes (``shapes.ttl``) and translate the report into problems."""
    import pyshacl  # imported lazily: it is slow to import and only loading needs it

    try:
        conforms, report, _ = pyshacl.validate(
            graph, shacl_graph=_shapes_graph(), inference="none", abort_on_first=False
        )
    except Exception as exc:  # a pyshacl failure must still read as a map problem
        return [Problem("", f"SHACL validation could not run: {type(exc).__name__}: {exc}")]
    if conforms:
        return []
    problems: set[Problem] = set()
    for result in report.subjects(RDF.type, SH.ValidationResult):
        focus = report.value(result, SH.focusNode)
        path = _path_text(report, report.value(result, SH.resultPath))
        message = report.value(result, SH.resultMessage)
        text = str(message) if message is not None else "violates a shape"
        if path:
            text = f"{text} [{path}]"
        if path == "^sn:hasInterface" and focus is not None:
            linked = sorted(local_name(a) for a in graph.subjects(SEMNAV.hasInterface, focus))
            text += f"; linked from {len(linked)}: {', '.join(linked) or 'none'}"
        value = report.value(result, SH.value)
        if value is not None and not isinstance(value, BNode):
            text += f"; value {local_name(value) if isinstance(value, URIRef) else value!s}"
        node = "" if focus is None or isinstance(focus, BNode) else local_name(focus)
        if isinstance(focus, BNode):
            owners = [local_name(s) for s in graph.subjects(GEO.hasGeometry, focus)]
            node = owners[0] if owners else ""
            text = f"geometry: {text}"
        problems.add(Problem(node, text))
    return sorted(problems, key=lambda p: (p.node, p.message))


# ---------------------------------------------------------------------------------- derivation
# Plain attribute access: DefinedNamespace lookups are slow enough to matter in re-derivation.
_T = SimpleNamespace(
    **{n: URIRef(SEMNAV_IRI + n) for n in SEMNAV.__annotations__},
    hasGeometry=GEO.hasGeometry,
    asWKT=GEO.asWKT,
    type=RDF.type,
)


class _Index:
    """The graph's triples in two dicts, built in one pass.

    ``derive_world`` asks about 50 questions per node; answering them from dicts instead of
    rdflib's store makes re-deriving the snapshot after an edit several times faster.
    """

    def __init__(self, graph: Graph) -> None:
        self.out: dict[tuple[Node, Node], list[Node]] = {}
        self.inv: dict[tuple[Node, Node], list[Node]] = {}
        for s, p, o in graph:
            self.out.setdefault((s, p), []).append(o)
            self.inv.setdefault((p, o), []).append(s)

    def objects(self, s: Node, p: Node) -> list[Node]:
        return self.out.get((s, p), [])

    def subjects(self, p: Node, o: Node) -> list[Node]:
        return self.inv.get((p, o), [])

    def value(self, s: Node, p: Node) -> Node | None:
        values = self.out.get((s, p))
        return values[0] if values else None


def _one(
    graph: Graph, s: Node, p: URIRef, what: str, name: str, problems: list[Problem]
) -> Node | None:
    values = list(graph.objects(s, p))
    if len(values) > 1:
        problems.append(Problem(name, f"has {len(values)} values of {what}, expected at most 1"))
    return values[0] if values else None


def _geometry(
    graph: Graph, node: Node, name: str, cls: str, problems: list[Problem]
) -> tuple[str, tuple[Point, ...]] | None:
    geoms = list(graph.objects(node, _T.hasGeometry))
    if len(geoms) != 1:
        problems.append(
            Problem(name, f"{cls} has {len(geoms)} geo:hasGeometry, expected exactly 1")
            if geoms
            else Problem(name, f"{cls} has no geometry (geo:hasGeometry/geo:asWKT)")
        )
        return None
    wkts = list(graph.objects(geoms[0], _T.asWKT))
    if len(wkts) != 1:
        problems.append(Problem(name, f"{cls} geometry has {len(wkts)} geo:asWKT, expected 1"))
        return None
    try:
        return parse_wkt(str(wkts[0]))
    except WktError as exc:
        problems.append(Problem(name, f"{cls} geometry: {exc}"))
        return None


def _number(lit: Node | None, name: str, what: str, problems: list[Problem]) -> float | None:
    if lit is None:
        return None
    value = lit.toPython() if isinstance(lit, Literal) else None
    if isinstance(value, bool) or not isinstance(value, (int, float, Decimal)):
        problems.append(Problem(name, f"{what} must be a number, got {lit!s}"))
        return None
    f = float(value)
    if not math.isfinite(f):
        problems.append(Problem(name, f"{what} must be finite, got {lit!s}"))
        return None
    return f


def speed_limit_problem(speed: float) -> str | None:
    """Why ``speed`` [m/s] cannot be an area's sn:speedLimit, or None if it can."""
    if not 0.0 < speed <= MAX_SPEED_LIMIT_MPS:
        return (
            f"sn:speedLimit must be > 0 and at most {MAX_SPEED_LIMIT_MPS:g} m/s (above any "
            f"robot's top speed), got {speed:g}"
        )
    return None


def clearance_problem(clearance: float, polygon: tuple[Point, ...] | None) -> str | None:
    """Why ``clearance`` [m] cannot be the sn:clearance of the area ``polygon``, or None.

    The clearance is the distance robots keep from walls and each other in the area (the
    MPC's soft radius, centre to wall). One wider than the area's narrower side (of its
    bounding box) could not be kept from the walls on both sides of it by any robot.
    """
    if clearance < 0.0:
        return f"sn:clearance must be >= 0 m, got {clearance:g}"
    if polygon is not None:
        xs, ys = [p[0] for p in polygon], [p[1] for p in polygon]
        width = min(max(xs) - min(xs), max(ys) - min(ys))
        if clearance > width:
            return (
                f"sn:clearance {clearance:g} m is wider than the area (its narrower side "
                f"is {width:g} m): no robot in it could keep that distance from its walls"
            )
    return None


@dataclass
class _Derivation:
    """What the steps of :func:`derive_world` share: the indexed graph, the problems found so
    far, every named node's name and classes, and the named nodes by class (sorted by name)."""

    graph: Graph
    problems: list[Problem] = field(default_factory=list)
    names: dict[Node, str] = field(default_factory=dict)
    classes: dict[Node, list[URIRef]] = field(default_factory=dict)
    by_class: dict[str, list[tuple[Node, str]]] = field(default_factory=dict)

    def nodes_of(self, cls: URIRef) -> list[tuple[Node, str]]:
        return self.by_class.get(str(cls), [])


def derive_world(
    graph: Graph, source: str, version: int = 0
) -> tuple[WorldModel | None, list[Problem]]:
    """Build the typed snapshot from the graph, collecting problems instead of raising.

    Returns ``(world, problems)``; ``world`` is None when there are problems. One step per
    node class, in this order (problems come out in it): naming, boundaries, interface lines,
    areas, objectives, events, then the interfaces assembled.
    """
    d = _Derivation(_Index(graph))  # type: ignore[arg-type]  # one pass, then dict lookups
    _name_nodes(d)
    boundaries = _derive_boundaries(d)
    iface_lines = _derive_interface_lines(d)
    areas = _derive_areas(d)
    objectives = _derive_objectives(d, iface_lines)
    events = _derive_events(d)
    interfaces = _assemble_interfaces(d, iface_lines, areas, objectives, events)
    problems = d.problems
    if not areas and not problems:
        problems.append(Problem("", "the map has no sn:Area"))
    if problems:
        return None, problems
    world = WorldModel(
        source=source,
        areas=areas,
        interfaces=interfaces,
        boundaries=boundaries,
        objectives=objectives,
        events=events,
        version=version,
    )
    return world, []


def _name_nodes(d: _Derivation) -> None:
    """Every node of a leaf class: its name (unique, an IRI) and its classes (exactly one)."""
    graph, problems, names, classes = d.graph, d.problems, d.names, d.classes
    by_name: dict[str, Node] = {}
    for cls in LEAF_CLASSES:
        for node in graph.subjects(_T.type, cls):
            classes.setdefault(node, []).append(cls)
    for node in graph.subjects(_T.type, _T.Boundary):
        if node not in classes:
            problems.append(
                Problem(
                    local_name(node),
                    "typed only sn:Boundary (abstract): use sn:Wall, sn:Obstacle or "
                    "sn:VirtualBoundary",
                )
            )
    for node, cls_list in sorted(classes.items(), key=lambda kv: str(kv[0])):
        if isinstance(node, BNode):
            problems.append(
                Problem("", f"a {_short(str(cls_list[0]))} is a blank node; give it an IRI")
            )
            continue
        name = local_name(node)
        if len(cls_list) > 1:
            kinds = ", ".join(_short(str(c)) for c in cls_list)
            problems.append(Problem(name, f"has several classes ({kinds}); give it exactly one"))
        if name in by_name:
            problems.append(
                Problem(name, f"name is not unique: {by_name[name]} and {node} share it")
            )
            continue
        by_name[name] = node
        names[node] = name
    for n, c in classes.items():
        if n in names:
            d.by_class.setdefault(str(c[0]), []).append((n, names[n]))
    for members in d.by_class.values():
        members.sort(key=lambda t: t[1])


def _derive_boundaries(d: _Derivation) -> dict[str, Boundary]:
    """Walls, obstacles (polygons) and virtual boundaries (polygons or polylines)."""
    boundaries: dict[str, Boundary] = {}
    for cls, kind in BOUNDARY_CLASSES.items():
        for node, name in d.nodes_of(cls):
            g = _geometry(d.graph, node, name, kind.value, d.problems)
            if g is None:
                continue
            wkt_kind, pts = g
            if kind.physical and wkt_kind != "POLYGON":
                d.problems.append(Problem(name, f"a {kind.value} needs a POLYGON, got {wkt_kind}"))
                continue
            boundaries[name] = Boundary(
                name=name, kind=kind, vertices=pts, closed=wkt_kind == "POLYGON"
            )
    return boundaries


def _derive_interface_lines(d: _Derivation) -> dict[str, tuple[Point, Point]]:
    """Each interface's line (before areas: areas list only their interfaces' names), and the
    check that it joins exactly two areas."""
    graph, problems, names = d.graph, d.problems, d.names
    iface_lines: dict[str, tuple[Point, Point]] = {}
    for node, name in d.nodes_of(_T.Interface):
        g = _geometry(graph, node, name, "Interface", problems)
        if g is not None:
            if g[0] != "LINESTRING" or len(g[1]) != 2:
                problems.append(
                    Problem(
                        name,
                        f"an Interface needs a 2-point LINESTRING, got {g[0]} "
                        f"with {len(g[1])} points",
                    )
                )
            else:
                iface_lines[name] = (g[1][0], g[1][1])
        joined = sorted(names.get(a, local_name(a)) for a in graph.subjects(_T.hasInterface, node))
        if len(joined) != 2:
            problems.append(
                Problem(
                    name,
                    f"an Interface must join exactly 2 areas (sn:hasInterface from "
                    f"{len(joined)}: {', '.join(joined) or 'none'})",
                )
            )
    return iface_lines


def _derive_areas(d: _Derivation) -> dict[str, Area]:
    """Areas: polygon, interfaces, boundaries and labels (speed limit, clearance, keep-out)."""
    graph, problems, names, classes = d.graph, d.problems, d.names, d.classes
    areas: dict[str, Area] = {}
    for node, name in d.nodes_of(_T.Area):
        g = _geometry(graph, node, name, "Area", problems)
        if g is not None and g[0] != "POLYGON":
            problems.append(Problem(name, f"an Area needs a POLYGON, got {g[0]}"))
            g = None
        iface_names, boundary_names = [], []
        for i in graph.objects(node, _T.hasInterface):
            if _T.Interface not in classes.get(i, ()):
                problems.append(
                    Problem(name, f"sn:hasInterface {local_name(i)} is not an Interface")
                )
            else:
                # .get: a node whose name another namespace already took has no entry (its
                # clash is reported as a problem above).
                iface_names.append(names.get(i, local_name(i)))
        for b in graph.objects(node, _T.hasBoundary):
            if not any(c in BOUNDARY_CLASSES for c in classes.get(b, ())):
                problems.append(
                    Problem(
                        name,
                        f"sn:hasBoundary {local_name(b)} is not a Wall, Obstacle or "
                        "VirtualBoundary",
                    )
                )
            else:
                boundary_names.append(names.get(b, local_name(b)))
        speed = _number(
            _one(graph, node, _T.speedLimit, "sn:speedLimit", name, problems),
            name,
            "sn:speedLimit",
            problems,
        )
        if speed is not None:
            why = speed_limit_problem(speed)
            if why:
                problems.append(Problem(name, why))
        clearance = _number(
            _one(graph, node, _T.clearance, "sn:clearance", name, problems),
            name,
            "sn:clearance",
            problems,
        )
        if clearance is not None:
            why = clearance_problem(clearance, g[1] if g is not None else None)
            if why:
                problems.append(Problem(name, why))
        keep = _one(graph, node, _T.keepOut, "sn:keepOut", name, problems)
        keep_value = keep.toPython() if isinstance(keep, Literal) else None
        if keep is not None and not isinstance(keep_value, bool):
            problems.append(Problem(name, f"sn:keepOut must be a boolean, got {keep!s}"))
        if g is None:
            continue
        areas[name] = Area(
            name=name,
            polygon=g[1],
            interfaces=tuple(sorted(set(iface_names))),
            boundaries=tuple(sorted(set(boundary_names))),
            speed_limit_mps=speed,
            clearance_m=clearance,
            keep_out=keep_value is True,
        )
    return areas


def _derive_objectives(
    d: _Derivation, iface_lines: Mapping[str, tuple[Point, Point]]
) -> dict[str, Objective]:
    """Objectives: each belongs to exactly one interface; its line is its own geometry or
    else its interface's."""
    graph, problems, names = d.graph, d.problems, d.names
    objectives: dict[str, Objective] = {}
    for node, name in d.nodes_of(_T.Objective):
        owners = sorted(names[i] for i in graph.subjects(_T.hasObjective, node) if i in names)
        if len(owners) != 1:
            problems.append(
                Problem(
                    name,
                    f"an Objective must belong to exactly 1 interface "
                    f"(sn:hasObjective from {len(owners)})",
                )
            )
            continue
        line = iface_lines.get(owners[0])
        if (graph.value(node, _T.hasGeometry)) is not None:
            g = _geometry(graph, node, name, "Objective", problems)
            if g is None:
                continue
            if g[0] != "LINESTRING" or len(g[1]) != 2:
                problems.append(Problem(name, "an Objective geometry must be a 2-point LINESTRING"))
                continue
            line = (g[1][0], g[1][1])
        if line is not None:
            objectives[name] = Objective(name=name, line=line, interface=owners[0])
    return objectives


def _derive_events(d: _Derivation) -> dict[str, Event]:
    """Events: each belongs to exactly one interface."""
    events: dict[str, Event] = {}
    for node, name in d.nodes_of(_T.Event):
        owners = sorted(d.names[i] for i in d.graph.subjects(_T.hasEvent, node) if i in d.names)
        if len(owners) != 1:
            d.problems.append(
                Problem(
                    name,
                    f"an Event must belong to exactly 1 interface (sn:hasEvent from {len(owners)})",
                )
            )
            continue
        events[name] = Event(name=name, interface=owners[0])
    return events


def _assemble_interfaces(
    d: _Derivation,
    iface_lines: Mapping[str, tuple[Point, Point]],
    areas: Mapping[str, Area],
    objectives: Mapping[str, Objective],
    events: Mapping[str, Event],
) -> dict[str, Interface]:
    """The interfaces with a line and two derived areas, with their objectives and events."""
    graph, problems, names, classes = d.graph, d.problems, d.names, d.classes
    objectives_of: dict[str, list[str]] = {}
    events_of: dict[str, list[str]] = {}
    for o in objectives.values():
        objectives_of.setdefault(o.interface, []).append(o.name)
    for e in events.values():
        events_of.setdefault(e.interface, []).append(e.name)
    interfaces: dict[str, Interface] = {}
    for node, name in d.nodes_of(_T.Interface):
        joined = sorted(
            names[a] for a in graph.subjects(_T.hasInterface, node) if names.get(a) in areas
        )
        if name not in iface_lines or len(joined) != 2:
            continue
        for on in graph.objects(node, _T.hasObjective):
            if _T.Objective not in classes.get(on, ()):
                problems.append(
                    Problem(name, f"sn:hasObjective {local_name(on)} is not an Objective")
                )
        for en in graph.objects(node, _T.hasEvent):
            if _T.Event not in classes.get(en, ()):
                problems.append(Problem(name, f"sn:hasEvent {local_name(en)} is not an Event"))
        interfaces[name] = Interface(
            name=name,
            line=iface_lines[name],
            areas=(joined[0], joined[1]),
            objectives=tuple(sorted(objectives_of.get(name, ()))),
            events=tuple(sorted(events_of.get(name, ()))),
        )
    return interfaces


# ------------------------------------------------------------------------------------ geometry
def check_interface_geometry(
    world: WorldModel, names: Iterable[str] | None = None
) -> list[Problem]:
    """Each interface line must lie on the shared edge of its two areas (within 1 mm)."""
    problems = []
    selected = world.interfaces.values() if names is None else [world.interfaces[n] for n in names]
    for iface in selected:
        line = LineString(iface.line)
        if line.length <= EDGE_TOLERANCE_M:
            problems.append(Problem(iface.name, "interface line has (near) zero length"))
            continue
        off = [
            a
            for a in iface.areas
            if not Polygon(world.areas[a].polygon).exterior.buffer(EDGE_TOLERANCE_M).covers(line)
        ]
        if off:
            problems.append(
                Problem(
                    iface.name,
                    f"interface line {list(iface.line)} does not lie on the shared edge of "
                    f"{' and '.join(iface.areas)} (off the edge of {', '.join(off)}; tolerance "
                    f"{EDGE_TOLERANCE_M} m)",
                )
            )
    return problems


def check_area_overlaps(world: WorldModel) -> list[Problem]:
    """No two areas may overlap (interior intersection > 1e-6 m²). STRtree keeps it near-linear."""
    names = sorted(world.areas)
    polys = [Polygon(world.areas[n].polygon) for n in names]
    tree = shapely.STRtree(polys)
    left, right = tree.query(polys, predicate="intersects")
    problems = []
    for i, j in zip(left.tolist(), right.tolist(), strict=True):
        if i >= j:
            continue
        overlap = polys[i].intersection(polys[j]).area
        if overlap > OVERLAP_TOLERANCE_M2:
            problems.append(Problem(names[i], f"area overlaps area {names[j]} ({overlap:.6g} m²)"))
    return problems


def areas_bbox(world: WorldModel) -> tuple[float, float, float, float]:
    """``(xmin, ymin, xmax, ymax)`` of every area's polygon."""
    xs = [x for a in world.areas.values() for x, _ in a.polygon]
    ys = [y for a in world.areas.values() for _, y in a.polygon]
    return (min(xs), min(ys), max(xs), max(ys))


def boundary_extent_problem(
    name: str, vertices: Iterable[Point], bbox: tuple[float, float, float, float]
) -> Problem | None:
    """A :class:`Problem` if a vertex of boundary ``name`` lies more than
    :data:`BOUNDARY_MARGIN_M` beyond ``bbox`` (the areas' bounding box), else None.

    Example:
        >>> p = boundary_extent_problem("W", [(0, 0), (90000, 0)], (0, 0, 4, 2))
        >>> p.node, p.message[:53]
        ('W', 'boundary is far outside every area: vertex (90000, 0)')
    """
    xmin, ymin, xmax, ymax = bbox
    worst, where = 0.0, None
    for x, y in vertices:
        out = max(xmin - x, x - xmax, ymin - y, y - ymax)
        if out > worst:
            worst, where = out, (x, y)
    if where is None or worst <= BOUNDARY_MARGIN_M:
        return None
    return Problem(
        name,
        f"boundary is far outside every area: vertex ({where[0]:g}, {where[1]:g}) lies "
        f"{worst:.6g} m beyond the areas' bounding box x {xmin:g}..{xmax:g}, "
        f"y {ymin:g}..{ymax:g} (at most {BOUNDARY_MARGIN_M:g} m allowed)",
    )


def check_boundary_extent(world: WorldModel) -> list[Problem]:
    """Every boundary within :data:`BOUNDARY_MARGIN_M` of the areas' bounding box."""
    bbox = areas_bbox(world)
    found = (
        boundary_extent_problem(b.name, b.vertices, bbox)
        for _, b in sorted(world.boundaries.items())
    )
    return [p for p in found if p is not None]


# ------------------------------------------------------------------------------------- loading
def validate_graph(graph: Graph, source: str, *, shacl: bool = True) -> WorldModel:
    """Run stages 2-5 on a parsed graph and return the world model, or raise :class:`MapError`."""
    problems = check_terms(graph)
    if shacl:
        problems += check_shapes(graph)
    if problems:
        raise MapError(source, problems)
    world, problems = derive_world(graph, source)
    if world is None:
        raise MapError(source, problems)
    problems = (
        check_interface_geometry(world) + check_area_overlaps(world) + check_boundary_extent(world)
    )
    if problems:
        raise MapError(source, problems)
    return world


__all__ = [
    "BOUNDARY_MARGIN_M",
    "EDGE_TOLERANCE_M",
    "MAX_SPEED_LIMIT_MPS",
    "OVERLAP_TOLERANCE_M2",
    "areas_bbox",
    "boundary_extent_problem",
    "check_area_overlaps",
    "check_boundary_extent",
    "check_interface_geometry",
    "check_shapes",
    "check_terms",
    "clearance_problem",
    "derive_world",
    "linestring_wkt",
    "local_name",
    "parse_turtle",
    "parse_wkt",
    "polygon_wkt",
    "speed_limit_problem",
    "validate_graph",
]
