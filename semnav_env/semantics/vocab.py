"""The semnav map vocabulary: one closed namespace (a misspelled term raises).

Geometry is not part of it: nodes carry GeoSPARQL geometry
(``geo:hasGeometry [ geo:asWKT "POLYGON ((...))"^^geo:wktLiteral ]``), in metres, in one planar
frame (x right, y up). See ``maps/README.md`` for the whole vocabulary with an example.
"""

from __future__ import annotations

from rdflib import Namespace, URIRef
from rdflib.namespace import GEO, DefinedNamespace

SEMNAV_IRI = "https://w3id.org/semnav/ns#"


class SEMNAV(DefinedNamespace):
    """Classes and properties of a semnav semantic map (paper, Definition 1 and Fig. 2)."""

    _NS = Namespace(SEMNAV_IRI)
    _fail = True  # closed: SEMNAV.Aera raises AttributeError

    # Classes
    Area: URIRef  # drivable space; the building block of routes
    Interface: URIRef  # the line joining exactly two areas
    Boundary: URIRef  # something an agent must not cross (abstract; use a kind below)
    Wall: URIRef  # physical, static (POLYGON)
    Obstacle: URIRef  # physical, may be added, moved or removed at run time (POLYGON)
    VirtualBoundary: URIRef  # not physical: a keep-out line or region (LINESTRING or POLYGON)
    Objective: URIRef  # the goal line an interface gives to the MPC's terminal cost
    Event: URIRef  # the transition an interface signals when crossed

    # Relations (areas never link to areas: always through one Interface)
    hasInterface: URIRef  # Area -> Interface
    hasBoundary: URIRef  # Area -> Boundary
    hasObjective: URIRef  # Interface -> Objective
    hasEvent: URIRef  # Interface -> Event

    # Semantic labels that change behaviour
    speedLimit: URIRef  # Area -> xsd:decimal, m/s: cap on v inside the area
    clearance: URIRef  # Area -> xsd:decimal, m: soft radius r_soft inside the area
    keepOut: URIRef  # Area -> xsd:boolean: no route may enter; its interfaces act as boundaries


__all__ = ["GEO", "SEMNAV", "SEMNAV_IRI"]
