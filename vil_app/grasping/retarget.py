"""Retarget a demonstrated human grasp to the robot hand: a fixed, documented offset between the
human palm frame and the robot hand frame, then a small back-off along the approach axis until
the open robot hand does not penetrate the object.

Both frames follow docs/hand_frame.md (origin on the palm surface at the palm centre, +z out of
the palm, +y towards the middle finger), so the rotation between them is the identity and
``T_obj_robothand = T_obj_humanpalm @ T_humanpalm_robothand`` with a pure translation:

* **x, y: the robot's grasp centre goes where the human holds objects.** A human hand holds a
  handle, a bottle neck or a mug rim under its proximal phalanges, on the line of the knuckles
  (MCP joints): from the human model (``objects/human_hand.HandDimensions``, default adult hand)
  the knuckle midpoint lies 4.75 cm towards the fingers from the palm origin (the mean wrist ->
  knuckle distance is 9.15 cm; the palm origin sits half-way to the index/little midpoint, 4.4 cm)
  and 0.5 cm towards the little finger. The ARMAR-DE
  hand closes an object at its ``grasp_centre`` (hand.yaml, nominally 0.8 cm towards the fingers
  from its palm centre, because the robot's thumb sits 4.5 cm below the palm centre and the
  fingers curl over the palm). The robot palm is therefore shifted by (knuckle midpoint - robot
  grasp centre) in x and y: (-0.5, +3.95) cm for the default hands.
* **z: the rigid robot palm is held ``palm_clearance`` (3 mm) behind the human palm surface.**
  The human palm is soft and the demonstrated palm touches or slightly presses the object; the
  robot palm is 9 x 10 cm of rigid plate (the human palm is about 8 x 9 cm), so it stays off.
* **Back-off:** if the open robot hand (collision boxes of hand.yaml, thumb preshaped as in the
  grasp trial) still overlaps the object, move it back along its -z (approach axis) in 1 mm
  steps, at most ``max_backoff`` (4 cm).

The offset is computed from the two hand models' numbers at call time, never guessed per demo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.grasping.collision import CollisionConfig, HandCollisionChecker
from vil_app.grasping.hand_model import HandGeometry
from vil_app.objects.human_hand import HandDimensions, T_wrist_palm


@dataclass(frozen=True)
class RetargetConfig:
    palm_clearance: float = 0.003  # robot palm surface behind the human palm surface (m)
    backoff_step: float = 0.001  # m per back-off step along -z
    max_backoff: float = 0.04  # m
    collision: CollisionConfig = field(default_factory=CollisionConfig)


@dataclass(frozen=True, eq=False)
class RetargetedGrasp:
    """The robot grasp ``T_obj_robothand`` made from a human palm pose ``T_obj_humanpalm``:
    ``T_obj_humanpalm @ T_humanpalm_robothand`` then ``backoff`` metres back along the robot
    hand's -z. ``penetration`` is what remains after the back-off (0 when ``collision_free``)."""

    T_obj_robothand: np.ndarray
    T_obj_humanpalm: np.ndarray
    T_humanpalm_robothand: np.ndarray
    backoff: float
    penetration: float
    collision_free: bool


def human_knuckle_midpoint(dims: HandDimensions = HandDimensions()) -> np.ndarray:
    """Midpoint of the four MCP joints in the human palm frame (right hand), on the palm plane."""
    mcp = np.asarray(dims.mcp, dtype=np.float64) * dims.scale
    p = mcp.mean(axis=0) - T_wrist_palm(dims)[:3, 3]
    p[2] = 0.0
    return p


def palm_offset(
    hand: HandGeometry, dims: HandDimensions = HandDimensions(), palm_clearance: float = 0.003
) -> np.ndarray:
    """The fixed ``T_humanpalm_robothand`` (4x4) for a human hand of ``dims`` and the robot
    ``hand`` of the same side (module docstring)."""
    k = human_knuckle_midpoint(dims)
    if hand.side == "left":
        k[0] = -k[0]  # the left human hand is the mirror image in its x
    gc = hand.grasp_centre_nominal
    return make_T(np.eye(3), np.array([k[0] - gc[0], k[1] - gc[1], -palm_clearance]))


def retarget_grasp(
    T_obj_humanpalm: np.ndarray,
    mesh: trimesh.Trimesh,
    hand: HandGeometry,
    cfg: RetargetConfig = RetargetConfig(),
    dims: HandDimensions = HandDimensions(),
    checker: HandCollisionChecker | None = None,
) -> RetargetedGrasp:
    """The robot grasp for a demonstrated palm pose on the object ``mesh`` (object frame)."""
    T_h = np.asarray(T_obj_humanpalm, dtype=np.float64)
    if T_h.shape != (4, 4) or not np.all(np.isfinite(T_h)):
        raise VilError(f"T_obj_humanpalm must be a finite 4x4 transform, got shape {T_h.shape}")
    if checker is None:
        checker = HandCollisionChecker(mesh, hand, cfg.collision)
    T_off = palm_offset(hand, dims, cfg.palm_clearance)
    T0 = T_h @ T_off
    n = int(np.floor(cfg.max_backoff / cfg.backoff_step + 1e-9)) + 1
    backs = cfg.backoff_step * np.arange(n)
    Ts = np.repeat(T0[None], n, axis=0)
    Ts[:, :3, 3] -= backs[:, None] * T0[:3, 2][None]
    pen = checker.penetration(Ts)
    free = np.nonzero(pen <= cfg.collision.tolerance)[0]
    i = int(free[0]) if free.size else int(np.argmin(pen))
    return RetargetedGrasp(
        T_obj_robothand=Ts[i],
        T_obj_humanpalm=T_h,
        T_humanpalm_robothand=T_off,
        backoff=float(backs[i]),
        penetration=0.0 if free.size else float(pen[i]),
        collision_free=bool(free.size),
    )
