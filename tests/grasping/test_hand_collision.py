"""The robot hand read from hand.yaml and the open-hand collision model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.grasping.collision import HandCollisionChecker, SdfGrid, box_spheres
from vil_app.grasping.hand_model import box_contains, load_hand, parse_hand_yaml
from vil_app.grasping.mesh_query import MeshQuery
from vil_app.paths import robots_dir


def test_hand_yaml_values() -> None:
    raw = yaml.safe_load((robots_dir() / "armar_de_hand" / "hand.yaml").read_text())
    h = load_hand()
    np.testing.assert_allclose(h.closing_axis, np.asarray(raw["closing_axis"], float) / np.linalg.norm(raw["closing_axis"]))
    assert abs(h.closing_axis[2]) < 1e-9
    assert h.aperture == raw["max_aperture"]
    for row in raw["grasp_centre_by_width"]["rows"]:
        np.testing.assert_allclose(h.grasp_centre(row[0]), row[1:], atol=1e-12)
    assert h.keypoints.shape == (len(raw["keypoints"]), 3)
    assert {"palm", "thumb_0", "thumb_1", "index"} <= {b.name for b in h.collision_boxes}
    # The palm box's front face is the hand frame's palm surface (z = 0).
    palm = h.box("palm")
    assert palm.T_hand_box[2, 3] + palm.half_extents[2] == pytest.approx(0.0, abs=1e-9)
    # Left hand is the mirror image in x.
    left = load_hand(side="left")
    np.testing.assert_allclose(left.grasp_centre(0.005)[0], -h.grasp_centre(0.005)[0])
    np.testing.assert_allclose(left.box("thumb_1").T_hand_box[0, 3], -h.box("thumb_1").T_hand_box[0, 3])


def test_thumb_preshape_bends_towards_fingers() -> None:
    open_hand = load_hand(thumb_preshape=0.0)
    bent = load_hand(thumb_preshape=0.5)
    tip_open = open_hand.box("thumb_1").T_hand_box[:3, 3]
    tip_bent = bent.box("thumb_1").T_hand_box[:3, 3]
    assert tip_bent[1] > tip_open[1] + 0.01  # moves from -y towards the fingers at +y
    with pytest.raises(VilError):
        load_hand(thumb_preshape=1.5)


def test_bad_hand_yaml(tmp_path: Path) -> None:
    p = tmp_path / "hand.yaml"
    p.write_text("closing_axis: [0, 1, 0]\n")
    with pytest.raises(VilError, match="hand"):
        load_hand(path=p)
    with pytest.raises(VilError, match="does not exist"):
        load_hand(path=tmp_path / "missing.yaml")
    raw = yaml.safe_load((robots_dir() / "armar_de_hand" / "hand.yaml").read_text())
    raw["closing_axis"] = [0.0, 0.0, 1.0]
    with pytest.raises(VilError, match="perpendicular"):
        parse_hand_yaml(raw, p)


def test_spheres_fill_box() -> None:
    h = load_hand()
    box = h.box("palm")
    c, r = box_spheres(box, 0.5)
    # Every sphere lies inside the box; the box's front face is reached within 1.5 mm.
    rng = np.random.default_rng(0)
    for ci, ri in zip(c, r):
        u = rng.normal(size=(50, 3))
        pts = ci + ri * 0.999 * u / np.linalg.norm(u, axis=1, keepdims=True)
        assert box_contains(box, pts, margin=-1e-9).all()
    hx, hy = box.half_extents[:2] - r[0]
    front = np.array([[x, y, 0.0] for x in np.linspace(-hx, hx, 9) for y in np.linspace(-hy, hy, 9)])
    gap = np.min(np.linalg.norm(front[:, None] - c[None], axis=2) - r[None], axis=1)
    assert gap.max() < 0.0015


def test_sdf_grid_and_collisions() -> None:
    box = trimesh.creation.box((0.06, 0.06, 0.06))
    q = MeshQuery(box)
    sdf = SdfGrid(box, 0.002, pad=0.03, query=q)
    pts = np.random.default_rng(1).uniform(-0.05, 0.05, (500, 3))
    np.testing.assert_allclose(sdf(pts), q.signed_distance(pts), atol=1.5e-3)
    h = load_hand()
    chk = HandCollisionChecker(box, h)
    # Palm facing the cube's +x face (approach -x), palm surface 1 mm off: free; 5 mm in: collides.
    R = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    T_free = make_T(R, [0.031, 0.0, 0.0])
    T_in = make_T(R, [0.025, 0.0, 0.0])
    T_far = make_T(R, [0.3, 0.0, 0.0])
    col = chk.collides(np.stack([T_free, T_in, T_far]))
    assert list(col) == [False, True, False]
    assert chk.penetration(T_in[None])[0] == pytest.approx(0.005, abs=0.0015)
    # The approach from 8 cm back passes through nothing for T_free.
    assert not chk.approach_collides(T_free[None], 0.08, 4)[0]
    # Approaching T_free from the other side of the cube (pre-grasp behind it) collides.
    R_back = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    T_behind = make_T(R_back, [0.031, 0.0, 0.0])
    assert chk.approach_collides(T_behind[None], 0.08, 4)[0]
    # Closing region: the cube sits in front of the palm for T_free, nothing for T_far.
    counts = chk.closing_counts(np.stack([T_free, T_far]))
    assert counts[0] > 10 and counts[1] == 0
