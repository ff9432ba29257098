"""MIMO discrimination + direct transfer of the demo grasp, with a freshly initialised (untrained
but real) MIMO field: the properties checked here hold for any weights (identical poses have
zero distance, descriptors are rotation invariant, the fused set is well formed)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.grasping.antipodal import AntipodalConfig, sample_antipodal_grasps
from vil_app.grasping.collision import HandCollisionChecker
from vil_app.grasping.discriminate import (
    DiscriminateConfig,
    back_off,
    descriptor_distances,
    discriminate_and_transfer,
    hand_query_points,
    perturb,
)
from vil_app.grasping.hand_model import load_hand
from vil_app.mimo.field import MimoField
from vil_app.mimo.model import MimoNet, ModelConfig


@pytest.fixture(scope="module")
def setup():  # type: ignore[no-untyped-def]
    torch.manual_seed(0)
    field = MimoField(MimoNet(ModelConfig()), "test", "mimo4")
    hand = load_hand()
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    mesh.apply_translation([0.0, 0.0, 0.05])
    pts, _ = trimesh.sample.sample_surface(mesh, 800, seed=0)
    cand = sample_antipodal_grasps(mesh, hand, AntipodalConfig(n_candidates=24, n_surface_points=300, max_rounds=4), seed=0)
    return field, hand, mesh, np.asarray(pts), cand


def test_query_points(setup) -> None:  # type: ignore[no-untyped-def]
    _, hand, _, _, _ = setup
    kp = hand_query_points(hand, "keypoints")
    np.testing.assert_array_equal(kp, hand.keypoints)
    full = hand_query_points(hand, "keypoints+closing", 50, seed=1)
    assert full.shape == (len(kp) + 50, 3)
    b = hand.closing_region
    assert np.all(np.abs(full[len(kp):] - b.T_hand_box[:3, 3]) <= b.half_extents + 1e-12)
    np.testing.assert_array_equal(full, hand_query_points(hand, "keypoints+closing", 50, seed=1))


def test_distance_zero_for_same_pose_and_rotation_invariant(setup) -> None:  # type: ignore[no-untyped-def]
    field, hand, _, pts, cand = setup
    X = hand_query_points(hand, "keypoints", 0)
    lat = field.encode(pts)
    j = 5
    ref = field.pose_descriptor(lat, cand.poses[j][None], X)[0]
    d = descriptor_distances(field, lat, ref, cand.poses, X, batch=8)
    assert d[j] < 1e-3 * np.median(d)  # float32 round-off only
    assert np.argmin(d) == j and np.sort(d)[1] > 0
    # The same object and grasp seen rotated and moved: the same descriptor.
    D = make_T(rotvec_to_matrix(np.array([0.4, -1.1, 0.7])), [0.2, -0.1, 0.3])
    lat_r = field.encode(pts @ D[:3, :3].T + D[:3, 3])
    ref_r = field.pose_descriptor(lat_r, (D @ cand.poses[j])[None], X)[0]
    scale = np.abs(ref).sum(-1).mean()
    assert np.abs(ref_r - ref).sum(-1).mean() < 0.05 * scale
    d_r = descriptor_distances(field, lat, ref_r, cand.poses, X)
    assert np.argmin(d_r) == j


def test_perturb_and_back_off(setup) -> None:  # type: ignore[no-untyped-def]
    _, hand, mesh, _, cand = setup
    rng = np.random.default_rng(0)
    P = perturb(cand.poses[0], 50, rng, 0.005, 5.0)
    dt = np.linalg.norm(P[:, :3, 3] - (P[:, :3, :3] @ np.zeros(3) + cand.poses[0][:3, 3]), axis=1)
    assert 0.002 < np.median(dt) < 0.015
    checker = HandCollisionChecker(mesh, hand)
    inside = cand.poses[:4].copy()
    inside[:, :3, 3] += 0.02 * inside[:, :3, 2]  # pushed 2 cm into the object
    assert checker.collides(inside).all()
    out = back_off(inside, checker, 0.001, 0.04)
    assert not checker.collides(out).any()
    np.testing.assert_allclose(out[:, :3, :3], inside[:, :3, :3])
    # an allowance (a learned grasp's own overlap with its object) backs off only beyond it
    pen = checker.penetration(inside)
    assert np.all(pen > 0.003)
    kept = back_off(inside, checker, 0.001, 0.04, allowance=pen)
    np.testing.assert_allclose(kept, inside)
    assert not checker.approach_collides(inside, 0.0, allowance=pen).any()
    assert checker.approach_collides(inside, 0.0, allowance=pen - 0.002).all()
    part = back_off(inside, checker, 0.001, 0.04, allowance=pen - 0.002)
    moved = np.einsum("ni,ni->n", inside[:, :3, 3] - part[:, :3, 3], inside[:, :3, 2])
    back = np.einsum("ni,ni->n", inside[:, :3, 3] - out[:, :3, 3], inside[:, :3, 2])
    assert np.all((moved > 0.0) & (moved < back))  # backed off less than all the way out


def test_fused_set(setup) -> None:  # type: ignore[no-untyped-def]
    field, hand, mesh, pts, cand = setup
    checker = HandCollisionChecker(mesh, hand)
    D = make_T(rotvec_to_matrix(np.array([0.0, 0.0, 0.9])), [0.1, 0.0, 0.0])
    demo_pts = pts @ D[:3, :3].T + D[:3, 3]
    T_demo = D @ cand.poses[3]
    cfg = DiscriminateConfig(top_k=5, n_perturb=4, n_starts=3, iters=15, n_closing_queries=20)
    fused = discriminate_and_transfer(field, demo_pts, T_demo, pts, cand.poses, hand, checker, cfg, seed=0)
    assert len(fused) == 5 + 1 + 4
    assert list(fused.provenance[:5]) == ["discriminated"] * 5
    assert fused.provenance[5] == "transferred" and set(fused.provenance[6:]) == {"perturbed"}
    assert fused.candidate_index[0] == 3  # the demo grasp itself is the most similar candidate
    np.testing.assert_array_equal(fused.poses[:5], cand.poses[fused.candidate_index[:5]])
    assert np.all(np.diff(fused.distance[:5]) >= 0)
    assert fused.candidate_distance.shape == (len(cand),)
    assert np.all((fused.similarity > 0) & (fused.similarity <= 1))
    assert not checker.collides(fused.poses[5:]).any()
    again = discriminate_and_transfer(field, demo_pts, T_demo, pts, cand.poses, hand, checker, cfg, seed=0)
    np.testing.assert_array_equal(again.poses, fused.poses)


def test_most_demo_like_keeps_grasps_within_the_ratio_of_the_nearest() -> None:
    from vil_app.grasping.discriminate import most_demo_like

    rng = np.random.default_rng(3)
    d = rng.uniform(4.0, 10.0, size=40)
    for ratio in (1.2, 1.6, 2.5):
        keep = most_demo_like(d, ratio)
        assert np.all(np.diff(d[keep]) >= 0)  # most similar first
        assert set(keep) == set(np.nonzero(d <= ratio * d.min())[0])
    assert list(most_demo_like(d, None)) == list(np.argsort(d, kind="stable"))
    assert len(most_demo_like(d, 1.0, min_keep=5)) == 5  # the floor holds when the ratio keeps fewer
    assert np.argmin(d) in most_demo_like(d, 1.0)
