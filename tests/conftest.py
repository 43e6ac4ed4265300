"""Shared test set-up: headless rendering, so the suite runs on machines without a screen; the
fixtures more than one test module uses."""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import TYPE_CHECKING

import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

if TYPE_CHECKING:
    from semnav_env.semantics.model import Boundary, WorldModel


@pytest.fixture
def world_of() -> Callable[..., WorldModel]:
    """A factory of hand-built world models holding only the given boundaries (no areas),
    for tests of the physics and the ray tables alone."""
    # Imported here: the environment variables above come before anything imports pygame.
    from semnav_env.semantics.model import WorldModel

    def make(*boundaries: Boundary) -> WorldModel:
        return WorldModel(
            source="hand-built",
            areas={},
            interfaces={},
            boundaries={b.name: b for b in boundaries},
            objectives={},
            events={},
        )

    return make
