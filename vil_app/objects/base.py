"""What every object category produces: an ``ObjectInstance`` in the category's canonical frame.

Canonical frame (DESIGN.md): upright along +z (the principal direction v_p), origin at the centre
of the base, metres, real-world size.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import trimesh

from vil_app.registry import Registry

Split = Literal["train", "test", "ood"]
SPLITS: tuple[str, ...] = ("train", "test", "ood")


@dataclass(frozen=True)
class ObjectInstance:
    """One object: a watertight single-body mesh in the canonical frame plus its semantics.

    ``keypoints`` are named semantic points (e.g. ``handle_centre``) used by benchmarks to
    measure correspondence; ``params`` are the generator's shape parameters (empty for imported
    meshes). ``part_names`` lists the semantic parts that ``part_labels`` can return.
    """

    category: str
    name: str
    mesh: trimesh.Trimesh
    keypoints: dict[str, np.ndarray]
    principal_axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    params: dict[str, float] = field(default_factory=dict)
    split: str = "train"
    seed: int = 0
    part_names: tuple[str, ...] = ()

    def part_labels(self, points: np.ndarray) -> np.ndarray:
        """Semantic part name (e.g. ``handle``/``rim``/``body``) of each ``(N, 3)`` point in the
        canonical frame, from the category's part model; ``"none"`` far from the object.
        An imported mesh without a category has the single part ``"object"``."""
        if self.category not in CATEGORIES:
            from vil_app.objects.procedural import NONE_DISTANCE, surface_distance

            near = surface_distance(self.mesh, np.asarray(points, dtype=np.float64)) <= NONE_DISTANCE
            return np.where(near, "object", "none")
        return CATEGORIES.get(self.category)().part_labels(self, np.asarray(points, dtype=np.float64))


class Category(Protocol):
    """A procedural object category. Instances are deterministic in (split, index)."""

    name: str

    def sample(self, split: Split, index: int) -> ObjectInstance:
        """Instance number ``index`` of ``split`` (same arguments -> same mesh)."""
        ...

    def canonical(self) -> ObjectInstance:
        """The category's canonical (mean-parameter) instance, used for grasp candidates."""
        ...

    def part_labels(self, instance: ObjectInstance, points: np.ndarray) -> np.ndarray:
        ...


CATEGORIES: Registry[type] = Registry("object category")
