"""Where the built-in maps and scenarios are (the bottom layer: imports nothing of semnav)."""

from __future__ import annotations

from pathlib import Path


def maps_dir() -> Path:
    """The folder of the built-in maps and scenarios.

    The installed copy ``semnav_env/maps`` (the wheel force-includes ``maps/`` there) if present,
    else the repository's top-level ``maps/`` (editable and development installs).

    Example:
        >>> (maps_dir() / "example.ttl").exists()
        True
    """
    package = Path(__file__).resolve().parent.parent
    installed = package / "maps"
    return installed if installed.is_dir() else package.parent / "maps"


__all__ = ["maps_dir"]
