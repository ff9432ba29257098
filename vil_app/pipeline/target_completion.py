"""The target's completed shape and frame, from one view, for learn and execute alike.

MIMO first (reconstruction, then the canonical frame transferred onto it). Where the field
cannot complete the view (it finds nothing, or its surface leaves the seen points far away),
the category's canonical shape is fitted to the view instead (``perception.template``); the
result says which was used, and both are logged by the callers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from vil_app.errors import VilError

CompletionMode = Literal["auto", "mimo", "template"]


@dataclass(frozen=True)
class TargetCompletionConfig:
    mode: CompletionMode = "auto"
    """auto: MIMO unless it fails on the view; mimo: MIMO only (a failure fails the trial);
    template: the canonical shape fitted to the view."""
    max_unexplained_m: float = 0.015
    """auto: the seen points' mean distance to the MIMO surface above which it is not used."""
    min_field_iou: float = 0.4
    """auto: a field whose calibrated validation IoU (``MimoField.validation_iou``) is below this
    is not used; its reconstruction can cover the seen points and still be the wrong shape (the
    container field, IoU 0.31 on its validation views, turned place_mug's learned relation from
    the template's upright mug to one lying 60-90 deg over in 9 of 14 learn trials)."""


@dataclass(frozen=True, eq=False)
class TargetCompletion:
    points: np.ndarray
    """(N, 3) completed surface points, world."""
    T_world_canon: np.ndarray | None
    """The canonical frame when the template fit placed it (None: transfer it with MIMO)."""
    method: str
    """'mimo' or 'template'."""
    unexplained_m: float
    """Mean distance of the seen points to the MIMO surface (nan if MIMO found nothing)."""
    mesh: trimesh.Trimesh | None = None
    """The completed surface (the MIMO mesh, or the fitted canonical mesh when one was given)."""


def complete_target(field, canonical_points: np.ndarray, seen: np.ndarray, table_normal: np.ndarray,
                    table_offset: float, n_points: int, seed: int,
                    cfg: TargetCompletionConfig = TargetCompletionConfig(), mise=None,
                    canonical_mesh: trimesh.Trimesh | None = None) -> TargetCompletion:
    """Complete the upright target seen as ``seen`` (world points) on the given table plane
    (``mise``: the reconstruction's MiseConfig, default the field's)."""
    from vil_app.perception.template import fit_upright_template

    unexplained = float("nan")
    trusted = getattr(field, "validation_iou", None) is None or field.validation_iou >= cfg.min_field_iou
    if cfg.mode == "mimo" or (cfg.mode == "auto" and trusted):
        try:
            mesh = field.reconstruct(seen) if mise is None else field.reconstruct(seen, mise)
            pts = np.asarray(trimesh.sample.sample_surface(mesh, n_points, seed=seed)[0])
            unexplained = float(cKDTree(pts).query(seen)[0].mean())
            if cfg.mode == "mimo" or unexplained <= cfg.max_unexplained_m:
                return TargetCompletion(pts, None, "mimo", unexplained, mesh)
        except VilError:
            if cfg.mode == "mimo":
                raise
    fit = fit_upright_template(canonical_points, seen, table_normal, table_offset)
    rng = np.random.default_rng(seed)
    pts = fit.points[rng.choice(len(fit.points), min(n_points, len(fit.points)), replace=False)]
    fitted = None if canonical_mesh is None else canonical_mesh.copy().apply_transform(fit.A_world_canon)
    return TargetCompletion(pts, fit.T_world_frame, "template", unexplained, fitted)
