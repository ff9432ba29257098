"""Completing the target seen from one view: MIMO where its field is trusted, else the fitted
canonical shape."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import make_T
from vil_app.mimo.dataset import render_partial_cloud
from vil_app.mimo.field import load_mimo
from vil_app.objects import get_category
from vil_app.pipeline.target_completion import TargetCompletionConfig, complete_target


def _seen(category: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A test instance resting upright on the table z = 0, one noisy view from above the side;
    and the canonical instance's surface points."""
    cat = get_category(category)
    inst = cat.sample("test", 0)
    T = make_T(t=[0.5, 0.0, -inst.mesh.bounds[0, 2]])
    rng = np.random.default_rng(seed)
    seen = render_partial_cloud(inst.mesh, T, np.array([-1.0, 0.2, 1.0]), 0.8, 320, True, rng)
    return seen, np.asarray(cat.canonical().mesh.sample(1500, seed=seed))


def test_a_field_below_the_trusted_iou_is_not_used_for_the_target() -> None:
    field = load_mimo("container", "mimo4")
    assert field.validation_iou is not None and field.validation_iou < TargetCompletionConfig().min_field_iou
    seen, canon = _seen("container", 0)
    out = complete_target(field, canon, seen, np.array([0.0, 0.0, 1.0]), 0.0, 800, 0)
    assert out.method == "template" and out.T_world_canon is not None
    assert np.isnan(out.unexplained_m)  # MIMO was not even tried
    # the fitted template covers what was seen
    from scipy.spatial import cKDTree

    assert float(cKDTree(out.points).query(seen)[0].mean()) < 0.02


def test_a_trusted_field_completes_the_target() -> None:
    field = load_mimo("bowl", "mimo4")
    assert field.validation_iou is not None and field.validation_iou >= TargetCompletionConfig().min_field_iou
    seen, canon = _seen("bowl", 1)
    out = complete_target(field, canon, seen, np.array([0.0, 0.0, 1.0]), 0.0, 800, 1)
    assert out.method == "mimo" and out.unexplained_m <= TargetCompletionConfig().max_unexplained_m
    assert out.T_world_canon is None and len(out.points) == 800
