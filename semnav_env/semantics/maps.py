"""Loading semantic maps: Turtle files or text, or rdflib graphs, validated, as a live
:class:`~semnav_env.semantics.semantic_map.SemanticMap`.

The top of the semantics package's layers: ``loader`` (parsing, validation, the snapshot)
<- ``semantic_map`` (the live map) <- ``maps`` (this) <- ``scenario``; no module imports one
above it.
"""

from __future__ import annotations

from pathlib import Path

from rdflib import Graph

from semnav_env.semantics.errors import MapError, Problem
from semnav_env.semantics.loader import parse_turtle, validate_graph
from semnav_env.semantics.paths import maps_dir
from semnav_env.semantics.semantic_map import SemanticMap


def load_map_from_string(data: str, source: str = "<string>", *, shacl: bool = True) -> SemanticMap:
    """Parse and validate Turtle text (e.g. in tests); see :func:`load_map`."""
    return load_map_from_graph(parse_turtle(data, source), source, shacl=shacl)


def load_map_from_graph(
    graph: Graph, source: str = "<graph>", *, shacl: bool = True
) -> SemanticMap:
    """Validate an rdflib graph (e.g. one built in memory) and wrap it; see :func:`load_map`.

    The returned map owns ``graph``: run-time edits change it in place.
    """
    world = validate_graph(graph, source, shacl=shacl)
    return SemanticMap(graph, world)


def load_map(path: str | Path, *, shacl: bool = True) -> SemanticMap:
    """Load a Turtle semantic map, validate it and return the live :class:`SemanticMap`.

    Args:
        path: the ``.ttl`` file. A bare file name not found as given is looked up in
            :func:`~semnav_env.semantics.maps_dir`.
        shacl: run the SHACL shapes (on by default; the geometric checks always run).

    Raises:
        MapError: naming the file and every problem found (node and what is wrong).

    Example:
        >>> from semnav_env.semantics import load_map
        >>> m = load_map("example.ttl")
        >>> sorted(m.world.areas)
        ['S0', 'S1', 'S2', 'S_end', 'S_out']
    """
    p = Path(path)
    bare = not p.exists() and not p.is_absolute() and len(p.parts) == 1
    if bare and (maps_dir() / p).exists():
        p = maps_dir() / p
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(
            str(p), [Problem("", f"cannot read map file: {exc.strerror or exc}")]
        ) from None
    except UnicodeDecodeError as exc:
        byte = exc.object[exc.start]
        raise MapError(
            str(p),
            [
                Problem(
                    "",
                    f"not a Turtle text file: byte 0x{byte:02x} at "
                    f"offset {exc.start} is not UTF-8 (a binary file?)",
                )
            ],
        ) from None
    return load_map_from_string(text, str(p), shacl=shacl)


__all__ = ["load_map", "load_map_from_graph", "load_map_from_string"]
