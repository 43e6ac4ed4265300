"""The closed semnav vocabulary."""

from __future__ import annotations

import re
from importlib import resources

import pytest
from rdflib import URIRef

from semnav_env.semantics import SEMNAV, SEMNAV_IRI, maps_dir
from semnav_env.semantics.loader import TERMS

CLASSES = [
    "Area",
    "Interface",
    "Boundary",
    "Wall",
    "Obstacle",
    "VirtualBoundary",
    "Objective",
    "Event",
]
PROPERTIES = [
    "hasInterface",
    "hasBoundary",
    "hasObjective",
    "hasEvent",
    "speedLimit",
    "clearance",
    "keepOut",
]


@pytest.mark.parametrize("term", CLASSES + PROPERTIES)
def test_terms_exist(term: str) -> None:
    iri = getattr(SEMNAV, term)
    assert isinstance(iri, URIRef)
    assert str(iri) == SEMNAV_IRI + term
    assert str(iri) in TERMS


@pytest.mark.parametrize("typo", ["Aera", "hasInterfaces", "Walls", "speed_limit"])
def test_closed_namespace_raises(typo: str) -> None:
    with pytest.raises(AttributeError):
        getattr(SEMNAV, typo)


def test_terms_are_exactly_the_declared_ones() -> None:
    assert {t[len(SEMNAV_IRI) :] for t in TERMS} == set(CLASSES + PROPERTIES)


def _sn_terms(text: str) -> set[str]:
    return set(re.findall(r"\bsn:([A-Za-z]+)", text))


def test_shapes_and_queries_use_only_known_terms() -> None:
    pkg = resources.files("semnav_env.semantics")
    texts = [pkg.joinpath("shapes.ttl").read_text("utf-8")]
    texts += [
        q.read_text("utf-8") for q in pkg.joinpath("queries").iterdir() if q.name.endswith(".rq")
    ]
    used = set().union(*(_sn_terms(t) for t in texts))
    assert used, "expected sn: terms in shapes and queries"
    assert used <= set(CLASSES + PROPERTIES), used - set(CLASSES + PROPERTIES)


def test_maps_and_readme_use_only_known_terms() -> None:
    for path in [*maps_dir().glob("*.ttl"), maps_dir() / "README.md"]:
        if path.exists():
            unknown = _sn_terms(path.read_text("utf-8")) - set(CLASSES + PROPERTIES)
            assert not unknown, f"{path.name}: {unknown}"
