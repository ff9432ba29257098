"""Clusters linked in the image (an open box's rim seen edge-on, with pixels dropped) are one
object; objects apart on the table, or one in front of the other, stay apart."""

from __future__ import annotations

import numpy as np

from vil_app.perception.single_view import merge_image_connected


def _labels_for(mask_labels: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object pixels (label >= 0 or -1 noise where mask >= -1) -> (labels, flat pixel index)."""
    idx = np.flatnonzero(mask_labels.ravel() >= -1)
    return mask_labels.ravel()[idx], idx, depth


def test_rim_line_with_gaps_joins_the_halves() -> None:
    lab = np.full((40, 60), -2)
    depth = np.full((40, 60), 1.0)
    lab[5:15, 5:25] = 0  # far wall
    lab[25:35, 5:25] = 1  # near wall
    lab[15:25:3, 5] = -1  # the side wall's rim: a dotted line of noise points, gaps of 2 px
    lab[10:30, 45:55] = 2  # another object, 20 px away
    labels, idx, d = _labels_for(lab, depth)
    out = merge_image_connected(labels, idx, d, depth_step_m=0.02, radius_px=3)
    walls = out[(labels == 0) | (labels == 1)]
    assert len(np.unique(walls)) == 1
    assert np.unique(out[labels == 2]).size == 1 and out[labels == 2][0] != walls[0]
    assert np.all(out[labels == -1] == -1)
    # without the rim line, or with gaps wider than the radius, the halves stay apart
    out_tight = merge_image_connected(labels, idx, d, depth_step_m=0.02, radius_px=1)
    assert len(np.unique(out_tight[(labels == 0) | (labels == 1)])) == 2


def test_depth_step_keeps_occluding_objects_apart() -> None:
    lab = np.full((30, 30), -2)
    depth = np.full((30, 30), 1.0)
    lab[5:25, 5:15] = 0
    lab[5:25, 15:25] = 1  # touching in the image ...
    depth[5:25, 15:25] = 0.8  # ... but 20 cm nearer the camera
    labels, idx, d = _labels_for(lab, depth)
    out = merge_image_connected(labels, idx, d, depth_step_m=0.02, radius_px=3)
    assert out[labels == 0][0] != out[labels == 1][0]
    depth[5:25, 15:25] = 1.005  # the same surface
    out = merge_image_connected(labels, idx, depth, depth_step_m=0.02, radius_px=3)
    assert out[labels == 0][0] == out[labels == 1][0]
