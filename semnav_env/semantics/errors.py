"""Errors for bad maps and bad scenarios.

Both are ``ValueError`` subclasses so callers that validate input generically still catch them, and
both carry the file plus structured problems, so a message always names the file, the node (or the
agent and field) and what is wrong, never a traceback from deep inside rdflib, pyshacl or shapely.

Both pickle and unpickle to an equal error (``__reduce__``): a worker process of a sweep sends
its exception back to the parent that way, and the default (``cls(*args)`` with the formatted
message as the only argument) would fail in the parent and surface as a broken process pool.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

MAX_REPORTED = 20  # a broken generated map can have hundreds of problems; show the first ones


@dataclass(frozen=True)
class Problem:
    """One thing wrong with one node of a map.

    Attributes:
        node: the node's name (local part of its IRI), or "" when the problem is file-wide.
        message: what is wrong, in words.
    """

    node: str
    message: str

    def __str__(self) -> str:
        return f"node {self.node!r}: {self.message}" if self.node else self.message


class MapError(ValueError):
    """A semantic map that cannot be used: bad Turtle, bad structure or bad geometry.

    Attributes:
        source: the map file (or a description of where the text came from).
        problems: every problem found, in a deterministic order.

    Example:
        >>> str(MapError("m.ttl", [Problem("S0", "area has no geometry")]))
        "m.ttl: node 'S0': area has no geometry"
    """

    def __init__(self, source: str, problems: Sequence[Problem]) -> None:
        self.source = str(source)
        self.problems: tuple[Problem, ...] = tuple(problems)
        super().__init__(self._format())

    def __reduce__(self) -> tuple[type, tuple[str, tuple[Problem, ...]]]:
        return (type(self), (self.source, self.problems))

    @property
    def nodes(self) -> tuple[str, ...]:
        """The distinct nodes named by the problems, in order of first appearance."""
        return tuple(dict.fromkeys(p.node for p in self.problems if p.node))

    def _format(self) -> str:
        if len(self.problems) == 1:
            return f"{self.source}: {self.problems[0]}"
        shown = self.problems[:MAX_REPORTED]
        lines = [f"{self.source}: {len(self.problems)} problems"]
        lines += [f"  - {p}" for p in shown]
        if len(self.problems) > len(shown):
            lines.append(f"  ... and {len(self.problems) - len(shown)} more")
        return "\n".join(lines)


class ScenarioError(ValueError):
    """A scenario file that cannot be used.

    Attributes:
        source: the scenario file.
        agent: the agent concerned, or None for a file-level problem.
        field: the TOML key concerned (e.g. "route", "max_cycles"), or None.
        reason: what is wrong, in words.

    Example:
        >>> str(ScenarioError("s.toml", "route is empty", agent="robot_0", field="route"))
        "s.toml: agent 'robot_0', field 'route': route is empty"
    """

    def __init__(
        self, source: str, reason: str, *, agent: str | None = None, field: str | None = None
    ) -> None:
        self.source = str(source)
        self.agent = agent
        self.field = field
        self.reason = reason
        where = []
        if agent is not None:
            where.append(f"agent {agent!r}")
        if field is not None:
            where.append(f"field {field!r}")
        prefix = f"{self.source}: " + (", ".join(where) + ": " if where else "")
        super().__init__(prefix + reason)

    def __reduce__(self) -> tuple[Any, ...]:
        return (_scenario_error, (type(self), self.source, self.reason, self.agent, self.field))


class StartPlacementError(ScenarioError, RuntimeError):
    """A scenario whose agents do not fit their start areas (raised by ``env.reset``).

    A :class:`ScenarioError` (so ``semnav run`` and sweeps report it like any bad scenario)
    and a ``RuntimeError`` (what ``reset`` raised for it before).
    """


def _scenario_error(
    cls: type[ScenarioError], source: str, reason: str, agent: str | None, field: str | None
) -> ScenarioError:
    """Rebuild a pickled :class:`ScenarioError` (its keyword-only arguments included)."""
    return cls(source, reason, agent=agent, field=field)


__all__ = ["MAX_REPORTED", "MapError", "Problem", "ScenarioError", "StartPlacementError"]
