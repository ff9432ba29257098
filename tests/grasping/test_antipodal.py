"""Antipodal grasp candidates for the ARMAR-DE hand: geometry of each grasp, collision-freeness,
coverage of the graspable parts, determinism."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.grasping.antipodal import AntipodalConfig, grasp_centres, sample_antipodal_grasps
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.hand_model import load_hand
from vil_app.grasping.mesh_query import MeshQuery
from vil_app.objects import get_category

QUICK = AntipodalConfig(n_candidates=120, n_surface_points=600, max_rounds=8)


def _check_geometry(c, hand, mesh) -> None:  # type: ignore[no-untyped-def]
    R = c.poses[:, :3, :3]
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    assert np.all(np.linalg.det(R) > 0.999)
    d = c.contacts[:, 1] - c.contacts[:, 0]
    w = np.linalg.norm(d, axis=1)
    np.testing.assert_allclose(w, c.widths)
    assert np.all(w <= hand.aperture) and np.all(w >= hand.min_width)
    # The hand's closing axis points from the first contact to the second.
    closing_obj = np.einsum("nij,j->ni", R, hand.closing_axis)
    np.testing.assert_allclose(closing_obj, d / w[:, None], atol=1e-9)
    # Contacts lie on the surface.
    dist = np.abs(MeshQuery(mesh).signed_distance(c.contacts.reshape(-1, 3)))
    assert dist.max() < 1e-4
    # The grasp centre (for the width, at some depth towards the palm) is the contacts' midpoint:
    # in the hand frame the midpoint has the x/y of hand.yaml's grasp centre for that width and
    # a z between the palm side and hand.yaml's value.
    mid_h = np.einsum("nji,nj->ni", R, c.centres - c.poses[:, :3, 3])
    gc = hand.grasp_centre(w)
    np.testing.assert_allclose(mid_h[:, :2], gc[:, :2], atol=1e-9)
    assert np.all(mid_h[:, 2] <= gc[:, 2] + 1e-9) and np.all(mid_h[:, 2] >= 0.0)
    assert np.all((c.scores > 0.8) & (c.scores <= 1.0))


def test_cylinder_grasps_are_valid_and_collision_free() -> None:
    hand = load_hand(thumb_preshape=0.35)
    cyl = trimesh.creation.cylinder(radius=0.015, height=0.12, sections=48)
    c = sample_antipodal_grasps(cyl, hand, QUICK, seed=0)
    assert len(c) == QUICK.n_candidates and c.n_valid >= len(c)
    _check_geometry(c, hand, cyl)
    # A 3 cm cylinder is squeezed across its diameter (or along its short axis, never more).
    assert np.median(c.widths) == pytest.approx(0.03, abs=0.004)
    chk = HandCollisionChecker(cyl, hand, QUICK.collision, seed=5)
    assert not chk.approach_collides(c.poses, QUICK.pregrasp_distance, QUICK.approach_steps).any()
    # Approaches are spread over the whole circle around the cylinder.
    az = np.degrees(np.arctan2(c.poses[:, 1, 2], c.poses[:, 0, 2]))
    assert np.histogram(az, bins=8, range=(-180, 180))[0].min() > 0
    # Wider than the aperture: nothing to grasp.
    big = trimesh.creation.box((0.2, 0.2, 0.2))
    with pytest.raises(VilError, match="no collision-free"):
        sample_antipodal_grasps(big, hand, AntipodalConfig(n_candidates=10, n_surface_points=200, max_rounds=2), seed=0)


def test_deterministic() -> None:
    hand = load_hand()
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.08, sections=32)
    cfg = AntipodalConfig(n_candidates=40, n_surface_points=300, max_rounds=3)
    a = sample_antipodal_grasps(cyl, hand, cfg, seed=3)
    b = sample_antipodal_grasps(cyl, hand, cfg, seed=3)
    c = sample_antipodal_grasps(cyl, hand, cfg, seed=4)
    assert a.poses.tobytes() == b.poses.tobytes()
    assert not np.array_equal(a.poses, c.poses)


def _parts(obj, cand) -> Counter:  # type: ignore[no-untyped-def]
    labels = obj.part_labels(cand.contacts.reshape(-1, 3)).reshape(-1, 2)
    return Counter(str(a) for a, b in labels if a == b)


def test_mug_candidates_cover_handle_rim_body() -> None:
    hand = load_hand(thumb_preshape=0.35)
    mug = get_category("mug").canonical()
    c = sample_antipodal_grasps(mug.mesh, hand, AntipodalConfig(), seed=0)
    assert len(c) == 300
    _check_geometry(c, hand, mug.mesh)
    parts = _parts(mug, c)
    for part in ("handle", "rim", "body"):
        assert parts[part] >= 15, parts


def test_bottle_candidates_cover_neck_body_cap() -> None:
    # Body grasps of a bottle need the open thumb (the preshaped thumb hits a 7 cm body).
    hand = load_hand(thumb_preshape=0.0)
    bottle = get_category("bottle").canonical()
    c = sample_antipodal_grasps(bottle.mesh, hand, AntipodalConfig(n_candidates=200), seed=0)
    parts = _parts(bottle, c)
    for part in ("neck", "body", "cap"):
        assert parts[part] >= 15, parts


def test_grasp_centres_depth() -> None:
    hand = load_hand()
    w = np.array([0.01, 0.05, 0.09])
    top = grasp_centres(hand, w, np.zeros(3), 0.008)
    deep = grasp_centres(hand, w, np.ones(3), 0.008)
    np.testing.assert_allclose(top, hand.grasp_centre(w))
    np.testing.assert_allclose(deep[:, 2], 0.008)
    np.testing.assert_allclose(deep[:, :2], top[:, :2])


def test_standing_mug_candidates_keep_the_hand_above_the_table() -> None:
    """With the support plane (the mug stands on z = 0) no candidate comes from below or reaches
    under the base; without it many do. Handle and rim stay covered."""
    from vil_app.grasping.collision import hand_spheres, plane_clearance

    hand = load_hand(thumb_preshape=0.35)
    mug = get_category("mug").canonical()
    c, r, _ = hand_spheres(hand)
    up = np.array([0.0, 0.0, 1.0])
    free = sample_antipodal_grasps(mug.mesh, hand, QUICK, seed=0)
    standing = sample_antipodal_grasps(mug.mesh, hand, AntipodalConfig(**{**QUICK.__dict__, "max_approach_z": 0.25,
                                                                          "support_clearance": 0.01}), seed=0)
    h_free = plane_clearance(free.poses, c, r, up, 0.0, QUICK.pregrasp_distance)
    h = plane_clearance(standing.poses, c, r, up, 0.0, QUICK.pregrasp_distance)
    assert (h_free <= 0.01).mean() > 0.3
    assert np.all(h > 0.01) and np.all(standing.poses[:, 2, 2] <= 0.25)
    parts = _parts(mug, standing)
    assert parts["handle"] > 0 and parts["rim"] > 0, parts
