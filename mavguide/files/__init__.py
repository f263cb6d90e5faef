"""What users bring: Mission Planner missions and fences, obstacle YAML, geodesy; and the bundled files.

The bundled paper mission and obstacles ship as the package data ``mavguide.missions``::

    from mavguide.files import bundled_path
    bundled_path("paper.waypoints"), bundled_path("paper-obstacles.yaml")
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

BUNDLED_PACKAGE = "mavguide.missions"


def bundled_names() -> list[str]:
    """The names of the files shipped in ``mavguide.missions`` (missions, obstacles, examples)."""
    root = resources.files(BUNDLED_PACKAGE)
    return sorted(p.name for p in root.iterdir() if p.is_file() and not p.name.startswith(("_", ".")))


def bundled_path(name: str) -> Path:
    """The path of a bundled file, e.g. ``bundled_path("paper.waypoints")``; FileNotFoundError if unknown."""
    ref = resources.files(BUNDLED_PACKAGE).joinpath(name)
    if "/" in name or "\\" in name or not ref.is_file():
        raise FileNotFoundError(f"no bundled file {name!r}; bundled files: {', '.join(bundled_names())}")
    return Path(str(ref))
