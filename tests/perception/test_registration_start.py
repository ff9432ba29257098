"""Where the source's registration t_g -> t_T starts: the hand's motion while it holds the source
(pour), the hand's rotation with the resting source's tracked position once it has let go (place)."""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import apply_T, make_T, rotation_angle_deg, rotvec_to_matrix
from vil_app.perception.grasp import registration_start


def _scene() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    src_tg = rng.normal(size=(400, 3)) * [0.03, 0.03, 0.05] + [0.1, -0.2, 0.06]
    palm_tg = make_T(rotvec_to_matrix([0.2, -0.1, 0.4]), [0.12, -0.15, 0.15])
    carry = make_T(rotvec_to_matrix([0.0, 0.3, 0.9]), [0.25, 0.1, 0.05])  # the source's true motion
    return src_tg, apply_T(carry, src_tg), palm_tg, carry


def test_a_pour_keeps_the_hand_motion() -> None:
    src_tg, src_tT, palm_tg, carry = _scene()
    palm_tT = carry @ palm_tg  # still holding it
    M = registration_start("pour", palm_tg, palm_tT, src_tg, src_tT + [0.02, 0.0, 0.0])
    np.testing.assert_allclose(M, carry, atol=1e-9)  # the (here shifted) track does not enter


def test_a_place_takes_the_resting_source_position_and_the_hand_rotation() -> None:
    src_tg, src_tT, palm_tg, carry = _scene()
    # the hand let go and rose 9 cm before t_T; its turn is the source's turn
    palm_tT = make_T(t=[0.0, 0.0, 0.09]) @ carry @ palm_tg
    M = registration_start("place", palm_tg, palm_tT, src_tg, src_tT)
    assert rotation_angle_deg(M[:3, :3], carry[:3, :3]) < 1e-6
    np.testing.assert_allclose(apply_T(M, src_tg).mean(0), src_tT.mean(0), atol=1e-9)
    hand_only = palm_tT @ np.linalg.inv(palm_tg)
    assert np.linalg.norm(apply_T(hand_only, src_tg).mean(0) - src_tT.mean(0)) > 0.08
