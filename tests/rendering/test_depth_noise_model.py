"""The depth noise model: grows with distance, invalidates grazing and edge pixels, seeded."""

from __future__ import annotations

import numpy as np
import trimesh

from vil_app.geometry.se3 import make_T, rotvec_to_matrix
from vil_app.rendering.camera import Intrinsics
from vil_app.rendering.noise import DepthNoise, apply_depth_noise
from vil_app.rendering.raycast import Renderer, SceneObject

K = Intrinsics.azure_kinect_nfov_binned()
WALL = trimesh.creation.box((6.0, 6.0, 0.01))
BALL = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
NO_EFFECTS = DepthNoise(
    edge_invalid_prob=0.0, dropout_prob=0.0, quantization_m=0.0, max_incidence_deg=90.0
)


def _wall(z: float, tilt_deg: float = 0.0) -> SceneObject:
    R = rotvec_to_matrix(np.array([np.radians(tilt_deg), 0.0, 0.0]))
    return SceneObject("wall", WALL, make_T(R, (0.0, 0.0, z)), instance_id=1)


def _residual_std(renderer: Renderer, z: float, cfg: DepthNoise, seed: int) -> float:
    clean = renderer.render([_wall(z)], K, np.eye(4), with_normals=True)
    noisy = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(seed))
    ok = (noisy > 0) & (clean.depth > 0)
    return float(np.std(noisy[ok] - clean.depth[ok]))


def test_axial_noise_grows_with_distance_and_matches_model() -> None:
    renderer = Renderer()
    s1 = _residual_std(renderer, 1.0, NO_EFFECTS, 0)
    s25 = _residual_std(renderer, 2.5, NO_EFFECTS, 0)
    assert s25 > 2.5 * s1
    # The wall faces the camera; incidence grows towards the image corners (up to ~45 deg), so
    # the measured std sits between the on-axis model value and a little above it.
    for z, s in ((1.0, s1), (2.5, s25)):
        on_axis = float(NO_EFFECTS.axial_sigma(np.float32(z)))
        assert on_axis * 0.95 < s < on_axis * 1.4, (z, s, on_axis)


def test_noise_is_deterministic_by_seed() -> None:
    renderer = Renderer()
    clean = renderer.render(
        [_wall(1.2), SceneObject("ball", BALL, make_T(t=(0, 0, 0.9)), instance_id=2)],
        K,
        np.eye(4),
        with_normals=True,
    )
    cfg = DepthNoise(lateral_sigma_px=0.7, flying_pixel_prob=0.3)
    a = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(11))
    b = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(11))
    c = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(12))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32


def test_grazing_angles_become_invalid() -> None:
    renderer = Renderer()
    cfg = DepthNoise(edge_invalid_prob=0.0, dropout_prob=0.0)
    rng = np.random.default_rng(0)
    fronto = renderer.render([_wall(1.5)], K, np.eye(4), noise=cfg, rng=rng)
    grazing = renderer.render([_wall(1.5, tilt_deg=86.0)], K, np.eye(4), noise=cfg, rng=rng)
    clean_grazing = renderer.render([_wall(1.5, tilt_deg=86.0)], K, np.eye(4), with_normals=True)
    assert (fronto.depth > 0).mean() > 0.99
    seen = clean_grazing.depth > 0
    assert seen.sum() > 1000
    # Near the optical axis the wall is seen at ~86 deg: beyond the 80 deg limit, all invalid.
    v0, u0 = int(K.cy), int(K.cx)
    centre = grazing.depth[v0 - 5 : v0 + 5, u0 - 5 : u0 + 5]
    assert (centre == 0).all()
    assert (grazing.depth[seen] > 0).mean() < 0.5


def test_edges_dropout_range_and_quantisation() -> None:
    renderer = Renderer()
    clean = renderer.render(
        [_wall(1.5), SceneObject("ball", BALL, make_T(t=(0, 0, 0.9)), instance_id=2)],
        K,
        np.eye(4),
        with_normals=True,
    )
    cfg = DepthNoise(edge_invalid_prob=1.0, dropout_prob=0.0, max_incidence_deg=90.0)
    noisy = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(0))
    # The ball's outline (a depth jump of ~0.5 m) is invalid; its inside mostly is not.
    ball = clean.seg == 2
    inner = ball.copy()
    inner[1:-1, 1:-1] = (
        ball[1:-1, 1:-1] & ball[:-2, 1:-1] & ball[2:, 1:-1] & ball[1:-1, :-2] & ball[1:-1, 2:]
    )
    outline = ball & ~inner
    assert outline.sum() > 50
    assert (noisy[outline] == 0).all()
    assert (noisy[inner & ~outline] > 0).mean() > 0.95
    # Output is on a 1 mm grid.
    valid = noisy[noisy > 0]
    np.testing.assert_allclose(valid * 1000.0, np.rint(valid * 1000.0), atol=1e-3)

    drop = apply_depth_noise(
        clean.depth,
        None,
        K,
        DepthNoise(dropout_prob=0.2, edge_invalid_prob=0.0),
        np.random.default_rng(0),
    )
    frac = (drop[clean.depth > 0] == 0).mean()
    assert 0.17 < frac < 0.23
    near = renderer.render([_wall(0.3)], K, np.eye(4), with_normals=True)
    assert (
        apply_depth_noise(near.depth, near.normals, K, DepthNoise(), np.random.default_rng(0)) == 0
    ).all()


def test_flying_pixels_lie_between_surfaces() -> None:
    renderer = Renderer()
    clean = renderer.render(
        [_wall(1.5), SceneObject("ball", BALL, make_T(t=(0, 0, 0.9)), instance_id=2)],
        K,
        np.eye(4),
        with_normals=True,
    )
    cfg = DepthNoise(
        edge_invalid_prob=0.0,
        flying_pixel_prob=1.0,
        dropout_prob=0.0,
        max_incidence_deg=90.0,
        quantization_m=0.0,
        axial_base_m=0.0,
        axial_quadratic_m=0.0,
        axial_angle_m=0.0,
    )
    noisy = apply_depth_noise(clean.depth, clean.normals, K, cfg, np.random.default_rng(0))
    moved = np.abs(noisy - clean.depth) > 0.01
    assert moved.sum() > 30
    assert (clean.seg[moved] == 2).all()  # only the foreground side of the edge flies
    assert ((noisy[moved] > 0.8) & (noisy[moved] < 1.5)).all()
