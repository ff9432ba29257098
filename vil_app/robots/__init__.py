"""Robot descriptions by name. ``get_robot("armar-de-sim")`` -> an ``ArmarDESim`` over
``robots/armar_de/`` (joint groups, keyframes, gains, camera mount, link meshes with FK)."""

from __future__ import annotations

from vil_app.robots import armar_de as _armar_de  # noqa: F401  (registers)
from vil_app.robots.registry import ROBOTS


def get_robot(name: str) -> object:
    """An instance of the robot registered as ``name`` (VilError listing known names)."""
    return ROBOTS.get(name)()


__all__ = ["ROBOTS", "get_robot"]
