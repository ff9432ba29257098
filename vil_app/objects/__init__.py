"""Object categories: procedural generators (mug, bowl, bottle, container) and mesh import.

Importing this package registers every category in ``CATEGORIES``; ``get_category(name)`` gives
an instance of one (``sample(split, index)``, ``canonical()``, ``from_params(...)``).
``load_object_mesh(path, category=...)`` imports a user's mesh file (repaired, canonical frame).
"""

from __future__ import annotations

from vil_app.objects import bottle as _bottle  # noqa: F401  (importing registers)
from vil_app.objects import bowl as _bowl  # noqa: F401
from vil_app.objects import container as _container  # noqa: F401
from vil_app.objects import mug as _mug  # noqa: F401
from vil_app.objects.base import CATEGORIES, SPLITS, Category, ObjectInstance
from vil_app.objects.mesh_import import RepairReport, import_mesh, load_object_mesh
from vil_app.objects.procedural import ParamSpec, ProceduralCategory


def get_category(name: str) -> ProceduralCategory:
    """The category registered as ``name`` (VilError listing the known ones otherwise)."""
    return CATEGORIES.get(name)()


def category_names() -> list[str]:
    return CATEGORIES.names()


__all__ = [
    "CATEGORIES",
    "SPLITS",
    "Category",
    "ObjectInstance",
    "ParamSpec",
    "ProceduralCategory",
    "RepairReport",
    "category_names",
    "get_category",
    "import_mesh",
    "load_object_mesh",
]
