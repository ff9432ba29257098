"""Human palm -> robot hand retargeting: the fixed offset, the back-off, and the bundled demos'
demonstrated grasps (the retargeted hand does not penetrate and closes on the demonstrated part)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from vil_app.demo.ground_truth import has_ground_truth, load_ground_truth
from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.hand_model import load_hand
from vil_app.grasping.retarget import (
    RetargetConfig,
    human_knuckle_midpoint,
    palm_offset,
    retarget_grasp,
)
from vil_app.objects import get_category
from vil_app.objects.base import ObjectInstance
from vil_app.objects.human_hand import HandDimensions
from vil_app.paths import REPO_ROOT

DEMOS = REPO_ROOT / "demos"
# The sim trial holds the thumb preshaped for pinch (rim) grasps and open for power grasps.
PRESHAPE = {"pinch": 0.35, "power": 0.0}


def test_offset_from_hand_dimensions() -> None:
    hand = load_hand()
    dims = HandDimensions()
    T = palm_offset(hand, dims, palm_clearance=0.003)
    np.testing.assert_allclose(T[:3, :3], np.eye(3))
    k = human_knuckle_midpoint(dims)
    # The knuckles lie towards the fingers (+y) from the palm origin, on the palm plane.
    assert 0.03 < k[1] < 0.06 and k[2] == 0.0
    np.testing.assert_allclose(T[:3, 3], [k[0] - hand.grasp_centre_nominal[0], k[1] - hand.grasp_centre_nominal[1], -0.003])
    # Bigger human hand -> knuckles further out -> robot palm shifted further.
    big = palm_offset(hand, HandDimensions(scale=1.2))
    assert big[1, 3] > T[1, 3]
    # Left hands mirror x.
    TL = palm_offset(load_hand(side="left"), dims)
    assert TL[0, 3] == pytest.approx(-T[0, 3])
    assert TL[1, 3] == pytest.approx(T[1, 3])


def test_backoff_resolves_penetration() -> None:
    hand = load_hand()
    # A block with its +x face at x = 0.04, narrow in y so that only the palm can touch it.
    box = trimesh.creation.box((0.08, 0.04, 0.06))
    box.apply_translation([0.0, 0.04, 0.0])
    R = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # palm faces -x
    cfg = RetargetConfig()
    checker = HandCollisionChecker(box, hand, cfg.collision)
    # Human palm pressed 6 mm into the wall: the robot palm (3 mm behind it) needs ~3 mm more.
    T_h = make_T(R, [0.04 - 0.006, 0.0, 0.0])
    r = retarget_grasp(T_h, box, hand, cfg, checker=checker)
    assert r.collision_free and r.penetration == 0.0
    assert 0.001 <= r.backoff <= 0.006
    assert not checker.collides(r.T_obj_robothand[None])[0]
    expected = T_h @ r.T_humanpalm_robothand
    expected[:3, 3] -= r.backoff * expected[:3, 2]
    np.testing.assert_allclose(r.T_obj_robothand, expected)
    np.testing.assert_allclose(r.T_obj_robothand[:3, :3], R)
    # Palm already off the wall: no back-off.
    free = retarget_grasp(make_T(R, [0.045, 0.0, 0.0]), box, hand, cfg, checker=checker)
    assert free.backoff == 0.0 and free.collision_free
    # Buried deep inside: reported, not hidden.
    deep = retarget_grasp(make_T(R, [-0.03, 0.0, 0.0]), box, hand, cfg, checker=checker)
    assert not deep.collision_free and deep.penetration > 0.0
    with pytest.raises(VilError):
        retarget_grasp(np.eye(3), box, hand, cfg, checker=checker)


def _closed_on_part(obj: ObjectInstance, T_obj_hand: np.ndarray, gc: np.ndarray) -> str:
    """Part label of the object surface point nearest to the segment from the palm surface to
    the robot's grasp centre (where the hand closes)."""
    pts, _ = trimesh.sample.sample_surface_even(obj.mesh, 10000, seed=0)
    seg = np.stack([np.array([gc[0], gc[1], z]) for z in np.linspace(0.0, gc[2], 36)])
    seg_obj = seg @ T_obj_hand[:3, :3].T + T_obj_hand[:3, 3]
    d = np.min(np.linalg.norm(pts[:, None] - seg_obj[None], axis=2), axis=1)
    return str(obj.part_labels(pts[np.argmin(d)][None])[0])


@pytest.mark.parametrize("demo", ["pour_mug", "place_mug", "place_bottle", "pour_bottle"])
def test_bundled_demo_grasps(demo: str) -> None:
    d = DEMOS / demo
    if not has_ground_truth(d):
        pytest.skip(f"{d} is not bundled")
    gt = load_ground_truth(d)
    g = gt.source
    obj = ObjectInstance(category=g.category, name=g.name, mesh=g.mesh, keypoints=g.keypoints, params=g.params,
                         split=g.split, seed=g.seed, part_names=get_category(g.category).canonical().part_names)
    hand = load_hand(side=gt.side, thumb_preshape=PRESHAPE[gt.grasp_type])  # type: ignore[arg-type]
    r = retarget_grasp(gt.T_obj_palm, obj.mesh, hand)
    assert r.collision_free, f"{demo}: {r.penetration:.4f} m left after {r.backoff:.3f} m back-off"
    chk = HandCollisionChecker(obj.mesh, hand)
    assert chk.penetration(r.T_obj_robothand[None])[0] <= chk.cfg.tolerance
    assert r.backoff <= 0.035
    demonstrated = {"pour_mug": "handle", "place_mug": "rim", "place_bottle": "neck", "pour_bottle": "body"}[demo]
    assert _closed_on_part(obj, r.T_obj_robothand, hand.grasp_centre_nominal) == demonstrated
    # Same rotation as the demonstrated palm (both frames follow docs/hand_frame.md).
    np.testing.assert_allclose(r.T_obj_robothand[:3, :3], gt.T_obj_palm[:3, :3], atol=1e-12)


def test_rotation_invariance_of_offset() -> None:
    hand = load_hand()
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.2)
    R = rotvec_to_matrix(np.array([0.3, -0.2, 1.1]))
    T_h = make_T(R, [0.5, 0.5, 0.5])  # far from the object
    r = retarget_grasp(T_h, cyl, hand)
    np.testing.assert_allclose(r.T_obj_robothand, T_h @ palm_offset(hand))
    assert isinstance(Path(DEMOS), Path)
