"""Keypoints follow the object's size: a point at a bottle's mouth lands at the mouth of a
taller, wider bottle."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.grasping.inference import box_scaled_point


def _bottle(radius: float, height: float) -> np.ndarray:
    m = trimesh.creation.cylinder(radius=radius, height=height)
    m.apply_translation([0.0, 0.0, height / 2])
    return np.asarray(trimesh.sample.sample_surface(m, 4000, seed=1)[0])


def test_mouth_keypoint_scales_with_the_bottle() -> None:
    ref, tall = _bottle(0.03, 0.20), _bottle(0.04, 0.30)
    mouth = np.array([0.0, 0.0, 0.20])
    rim = np.array([0.03, 0.0, 0.20])
    assert np.allclose(box_scaled_point(mouth, ref, tall), [0.0, 0.0, 0.30], atol=0.006)
    assert np.allclose(box_scaled_point(rim, ref, tall), [0.04, 0.0, 0.30], atol=0.006)
    # the same instance: the point stays
    assert np.allclose(box_scaled_point(rim, ref, _bottle(0.03, 0.20)), rim, atol=0.003)
    # the scale is bounded: a tenfold box does not throw the point across the room
    # (box centre 1.0 m, the mouth 0.1 m above the reference's centre, scaled by at most 2)
    huge = _bottle(0.3, 2.0)
    assert abs(box_scaled_point(mouth, ref, huge)[2] - (1.0 + 0.1 * 2.0)) < 0.03
