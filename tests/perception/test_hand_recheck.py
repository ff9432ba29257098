"""The tracked hand's recheck: a fresh initialisation may refine it, not flip a confident track."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.objects import human_hand as hh
from vil_app.perception.hand import FitHandEstimator, HandConfig
from vil_app.perception.hand_fit import HandState


def _state(rotvec: np.ndarray, loss: float, inliers: float, silhouette: float) -> HandState:
    T = make_T(rotvec_to_matrix(np.asarray(rotvec, float)), np.array([0.4, 0.0, 0.1]))
    q = hh.preshape("open")
    return HandState(T, q, np.zeros(2), hh.forward_kinematics(T, q, "right", hh.HandDimensions()),
                     loss=loss, inlier_fraction=inliers, silhouette_fraction=silhouette)


def test_fresh_fit_flipped_about_the_fingers_does_not_replace_a_confident_track() -> None:
    est = FitHandEstimator(HandConfig(), "right")
    tracked = _state([0.0, 0.0, 0.0], loss=0.27, inliers=0.9, silhouette=0.9)
    flipped = _state([0.0, np.pi * 150 / 180, 0.0], loss=0.17, inliers=0.95, silhouette=0.95)  # 150 deg about +y
    near = _state([0.0, np.radians(20.0), 0.0], loss=0.17, inliers=0.95, silhouette=0.95)
    assert not est._accept_fresh(tracked, flipped)
    assert est._accept_fresh(tracked, near)  # a refinement nearby is taken
    poor = _state([0.0, 0.0, 0.0], loss=0.27, inliers=0.6, silhouette=0.8)  # confidence 0.48
    assert est._accept_fresh(poor, flipped)  # a lost track is replaced, however far
    assert not est._accept_fresh(tracked, _state([0.0, np.radians(20.0), 0.0], loss=0.2, inliers=0.95, silhouette=0.95))
