"""Importing meshes as they come from the web: repair, canonical frame, report, errors, CLI."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from vil_app.errors import VilError
from vil_app.objects import get_category
from vil_app.objects.mesh_import import choose_scale, load_object_mesh
from vil_app.objects.procedural import surface_distance

RES = 48  # coarser than the default to keep the tests quick


def _inside(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    return scene.compute_occupancy(o3d.core.Tensor(points.astype(np.float32))).numpy().astype(bool)


def _clean_single_body(m: trimesh.Trimesh) -> None:
    assert m.is_watertight and m.is_winding_consistent and m.body_count == 1 and m.volume > 0
    assert abs(m.bounds[0, 2]) < 1e-9


def test_two_overlapping_bodies_in_millimetres_become_their_union(tmp_path: Path) -> None:
    cyl = trimesh.creation.cylinder(radius=30, height=80, sections=48)
    cyl.apply_translation([0, 0, 40])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=25)
    ball.apply_translation([0, 0, 85])
    path = tmp_path / "overlap.obj"
    trimesh.util.concatenate([cyl, ball]).export(path)
    inst, rep = load_object_mesh(path, resolution=RES)
    _clean_single_body(inst.mesh)
    assert rep.bodies_in == 2 and rep.bodies_merged == 2 and rep.remeshed and rep.watertight_out
    assert rep.scale == pytest.approx(0.001) and "millimetres" in rep.scale_reason
    # union volume: cylinder + the part of the sphere above it (cap of height 30 mm)
    h = 0.030
    cap = np.pi * h**2 * (3 * 0.025 - h) / 3
    expected = np.pi * 0.03**2 * 0.08 + cap
    assert inst.mesh.volume == pytest.approx(expected, rel=0.04)
    np.testing.assert_allclose(inst.mesh.extents, [0.06, 0.06, 0.11], atol=0.002)
    assert inst.category == "object" and set(inst.part_labels(inst.mesh.vertices[:20])) == {"object"}
    assert rep.surface_error_max_mm < 2.0


def test_mug_with_a_hole_is_closed_and_keeps_its_handle(tmp_path: Path) -> None:
    mug = get_category("mug").canonical()
    m = mug.mesh.copy()
    centres = m.triangles_center
    m.update_faces(np.linalg.norm(centres - [-0.042, 0.0, 0.05], axis=1) > 0.008)
    assert not m.is_watertight
    path = tmp_path / "holey_mug.stl"
    m.export(path)
    inst, rep = load_object_mesh(path, category="mug", resolution=RES)
    _clean_single_body(inst.mesh)
    assert not rep.watertight_in and rep.boundary_loops_in >= 1 and rep.holes_closed == rep.boundary_loops_in
    assert inst.mesh.volume == pytest.approx(mug.mesh.volume, rel=0.05)
    assert inst.mesh.euler_number == mug.mesh.euler_number == 0, "the hole is closed, the handle kept"
    assert rep.faces_out <= 5000
    # canonical frame: handle at +x, origin at the base centre, so the generator's keypoints hold
    assert abs(rep.yaw_deg) < 5.0
    d = surface_distance(inst.mesh, np.stack([mug.keypoints["handle_centre"], mug.keypoints["rim_opposite_handle"]]))
    assert d.max() < 0.006
    assert inst.part_labels(mug.keypoints["handle_centre"][None])[0] == "handle"
    assert inst.part_labels(mug.keypoints["rim_opposite_handle"][None])[0] == "rim"
    assert {"base_centre", "rim_near_handle", "rim_opposite_handle"} <= set(inst.keypoints)
    assert surface_distance(inst.mesh, np.stack(list(inst.keypoints.values()))).max() < 0.005


def test_flipped_normals_are_repaired(tmp_path: Path) -> None:
    bottle = get_category("bottle").sample("test", 0).mesh
    faces = bottle.faces.copy()
    flip = np.random.default_rng(0).random(len(faces)) < 0.4
    faces[flip] = faces[flip][:, ::-1]
    path = tmp_path / "flipped.ply"
    trimesh.Trimesh(bottle.vertices, faces, process=False).export(path)
    inst, rep = load_object_mesh(path, category="bottle", resolution=RES)
    _clean_single_body(inst.mesh)
    assert not rep.winding_consistent_in and rep.remeshed
    assert inst.mesh.volume == pytest.approx(bottle.volume, rel=0.05)
    labels = inst.part_labels(np.array([inst.keypoints["cap_top"], [bottle.extents[0] / 2, 0, 0.05]]))
    assert list(labels) == ["cap", "body"]


def test_glb_scene_y_up_with_two_geometries(tmp_path: Path) -> None:
    mug = get_category("mug").sample("test", 1).mesh
    to_y_up = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1.0]])
    yaw = trimesh.transformations.rotation_matrix(np.radians(70), [0, 0, 1])
    scene = trimesh.Scene()
    scene.add_geometry(mug, transform=to_y_up @ yaw)
    scene.add_geometry(trimesh.creation.box((0.02, 0.02, 0.02)), transform=to_y_up @ trimesh.transformations.translation_matrix([0.3, 0, 0.01]))
    path = tmp_path / "scene.glb"
    scene.export(path)
    inst, rep = load_object_mesh(path, category="mug", resolution=RES)
    _clean_single_body(inst.mesh)
    assert rep.geometries == 2 and rep.up_axis == "y" and rep.bodies_dropped >= 1
    assert inst.mesh.extents[2] == pytest.approx(mug.extents[2], abs=0.003), "upright"
    v = inst.mesh.vertices
    far = v[np.argmax(np.linalg.norm(v[:, :2], axis=1))]
    assert far[0] > 0.05 and abs(far[1]) < 0.01, "handle turned to +x"


@pytest.mark.parametrize("with_bottom", [False, True])
def test_one_sided_open_surfaces_get_a_wall_not_filled(tmp_path: Path, with_bottom: bool) -> None:
    """An open sleeve / a cup modelled as one surface stay hollow (given a thin wall)."""
    tube = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=48)
    keep = tube.face_normals[:, 2] < -0.5 if with_bottom else np.zeros(len(tube.faces), bool)
    tube.update_faces((np.abs(tube.face_normals[:, 2]) < 0.5) | keep)
    tube.apply_translation([0, 0, 0.05])
    path = tmp_path / "sheet.ply"
    tube.export(path)
    inst, rep = load_object_mesh(path, resolution=RES)
    _clean_single_body(inst.mesh)
    assert any("wall" in n for n in rep.notes)
    assert inst.mesh.euler_number == (2 if with_bottom else 0)  # cup: sphere-like; sleeve: torus-like
    solid = np.pi * 0.04**2 * 0.1
    assert inst.mesh.volume < 0.4 * solid, "not filled (a 2-voxel wall, 4 mm at this resolution)"
    assert not _inside(inst.mesh, np.array([[0.0, 0.0, 0.06]]))[0]


def test_clean_input_is_kept_and_moved_to_the_canonical_frame(tmp_path: Path) -> None:
    mug = get_category("mug").canonical().mesh.copy()
    mug.apply_translation([0.3, -0.2, 0.7])
    path = tmp_path / "mug.ply"
    mug.export(path)
    inst, rep = load_object_mesh(path, category="mug", scale=1.0)
    assert not rep.remeshed and rep.faces_out == len(mug.faces)
    np.testing.assert_allclose(inst.mesh.bounds, get_category("mug").canonical().mesh.bounds, atol=1e-6)


@pytest.mark.parametrize("content,suffix,match", [
    (b"", ".obj", "empty"),
    (b"\x00\x01garbage" * 40, ".ply", "could not read"),
    (b"\x00\x01garbage" * 40, ".glb", "could not read"),
    (b"solid x\nendsolid x\n", ".stl", "no triangles"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n", ".obj", "flat"),
    (b"v 0 0 0\nv 0 0 0\nv 0 0 0\nf 1 2 3\n", ".obj", "no usable triangles"),
    (b"hello", ".txt", "unsupported"),
])
def test_bad_files_raise_vil_error(tmp_path: Path, content: bytes, suffix: str, match: str) -> None:
    path = tmp_path / f"bad{suffix}"
    path.write_bytes(content)
    with pytest.raises(VilError, match=match):
        load_object_mesh(path)


def test_bad_arguments_raise_vil_error(tmp_path: Path) -> None:
    with pytest.raises(VilError, match="does not exist"):
        load_object_mesh(tmp_path / "missing.obj")
    path = tmp_path / "m.ply"
    get_category("bowl").canonical().mesh.export(path)
    with pytest.raises(VilError, match="up axis"):
        load_object_mesh(path, up_axis="w")
    with pytest.raises(VilError, match="unknown object category"):
        load_object_mesh(path, category="teapot")
    with pytest.raises(VilError, match="m large"):
        load_object_mesh(path, scale=100.0)
    with pytest.raises(VilError, match="no plausible"):
        choose_scale(1e7, "auto", "x")


def test_mesh_inspect_and_sample_commands(tmp_path: Path) -> None:
    from vil_app.cli import app
    from vil_app.viz.core import read_entity_paths

    runner = CliRunner()
    mesh_file = tmp_path / "mug.ply"
    r = runner.invoke(app, ["mesh", "sample", "--category", "mug", "--split", "test", "--index", "3",
                            "--out", str(mesh_file)])
    assert r.exit_code == 0, r.output
    assert trimesh.load(mesh_file).is_watertight and "handle_centre" in r.output
    out = tmp_path / "inspect"
    r = runner.invoke(app, ["mesh", "inspect", str(mesh_file), "--category", "mug", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "watertight_out" in r.output and "rim_near_handle" in r.output
    paths = read_entity_paths(out / "mesh_inspect.rrd")
    assert {"/mesh/raw", "/mesh/repaired", "/mesh/canonical_frame", "/mesh/keypoints", "/mesh/parts"} <= paths
    assert trimesh.load(out / "mug_repaired.ply").is_watertight
    import json

    report = json.loads((out / "mesh_report.json").read_text())
    assert report["watertight_out"] is True and "handle_centre" not in report["keypoints"]
    r = runner.invoke(app, ["mesh", "inspect", str(tmp_path / "nope.obj"), "--out", str(out)])
    assert r.exit_code != 0 and isinstance(r.exception, VilError)


@pytest.mark.parametrize("cat", ["mug", "bowl", "bottle", "container"])
def test_imported_part_labels_agree_with_the_generator(tmp_path: Path, cat: str) -> None:
    """Without generator parameters the parts come from geometry; they mostly agree."""
    src = get_category(cat).sample("test", 5)
    path = tmp_path / f"{cat}.ply"
    src.mesh.export(path)
    inst, rep = load_object_mesh(path, category=cat, scale=1.0)
    assert not rep.remeshed and inst.params == {} and inst.part_names == src.part_names
    pts = src.mesh.sample(2000, seed=4)
    if cat == "container":  # the importer turns the long side to x: same frame here
        assert abs(rep.yaw_deg) < 1.0 or abs(abs(rep.yaw_deg) - 180.0) < 1.0
    agree = np.mean(inst.part_labels(pts) == src.part_labels(pts))
    assert agree > 0.8, agree


@pytest.mark.parametrize("extent,expected", [(0.11, 1.0), (1.5, 1.0), (110.0, 0.001), (12.0, 0.01)])
def test_auto_scale_guesses_units(extent: float, expected: float) -> None:
    assert choose_scale(extent, "auto", "x")[0] == pytest.approx(expected)


def test_narrow_band_distance_exact_near_surface_bound_beyond() -> None:
    import open3d as o3d

    from vil_app.objects.mesh_import import _o3d_scene, narrow_band_distance

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    pitch = 0.004
    ax = np.arange(-0.08, 0.08 + 1e-9, pitch)
    grid = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).astype(np.float32)
    scene = _o3d_scene(sphere)
    exact = scene.compute_distance(o3d.core.Tensor(grid)).numpy()
    band = narrow_band_distance(scene, grid, pitch, band=3.0)
    near = exact <= 3.0 * pitch
    np.testing.assert_allclose(band[near], exact[near], atol=1e-7)
    assert np.all(band[~near] <= exact[~near] + 1e-7) and np.all(band[~near] > 3.0 * pitch - 1e-7)


def test_dense_clean_mesh_is_decimated_and_stays_closed(tmp_path: Path) -> None:
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.05)
    path = tmp_path / "dense.stl"
    sphere.export(path)
    inst, rep = load_object_mesh(path, max_faces=3000)
    _clean_single_body(inst.mesh)
    assert not rep.remeshed and rep.faces_in == len(sphere.faces) and rep.faces_out <= 3000
    assert rep.surface_error_max_mm < 1.0
