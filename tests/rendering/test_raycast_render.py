"""The ray-cast renderer against analytic answers: a sphere at a known distance."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from vil_app.errors import VilError
from vil_app.geometry.se3 import make_T
from vil_app.rendering.camera import Intrinsics, backproject, look_at
from vil_app.rendering.noise import DepthNoise
from vil_app.rendering.raycast import Light, Renderer, SceneObject, render_rgbd
from vil_app.rendering.textures import CheckerTexture, WoodTexture

K = Intrinsics.azure_kinect_nfov()
R_SPHERE = 0.1
D_SPHERE = 1.0


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=5, radius=R_SPHERE)


def _sphere_scene(
    sphere: trimesh.Trimesh, color: tuple[int, int, int] = (200, 60, 40)
) -> list[SceneObject]:
    return [SceneObject("ball", sphere, make_T(t=(0.0, 0.0, D_SPHERE)), color=color, instance_id=7)]


def _analytic_depth(u: int, v: int) -> float:
    """Depth (camera z) where the ray through pixel (u, v) enters the sphere at (0, 0, D)."""
    d = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])
    dd = d @ d
    return float((D_SPHERE - np.sqrt(D_SPHERE**2 - dd * (D_SPHERE**2 - R_SPHERE**2))) / dd)


def test_sphere_depth_and_mask_area(sphere: trimesh.Trimesh) -> None:
    frame = render_rgbd(_sphere_scene(sphere), K, np.eye(4))
    assert frame.rgb.shape == (K.height, K.width, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.dtype == np.float32 and frame.seg.dtype == np.int32
    u, v = round(K.cx), round(K.cy)
    assert abs(frame.depth[v, u] - _analytic_depth(u, v)) < 1e-3
    assert abs(frame.depth[v, u] - (D_SPHERE - R_SPHERE)) < 2e-3

    # The silhouette of a sphere on the optical axis is a disc of radius f * tan(asin(r / D)).
    tan_a = np.tan(np.arcsin(R_SPHERE / D_SPHERE))
    area = np.pi * K.fx * K.fy * tan_a**2
    mask = frame.seg == 7
    assert abs(mask.sum() - area) / area < 0.02
    assert set(np.unique(frame.seg)) == {0, 7}
    np.testing.assert_array_equal(mask, frame.depth > 0)

    # Every hit pixel's depth agrees with the analytic sphere (faceting error well below 1 mm).
    vs, us = np.nonzero(mask)
    pick = np.linspace(0, len(us) - 1, 200).astype(int)
    err = [abs(frame.depth[vs[i], us[i]] - _analytic_depth(us[i], vs[i])) for i in pick]
    assert max(err) < 1e-3
    # Back-projected hits lie on the sphere surface.
    pts = backproject(frame.depth, K, mask)
    radial = np.linalg.norm(pts - np.array([0.0, 0.0, D_SPHERE]), axis=1)
    assert np.abs(radial - R_SPHERE).max() < 1e-3


def test_shading_and_colours(sphere: trimesh.Trimesh) -> None:
    renderer = Renderer(background=(10, 20, 30))
    # Light from image-up (-y) and towards the camera (-z): the top of the ball is the bright side.
    light = Light(direction_world=(0.0, -1.0, -1.0), ambient=0.2, diffuse=0.8, headlight=0.0)
    frame = renderer.render(
        _sphere_scene(sphere, color=(200, 60, 40)), K, np.eye(4), light=light, with_normals=True
    )
    assert tuple(frame.rgb[0, 0]) == (10, 20, 30)
    vs, _ = np.nonzero(frame.seg == 7)
    top = frame.rgb[vs.min() + 5, round(K.cx)].astype(int)
    bottom = frame.rgb[vs.max() - 5, round(K.cx)].astype(int)
    centre = frame.rgb[round(K.cy), round(K.cx)].astype(int)
    assert top.sum() > bottom.sum() + 100
    for px in (top, centre):
        assert px[0] > px[1] > 0 and px[0] > px[2]  # red stays red under white light
    # Normals face the camera and are unit length where something was hit.
    n = frame.normals[frame.seg == 7]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    assert (n[:, 2] < 0).all()
    assert np.allclose(frame.normals[frame.seg == 0], 0.0)


def test_textures_and_table_scene() -> None:
    table = trimesh.creation.box((1.0, 0.6, 0.04))
    table.apply_translation((0.0, 0.0, -0.02))
    cube = trimesh.creation.box((0.1, 0.1, 0.1))
    T_cam = look_at(np.array([0.0, -0.7, 0.8]), np.zeros(3))
    objs = [
        SceneObject(
            "table",
            table,
            np.eye(4),
            texture=CheckerTexture(0.1, (250, 250, 250), (0, 0, 0)),
            instance_id=1,
        ),
        SceneObject("cube", cube, make_T(t=(0.0, 0.0, 0.05)), color=(30, 200, 30), instance_id=2),
    ]
    frame = render_rgbd(objs, Intrinsics.azure_kinect_nfov_binned(), T_cam)
    table_px = frame.rgb[frame.seg == 1].astype(int).sum(axis=1)
    # A checkerboard gives both very bright and very dark table pixels.
    assert (table_px > 450).mean() > 0.2 and (table_px < 60).mean() > 0.2
    cube_px = frame.rgb[frame.seg == 2].astype(int)
    assert (cube_px[:, 1] > cube_px[:, 0]).all()
    # The cube top (z = 0.1) is closer to the camera than the table around it.
    assert np.median(frame.depth[frame.seg == 2]) < np.median(frame.depth[frame.seg == 1])

    wood = WoodTexture().colors(np.random.default_rng(0).uniform(-0.5, 0.5, (1000, 3)))
    assert wood.shape == (1000, 3) and 0.0 <= wood.min() and wood.max() <= 1.0
    assert wood.std(axis=0).min() > 0.02  # grain varies


def test_pose_update_and_determinism(sphere: trimesh.Trimesh) -> None:
    renderer = Renderer()
    noise = DepthNoise()
    obj = _sphere_scene(sphere)[0]
    a = renderer.render([obj], K, np.eye(4), noise=noise, rng=np.random.default_rng(3))
    b = renderer.render([obj], K, np.eye(4), noise=noise, rng=np.random.default_rng(3))
    c = renderer.render([obj], K, np.eye(4), noise=noise, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(a.depth, b.depth)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not np.array_equal(a.depth, c.depth)
    # Moving the object (same cached mesh) moves its depth; moving the camera back does the same.
    moved = SceneObject("ball", sphere, make_T(t=(0.0, 0.0, D_SPHERE + 0.5)), instance_id=7)
    d_obj = renderer.render([moved], K, np.eye(4))
    d_cam = renderer.render([obj], K, make_T(t=(0.0, 0.0, -0.5)))
    u, v = round(K.cx), round(K.cy)
    assert abs(d_obj.depth[v, u] - (D_SPHERE + 0.5 - R_SPHERE)) < 2e-3
    np.testing.assert_allclose(d_obj.depth, d_cam.depth, atol=1e-4)
    assert len(renderer._meshes) == 1
    # Editing a cached mesh in place is seen by the next frame.
    box = trimesh.creation.box((0.2, 0.2, 0.2))
    obj_box = SceneObject("box", box, make_T(t=(0.0, 0.0, 1.0)), instance_id=3)
    before = renderer.render([obj_box], K, np.eye(4)).depth[v, u]
    box.apply_translation((0.0, 0.0, 0.3))
    after = renderer.render([obj_box], K, np.eye(4)).depth[v, u]
    assert abs(before - 0.9) < 1e-4 and abs(after - 1.2) < 1e-4


def test_invalid_inputs(sphere: trimesh.Trimesh) -> None:
    with pytest.raises(VilError, match="instance_id"):
        render_rgbd([SceneObject("x", sphere, np.eye(4), instance_id=0)], K, np.eye(4))
    with pytest.raises(VilError, match="Generator"):
        render_rgbd(_sphere_scene(sphere), K, np.eye(4), noise=DepthNoise())


def test_shadows_darken_the_table_under_an_object() -> None:
    table = trimesh.creation.box((1.0, 1.0, 0.02))
    plate = trimesh.creation.box((0.1, 0.1, 0.01))
    # Camera looking straight down from 1 m; light from straight above.
    T_cam = look_at(np.array([0.0, -0.3, 1.0]), np.zeros(3))
    objs = [
        SceneObject("table", table, make_T(t=(0, 0, -0.01)), color=(200, 200, 200), instance_id=1),
        SceneObject("plate", plate, make_T(t=(0.0, 0.0, 0.3)), color=(50, 50, 200), instance_id=2),
    ]
    kb = Intrinsics.azure_kinect_nfov_binned()
    up = (0.0, 0.0, 1.0)
    plain = render_rgbd(objs, kb, T_cam, light=Light(direction_world=up, headlight=0.0))
    shadowed = render_rgbd(
        objs, kb, T_cam, light=Light(direction_world=up, headlight=0.0, shadows=True)
    )
    np.testing.assert_array_equal(plain.depth, shadowed.depth)
    darker = (shadowed.rgb.astype(int).sum(-1) < plain.rgb.astype(int).sum(-1) - 60) & (
        plain.seg == 1
    )
    # The shadow is the plate's footprint (0.1 m square) on the table: a few hundred pixels, and
    # only table pixels are darkened; the plate itself stays lit.
    assert 150 < darker.sum() < 2000
    lit_plate = plain.seg == 2
    np.testing.assert_array_equal(shadowed.rgb[lit_plate], plain.rgb[lit_plate])
