"""Hand-designed reference grasps on mugs and bottles (for benchmarks and tests).

They are built from the objects' keypoints (canonical frame: +z up; mug handle towards +x), in
the hand frame of docs/hand_frame.md, for the right ARMAR-DE hand.
"""

from __future__ import annotations

import numpy as np

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.objects.base import ObjectInstance


def mug_handle_grasp(mug: ObjectInstance) -> np.ndarray:
    """``T_obj_hand`` of a handle grasp: approach the handle from outside (+x), the handle bar
    across the fingers (hand x = mug z); the fingers curl around the bar into the loop and the
    thumb presses it from the other side."""
    kp = mug.keypoints["handle_centre"]
    R = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    # the bar sits at the finger bases (hand y = 0.042), the palm 2.3 cm off its outer surface:
    # the middle of the region where a scan of offsets in simulation succeeded (+-1 cm)
    p = np.array([kp[0] + 0.023, -0.042, kp[2] - 0.012])
    return make_T(R, p)


def mug_rim_grasp(mug: ObjectInstance) -> np.ndarray:
    """``T_obj_hand`` of a rim grasp from above on the side opposite the handle: the thumb
    (pre-shaped, see ``GraspTrialConfig.preshape_thumb``) dips inside the mug, the fingers curl
    over the outside of the wall, and thumb and fingertips pinch the wall below the rim."""
    h = float(mug.mesh.bounds[1, 2])
    r_rim = float(-mug.keypoints["rim_opposite_handle"][0])
    # hand y points radially outwards at the -x rim, approach straight down
    R = np.column_stack([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    # the wall sits at hand (0.012, 0.014, 0.050) with the rim top 1.5 cm above it: the middle
    # of the region where a scan of offsets in simulation succeeded (+-5 mm)
    pinch = np.array([0.012, 0.014, 0.050])
    p = np.array([-r_rim + pinch[1], pinch[0], h - 0.015 + pinch[2]])
    return make_T(R, p)


def offset_grasp(T_obj_hand: np.ndarray, offset_hand: np.ndarray) -> np.ndarray:
    """The same grasp moved by ``offset_hand`` (in the hand frame)."""
    return T_obj_hand @ make_T(t=np.asarray(offset_hand, dtype=np.float64))


def rotated_about_approach(T_obj_hand: np.ndarray, angle_deg: float) -> np.ndarray:
    """The same grasp rotated about its approach axis (hand z) through the palm centre."""
    return T_obj_hand @ make_T(rotvec_to_matrix(np.array([0.0, 0.0, np.radians(angle_deg)])))


def bottle_neck_grasp(bottle: ObjectInstance) -> np.ndarray:
    """``T_obj_hand`` of a side grasp on the bottle neck (approach along +x, hand x down): the
    neck axis at hand (., 0.02, 0.035), the middle of a simulated offset scan."""
    side = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    z = float(bottle.keypoints["neck_centre"][2])
    return make_T(side, [0.0, 0.0, z]) @ np.linalg.inv(make_T(t=[0.0, 0.02, 0.035]))


def bottle_body_grasp(bottle: ObjectInstance) -> np.ndarray:
    """``T_obj_hand`` of a side power grasp on the bottle body at 40 % of its height (hand.yaml
    grasp centre for the body width)."""
    side = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    h = float(bottle.mesh.bounds[1, 2])
    width = 2.0 * float(bottle.keypoints["body_side"][0])
    y = float(np.interp(width, [0.02, 0.04, 0.06, 0.08, 0.094], [0.01, 0.015, 0.02, 0.025, 0.03]))
    return make_T(side, [0.0, 0.0, 0.4 * h]) @ np.linalg.inv(make_T(t=[0.0, y, width / 2 + 0.01]))
