"""Semantic graph world model: vocabulary, loading and validation, SPARQL queries, run-time edits.

The only package that imports rdflib. Everything it returns is plain frozen data
(``semnav_env.semantics.model``).

Example:
    >>> from semnav_env.semantics import load_map, coordinating_sets
    >>> m = load_map("example.ttl")
    >>> r = m.relevant_elements("robot_0", ["S0", "S1", "S2"], mode=0, horizon=2)
    >>> [i.name for i in r.active_interfaces]
    ['I1', 'I2']
    >>> sets = coordinating_sets({"a": ["S0", "S1"], "b": ["S1", "S2"]}, {"a": 0, "b": 0})
    >>> [sorted(s) for s in sets]
    [['a', 'b']]
"""

from semnav_env.semantics.errors import MapError, Problem, ScenarioError
from semnav_env.semantics.maps import load_map, load_map_from_string
from semnav_env.semantics.model import (
    Area,
    Boundary,
    BoundaryKind,
    Event,
    HorizonLeg,
    Interface,
    Objective,
    RelevantElements,
    Route,
    Scenario,
    WorldModel,
)
from semnav_env.semantics.queries import coordinating_sets, route_horizon
from semnav_env.semantics.scenario import builtin_scenarios, load_scenario, maps_dir
from semnav_env.semantics.semantic_map import UNCHANGED, SemanticMap
from semnav_env.semantics.vocab import GEO, SEMNAV, SEMNAV_IRI

__all__ = [
    "GEO",
    "SEMNAV",
    "SEMNAV_IRI",
    "UNCHANGED",
    "Area",
    "Boundary",
    "BoundaryKind",
    "Event",
    "HorizonLeg",
    "Interface",
    "MapError",
    "Objective",
    "Problem",
    "RelevantElements",
    "Route",
    "Scenario",
    "ScenarioError",
    "SemanticMap",
    "WorldModel",
    "builtin_scenarios",
    "coordinating_sets",
    "load_map",
    "load_map_from_string",
    "load_scenario",
    "maps_dir",
    "route_horizon",
]
